"""Architecture of every ensemble member and the predictor built from it.

``ModelConfig`` is what a model file records (``config.json``: ``model``); ``build_predictor``
turns it into a ``StatePredictor`` with freshly initialised weights (seeded per member), so
training and loading share one construction.
"""

from __future__ import annotations

from dataclasses import dataclass

from uam_pinn.data.schema import STATES
from uam_pinn.models.ensemble import BatchedMLP, GaussianHead, MeanHead
from uam_pinn.models.options import Activation, Target
from uam_pinn.models.pinn import Normalisation, StatePredictor


@dataclass(frozen=True, kw_only=True)
class ModelConfig:
    """Architecture and output parameterisation of every member."""

    hidden: tuple[int, ...] = (128, 128)
    activation: str = Activation.relu.value
    target: str = Target.delta.value
    horizon_steps: int = 1
    variance_head: bool = True  # False: mean-only outputs (the standard NN baseline)


def build_predictor(member_ids: list[int], model: ModelConfig, norm: Normalisation,
                    seed: int) -> StatePredictor:
    n = len(STATES)
    body = BatchedMLP(member_ids, n, model.hidden, 2 * n if model.variance_head else n,
                      Activation(model.activation), seed)
    head = GaussianHead(body, n) if model.variance_head else MeanHead(body, n)
    return StatePredictor(head, norm, Target(model.target))
