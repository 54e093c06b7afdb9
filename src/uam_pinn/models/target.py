"""What a one-step model outputs, in normalised units: the one definition of the target.

``model.target: delta`` (default): y = (s_{t+h} - s_t) / delta_std, the increment over the
training std of the increment. ``absolute`` (the paper's literal setting):
y = (s_{t+h} - centre) / half_range, the min-max normalised next state. Every model that
predicts s_{t+h} (the PINN family in torch, GMR in numpy) goes through these functions, which
work on numpy arrays and torch tensors alike (states in physical units, ``(..., 12)``; the
statistics ``(12,)``).
"""

from __future__ import annotations

from typing import TypeVar

from uam_pinn.models.options import Target

A = TypeVar("A")  # numpy.ndarray or torch.Tensor


def target_scale(target: Target | str, half_range: A, delta_std: A) -> A:
    """Physical size of one normalised output unit: ``delta_std`` or ``half_range``."""
    return delta_std if Target(target) is Target.delta else half_range


def target_origin(target: Target | str, s_t: A, centre: A) -> A:
    """What the normalised output is measured from: ``s_t`` (delta) or ``centre``."""
    return s_t if Target(target) is Target.delta else centre


def normalise_target(target: Target | str, s_t: A, s_next: A, centre: A, scale: A) -> A:
    """The normalised target of the pair (s_t, s_next); ``scale`` from :func:`target_scale`."""
    return (s_next - target_origin(target, s_t, centre)) / scale


def to_physical(target: Target | str, s_t: A, y_n: A, centre: A, scale: A) -> A:
    """The physical next state of a normalised output ``y_n`` (inverse of
    :func:`normalise_target`)."""
    return target_origin(target, s_t, centre) + y_n * scale
