"""Minimal array-namespace shim so the physics runs on numpy arrays and torch tensors alike.

Only the handful of element-wise functions the physics needs are mapped; everything else is
arithmetic that both libraries overload. Keeping one code path for both is what lets the
simulator and the PINN loss share the equations of motion (docs/design.md).
"""

from __future__ import annotations

from types import ModuleType
from typing import Any, Sequence

import numpy as np


def namespace(x: Any) -> ModuleType:
    """Return ``torch`` for a torch tensor, ``numpy`` otherwise."""
    if type(x).__module__.startswith("torch"):
        import torch

        return torch
    return np


def stack(xs: Sequence[Any], axis: int = -1) -> Any:
    """Stack arrays along ``axis`` with the library the first element belongs to."""
    xp = namespace(xs[0])
    if xp is np:
        if axis == -1:
            # Stack along a new leading axis and move it last: the result is a view whose
            # columns are contiguous, so per-variable access ``a[..., i]`` in the simulator's
            # hot loop runs on contiguous memory (about 2x faster element-wise ops).
            first = xs[0]
            if isinstance(first, np.ndarray) and first.ndim == 1:
                # 1-D components (the simulator's case): one concatenate + reshape is ~3x
                # cheaper than np.stack, and .T is the cheap spelling of moveaxis.
                return np.concatenate(xs).reshape(len(xs), first.shape[0]).T
            return np.moveaxis(np.stack(xs, axis=0), 0, -1)
        return np.stack(xs, axis=axis)
    return xp.stack(list(xs), dim=axis)


def concat(parts: Sequence[Any]) -> Any:
    """Concatenate along the last axis (numpy result keeps contiguous columns, see ``stack``)."""
    xp = namespace(parts[0])
    if xp is np:
        if all(p.ndim == 2 for p in parts):
            return np.concatenate([p.T for p in parts], axis=0).T
        return np.moveaxis(np.concatenate([np.moveaxis(p, -1, 0) for p in parts], axis=0), 0, -1)
    return xp.cat(list(parts), dim=-1)


def rowwise_matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, k) @ (k, m) for the simulator's small per-run maps (k <= 16, m <= 8), with every
    row's arithmetic independent of n and of the row's place, on any CPU.

    Each output is sum_i a[:, i] * b[i, j], added in the order i = 0 .. k-1 with numpy's
    element-wise multiply and add (each exactly rounded, never fused), so the bytes of a run do
    not depend on which other runs share its chunk. BLAS does not promise that: on an AMD EPYC
    (OpenBLAS Haswell kernels, 2026-12-22) rows depended on the row count for k = 8 in 395 of
    some 4,900 (n, k, m, offset) cases tried (tests/integration/test_simulator.py caught it
    end to end), and a single row already needed a work-around. Cost: 43 us against BLAS's
    6 us at k = 8, m = 4, n = 1000. Returns an (n, m) view with contiguous columns, as
    ``stack`` gives.
    """
    at = a.T  # (k, n): contiguous rows for the simulator's column-contiguous arrays
    out = b[0][:, None] * at[0]
    for i in range(1, a.shape[1]):
        out += b[i][:, None] * at[i]
    return out.T
