"""Naive predictors with the same interface as the trained models (no training, no weights).

- persistence: s_{t+h} = s_t.
- constant velocity: the NED position advances by h times the NED velocity obtained from the
  current body velocity (u, v, w) and attitude (phi, theta, psi); everything else is held.
  Exact for straight, unaccelerated flight in still air.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uam_pinn.io import write_json
from uam_pinn.models.predictor import Prediction, Predictor
from uam_pinn.physics.frames import body_to_ned

FORMAT = "uam-pinn naive v1"
KINDS = ("persistence", "constant_velocity")


class Persistence(Predictor):
    """s_{t+h} = s_t for any horizon."""

    def __init__(self, horizon_steps: int = 1) -> None:
        self.name = "persistence"
        self.horizon_steps = int(horizon_steps)

    def predict(self, states: np.ndarray) -> Prediction:
        return Prediction(np.array(states, dtype=np.float64, copy=True))


class ConstantVelocity(Predictor):
    """Dead reckoning over h = ``horizon_steps`` x ``dt_s`` seconds."""

    def __init__(self, dt_s: float, horizon_steps: int = 1) -> None:
        self.name = "constant_velocity"
        self.dt_s = float(dt_s)
        self.horizon_steps = int(horizon_steps)

    def predict(self, states: np.ndarray) -> Prediction:
        s = np.array(states, dtype=np.float64, copy=True)
        v_ned = body_to_ned(s[..., 3:6], s[..., 9], s[..., 10], s[..., 11])
        s[..., 0:3] += self.horizon_steps * self.dt_s * v_ned
        return Prediction(s)


def save(directory: str | Path, predictor: Persistence | ConstantVelocity) -> None:
    """A config.json so evaluation loads naive models from folders like any other."""
    cfg = {"format": FORMAT, "kind": predictor.name, "horizon_steps": predictor.horizon_steps}
    if isinstance(predictor, ConstantVelocity):
        cfg["dt_s"] = predictor.dt_s
    Path(directory).mkdir(parents=True, exist_ok=True)
    write_json(Path(directory) / "config.json", cfg)


def load(config: dict) -> Persistence | ConstantVelocity:
    kind = config.get("kind")
    if kind == "persistence":
        return Persistence(config["horizon_steps"])
    if kind == "constant_velocity":
        return ConstantVelocity(config["dt_s"], config["horizon_steps"])
    raise ValueError(f"naive model kind {kind!r}: must be one of {', '.join(KINDS)}")
