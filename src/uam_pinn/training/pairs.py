"""Training pairs (s_t, s_{t+h}) as tensors, and the normalisation fitted on them.

Which pairs exist is defined once, in ``uam_pinn.data.pairs``; evaluation builds its pairs
from the same starts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from uam_pinn.data.pairs import pair_starts
from uam_pinn.data.schema import FORCES_MOMENTS, STATE_DOTS, STATES
from uam_pinn.data.validate import check_finite, load_scaler_json, open_segments
from uam_pinn.models.pinn import Normalisation, PairBatch

#: The columns of a processed split that training pairs read.
COLUMNS = ("segment_id",) + STATES + STATE_DOTS + FORCES_MOMENTS


@dataclass
class PairData:
    """Training pairs (physical units) with their segment of origin, as CPU tensors."""

    s_t: torch.Tensor
    s_next: torch.Tensor
    sdot_t: torch.Tensor
    fm_next: torch.Tensor
    fm_t: torch.Tensor
    segment: torch.Tensor  # (N,) segment index 0..n_segments-1
    sdot_next: torch.Tensor | None = None  # recorded derivative at t + h (residual scale only)

    def __len__(self) -> int:
        return self.s_t.shape[0]

    def batch(self, idx: torch.Tensor) -> PairBatch:
        return PairBatch(self.s_t[idx], self.s_next[idx], self.sdot_t[idx], self.fm_next[idx],
                         self.fm_t[idx])


def make_pairs(df: pd.DataFrame, horizon_steps: int, stride: int,
               n_segments: int | None = None) -> PairData:
    """Pairs (s_t, s_{t+h}) that never cross a segment boundary, every ``stride`` samples.

    Args:
        df: processed split (columns: segment_id, the states, ``<state>_dot``, X..N), rows of a
            segment contiguous and in time order.
        horizon_steps: h in samples.
        stride: keep every stride-th start sample.
        n_segments: use only the first n segments (sorted by id), all if None.
    """
    parts = {k: [] for k in ("s_t", "s_next", "sdot_t", "fm_next", "fm_t", "segment", "sdot_next")}
    for k, _, seg, start in pair_starts(df, horizon_steps, stride, n_segments):
        s = seg[list(STATES)].to_numpy()
        sd = seg[list(STATE_DOTS)].to_numpy()
        fm = seg[list(FORCES_MOMENTS)].to_numpy()
        parts["s_t"].append(s[start])
        parts["s_next"].append(s[start + horizon_steps])
        parts["sdot_t"].append(sd[start])
        parts["sdot_next"].append(sd[start + horizon_steps])
        parts["fm_next"].append(fm[start + horizon_steps])
        parts["fm_t"].append(fm[start])
        parts["segment"].append(np.full(len(start), k))
    tensors = {k: torch.from_numpy(np.concatenate(v)) for k, v in parts.items()}
    return PairData(**{k: (v.float() if k != "segment" else v.long()) for k, v in tensors.items()})


def normalisation_from(scaler_json: dict, pairs: PairData,
                       residual_scale: str = "derivative") -> Normalisation:
    """Input scaler from ``scaler.json``, increment std from the training pairs.

    ``residual_scale`` picks what the physics residual is divided by (``Normalisation.deriv_std``):
    'derivative' = the training std of each state derivative (docs/design.md), 'increment' = the
    training std of the derivative's change over the horizon, s_dot(t+h) - s_dot(t). The
    residual of a good predictor is of the size of that change, small against the derivative's
    spread at h = 5 ms, so with 'derivative' the physics term is a small part of the loss
    (0.02 against a data term of 0.27 on the default data) and with 'increment' it dominates;
    the measured effect of each on the predictions is in the train_pinn issue notes.
    """
    cols = scaler_json["columns"]
    lo = torch.tensor([cols[s]["min"] for s in STATES])
    hi = torch.tensor([cols[s]["max"] for s in STATES])
    half = torch.where(hi > lo, 0.5 * (hi - lo), torch.ones_like(hi))
    delta_std = (pairs.s_next - pairs.s_t).double().std(dim=0).float()
    if residual_scale == "derivative":
        scale = torch.tensor([scaler_json["derivative_std"][d] for d in STATE_DOTS])
    elif residual_scale == "increment":
        if pairs.sdot_next is None:
            raise ValueError("residual_scale 'increment' needs pairs made with sdot_next")
        scale = (pairs.sdot_next - pairs.sdot_t).double().std(dim=0).float()
    else:
        raise ValueError(f"residual_scale must be 'derivative' or 'increment', got {residual_scale!r}")
    # A derivative constant over the training split gets scale 1 rather than ~0 (no overflow).
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    return Normalisation(0.5 * (hi + lo), half, delta_std.clamp_min(1e-12), scale)


def load_training_pairs(data_dir: Path, *, horizon_steps: int, stride: int,
                        n_segments: int | None, residual_scale: str
                        ) -> tuple[PairData, Normalisation]:
    """The pairs of ``data_dir/train.parquet`` (checked: columns, finite values, its
    ``scaler.json``) and their normalisation: what every one-step model trains on."""
    train_path = data_dir / "train.parquet"
    open_segments(train_path, COLUMNS)
    df = pd.read_parquet(train_path, columns=list(COLUMNS))
    check_finite(df, train_path, COLUMNS[1:])
    scaler = load_scaler_json(data_dir / "scaler.json", df, train_path)
    pairs = make_pairs(df, horizon_steps, stride, n_segments)
    return pairs, normalisation_from(scaler, pairs, residual_scale)
