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
