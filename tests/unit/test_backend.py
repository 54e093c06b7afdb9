"""``physics.backend.rowwise_matmul``: each row's bytes independent of the other rows, on any
CPU (the simulator's per-run bytes must not depend on chunking)."""

from __future__ import annotations

import numpy as np
import pytest

from uam_pinn.physics.backend import rowwise_matmul


@pytest.mark.parametrize("k,m", [(1, 1), (3, 3), (4, 8), (8, 4), (8, 8), (16, 4)])
def test_rows_do_not_depend_on_the_other_rows_or_the_layout(k: int, m: int) -> None:
    rng = np.random.default_rng(k * 100 + m)
    b = rng.standard_normal((k, m))
    for n in (1, 2, 3, 5, 8, 17, 33, 64):
        a = rng.standard_normal((n, k)) * 10.0 ** rng.integers(-3, 4, (n, k))
        full = rowwise_matmul(a, b)
        assert full.shape == (n, m)
        for start in range(min(n, 5)):
            for sub in (a[start:], np.asfortranarray(a[start:]), np.ascontiguousarray(a[start:])):
                assert np.array_equal(rowwise_matmul(sub, b), full[start:]), (n, start)
        # each row alone, the sum in the order i = 0 .. k-1
        for r in range(n):
            want = a[r, 0] * b[0]
            for i in range(1, k):
                want = want + a[r, i] * b[i]
            assert np.array_equal(full[r], want), (n, r)
        np.testing.assert_allclose(full, a @ b, rtol=1e-12, atol=1e-12 * np.abs(a).max())
