"""Which (s_t, s_{t+h}) pairs a processed split holds: the one definition.

Training (``uam_pinn.training.pairs``) and one-step evaluation
(``uam_pinn.evaluation.onestep``) both take their pairs from :func:`pair_starts`, so they agree
on the segments, the start samples and the horizon.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pandas as pd


def pair_starts(df: pd.DataFrame, horizon_steps: int, stride: int,
                n_segments: int | None = None) -> Iterator[tuple[int, int, pd.DataFrame, np.ndarray]]:
    """Segments in id order with the start rows of their pairs.

    A pair never crosses a segment boundary: starts are every ``stride``-th sample from the
    first one while ``start + horizon_steps`` is still in the segment.

    Args:
        df: a processed split, rows of a segment contiguous and in time order.
        horizon_steps: h in samples (5 ms each at the default rate).
        stride: keep every stride-th start sample.
        n_segments: only the first n segments (sorted by id); all if None.

    Yields:
        (segment index k = 0, 1, ... in id order, its segment_id, its rows, the start
        positions in them).

    Raises:
        ValueError: a segment is not longer than the horizon.
    """
    if n_segments is not None:
        ids = np.sort(df["segment_id"].unique())[:n_segments]
        df = df[df["segment_id"].isin(ids)]
    for k, (sid, seg) in enumerate(df.groupby("segment_id", sort=True)):
        n = len(seg) - horizon_steps
        if n <= 0:
            raise ValueError(f"horizon_steps {horizon_steps} is not shorter than segment {sid} "
                             f"({len(seg)} samples)")
        yield k, sid, seg, np.arange(0, n, stride)
