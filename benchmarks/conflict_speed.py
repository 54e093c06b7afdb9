"""Speed of ``conflict.probability.loss_of_separation`` (target: one pair <= 20 ms) and of
``sim.encounters.simulate_encounters`` (target: 500 pairs <= 120 s on 2 cores).

    python benchmarks/conflict_speed.py [--pairs-sim N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uam_pinn.conflict.probability import loss_of_separation
from uam_pinn.models.kinematic import Forecast

H = np.arange(1, 31) * 0.5


def _fc(n: int, rng) -> Forecast:
    p0 = rng.uniform(-3000, 3000, (n, 3))
    v = rng.uniform(-200, 200, (n, 3)) * [1, 1, 0.05]
    mean = p0[:, None] + H[None, :, None] * v[:, None]
    return Forecast(pos_mean=mean, pos_var=np.broadcast_to((3 * H)[None, :, None] ** 2,
                                                           mean.shape).copy())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs-sim", type=int, default=0, help="also time N simulated pairs")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    for n_samples in (1000, 4000):
        own, intr = _fc(1, rng), _fc(1, rng)
        loss_of_separation(own, intr, times_s=H, h_min_ft=500, v_min_ft=100, n_samples=n_samples)
        t0 = time.perf_counter()
        for _ in range(50):
            loss_of_separation(own, intr, times_s=H, h_min_ft=500, v_min_ft=100,
                               n_samples=n_samples)
        print(f"one pair, {n_samples} samples, 31 times: "
              f"{(time.perf_counter() - t0) / 50 * 1e3:.1f} ms")
        own, intr = _fc(500, rng), _fc(500, rng)
        t0 = time.perf_counter()
        loss_of_separation(own, intr, times_s=H, h_min_ft=500, v_min_ft=100, n_samples=n_samples)
        print(f"500 pairs vectorised, {n_samples} samples: "
              f"{(time.perf_counter() - t0) / 500 * 1e3:.2f} ms per pair")
    if args.pairs_sim:
        from concurrent.futures import ProcessPoolExecutor

        from uam_pinn.sim.encounters import EncounterConfig, simulate_encounters

        t0 = time.perf_counter()
        with ProcessPoolExecutor(2) as pool:
            simulate_encounters(EncounterConfig(n_pairs=args.pairs_sim), remote=pool.map)
        print(f"{args.pairs_sim} encounter pairs, 2 workers: {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
