"""The one prediction interface every model implements, and loading a model from its folder.

A ``Predictor`` maps a batch of states s_t (physical units, ``schema.STATES`` order: ft, ft/s,
rad/s, rad) to a ``Prediction`` of s_{t+h}: the mean and, where the model has them, the
aleatoric and epistemic variances (physical units squared). Each model carries its own
normalisation (fitted on the training split), so callers never normalise by hand and a model
cannot be fed states scaled for another; evaluation converts to the paper's normalised units
with the shared scaler afterwards.

For rollouts, ``step`` advances M member states separately: (M, N, 12) -> (M, N, 12) member
means, M = ``n_members`` (1 for single-path models).

Every model folder holds ``config.json`` whose ``format`` names its kind;
``uam_pinn.models.loading.load_predictor`` dispatches on it.
"""

from __future__ import annotations

import copy
import json
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from uam_pinn.models import store
from uam_pinn.models.pinn import StatePredictor


@dataclass(frozen=True)
class Prediction:
    """Predicted distribution of s_{t+h}, each array (N, 12) in physical units.

    Attributes:
        mean: predictive mean (ensemble: mean of member means).
        aleatoric_var: data-noise variance (ensemble: mean of member variances, Eq. 14's
            first term; GMR: its conditional variance); None for mean-only models.
        epistemic_var: model variance (ensemble: population variance of member means,
            Eq. 11); None for single models.
    """

    mean: np.ndarray
    aleatoric_var: np.ndarray | None = None
    epistemic_var: np.ndarray | None = None

    @property
    def total_var(self) -> np.ndarray | None:
        """Combined variance (Eq. 14): the sum of the parts the model has."""
        parts = [v for v in (self.aleatoric_var, self.epistemic_var) if v is not None]
        return None if not parts else sum(parts[1:], parts[0])

    @property
    def probabilistic(self) -> bool:
        return self.total_var is not None


class Predictor(ABC):
    """A model of s_t -> s_{t+h}; subclasses implement ``predict`` and ``step``."""

    name: str
    horizon_steps: int
    n_members: int = 1

    @abstractmethod
    def predict(self, states: np.ndarray) -> Prediction:
        """(N, 12) physical states -> prediction of the state ``horizon_steps`` later."""

    def step(self, states: np.ndarray) -> np.ndarray:
        """(M, N, 12) member states -> (M, N, 12) member means (rollouts). The default
        advances each member state with ``predict``; ensembles override it so that member m
        is applied to state m only."""
        return np.stack([self.predict(s).mean for s in states])


def ensemble_moments(means: np.ndarray, variances: np.ndarray | None) -> Prediction:
    """Mixture moments of an ensemble: (M, N, 12) member means/variances -> Prediction.

    Epistemic = population variance of the member means (Eq. 11), aleatoric = mean of the
    member variances; their sum is the variance of the equally weighted Gaussian mixture.
    """
    mean = means.mean(axis=0)
    epistemic = means.var(axis=0) if means.shape[0] > 1 else None
    aleatoric = variances.mean(axis=0) if variances is not None else None
    return Prediction(mean, aleatoric, epistemic)


class EnsemblePredictor(Predictor):
    """A trained network ensemble (PINN, physics-free ensemble, or the 1-member NN)."""

    def __init__(self, model: StatePredictor, config: dict, name: str | None = None,
                 chunk: int = 16384) -> None:
        self.model = model.eval()
        self.config = config
        self.name = name or config.get("kind", "pinn")
        self.horizon_steps = int(config["model"]["horizon_steps"])
        self.n_members = int(config["members"])
        self.chunk = chunk

    @torch.no_grad()
    def member_outputs(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(N, 12) or (M, N, 12) states -> member means and variances, each (M, N, 12)."""
        means, variances = [], []
        n = states.shape[-2]
        for start in range(0, n, self.chunk):
            # a copy (float32): the caller's array may be read-only (e.g. from Parquet)
            x = torch.from_numpy(np.array(states[..., start:start + self.chunk, :], np.float32))
            mean, var = self.model(x)
            means.append(mean.double().numpy())
            variances.append(None if var is None else var.double().numpy())
        mean = np.concatenate(means, axis=1)
        var = None if variances[0] is None else np.concatenate(variances, axis=1)
        return mean, var

    def predict(self, states: np.ndarray) -> Prediction:
        return ensemble_moments(*self.member_outputs(states))

    def first_members(self, k: int) -> EnsemblePredictor:
        """The ensemble of its first ``k`` members, their weights unchanged (itself when
        ``k`` >= its size): a cheaper rollout where the stage says so."""
        if k >= self.n_members:
            return self
        if k < 1:
            raise ValueError(f"first_members({k!r}): must keep at least one member")
        model = copy.deepcopy(self.model)
        body = model.head.body
        for plist in (body.weights, body.biases):
            for i, p in enumerate(plist):
                plist[i] = torch.nn.Parameter(p.data[:k].clone(), requires_grad=False)
        body.member_ids = body.member_ids[:k]
        return EnsemblePredictor(model, {**self.config, "members": k}, self.name, self.chunk)

    def step(self, states: np.ndarray) -> np.ndarray:
        return self.member_outputs(states)[0]


def read_config(directory: str | Path) -> dict:
    """The folder's ``config.json`` as a mapping, or a one-line ValueError naming the file."""
    path = Path(directory) / store.CONFIG
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{path}: model config not found") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not valid JSON (not UTF-8 text)") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err.msg})") from None
    if not isinstance(config, dict):
        raise ValueError(f"{path}: must be a JSON object with a 'format' key, got "
                         f"{type(config).__name__}")
    return config
