"""Params -> the direct forecasters' training configs (stage ``train_direct``), apart from
``forecaster_config`` so that the multi-step stages do not depend on the direct model's code."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from uam_pinn.pipeline.forecaster_config import forecaster_config
from uam_pinn.pipeline.params import Params
from uam_pinn.training.forecaster import ForecasterTrainConfig

#: The direct models the stage trains: name -> whether it reads the flight plan.
DIRECT_MODELS = {"direct": False, "direct_plan": True}


@dataclass(frozen=True, kw_only=True)
class DirectTraining:
    """What ``training.direct.train_direct`` takes besides the data: the training config, the
    horizons it predicts (s after the origin) and its position prior."""

    config: ForecasterTrainConfig
    horizons_s: tuple[float, ...]
    prior: str
    plan_from_s: float


def direct_config(params: Params, *, plan: bool) -> DirectTraining:
    """The direct model (``plan``: ``direct_plan``): ``forecaster.*``'s history, optimiser,
    batch, schedule, patience and noise sigmas with ``direct.*``'s members, layers, epochs and
    training origins; every horizon of ``forecast.horizons_s``; seed ``base.seed``. No
    kinematic or multi-step plan prior (the direct model's own prior is ``prior``: constant
    velocity, or for the plan model ``direct.plan_prior`` over the plan at
    ``direct.plan_lookahead_s``)."""
    d = params.direct
    base = forecaster_config(params, plan=False)
    feature = dataclasses.replace(
        base.feature, plan_lookahead_s=tuple(d.plan_lookahead_s) if plan else (),
        plan_prior=False, kinematic_prior=False)
    config = dataclasses.replace(
        base, feature=feature, members=d.members, hidden=tuple(d.hidden), epochs=d.epochs,
        origins_stride_s=d.origins_stride_s,
        noise_injection=d.plan_noise_injection if plan else d.noise_injection)
    return DirectTraining(config=config, horizons_s=tuple(params.forecast.horizons_s),
                          prior=d.plan_prior if plan else "cv",
                          plan_from_s=d.plan_from_s if plan else float("inf"))
