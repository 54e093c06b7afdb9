"""The string options of training, one Enum each (params validation offers exactly these)."""

from __future__ import annotations

from enum import Enum


class ResidualScale(str, Enum):
    """What the physics residual is divided by (params ``physics.residual_scale``)."""

    increment = "increment"  # training std of s_dot(t+h) - s_dot(t)
    derivative = "derivative"  # training std of each state derivative


class Device(str, Enum):
    """Where training runs (params ``train.device``): ``auto`` = CUDA when available."""

    auto = "auto"
    cpu = "cpu"
    cuda = "cuda"


class LrSchedule(str, Enum):
    """How the forecaster's learning rate moves over training (params ``forecaster.lr_schedule``):
    ``constant`` keeps ``lr``; ``cosine`` anneals it from ``lr`` to 0 over ``epochs`` (per batch,
    ``torch.optim.lr_scheduler.CosineAnnealingLR``), so early stopping may end it sooner."""

    constant = "constant"
    cosine = "cosine"
