"""Speed of ``conflict.probability.loss_of_separation`` (target: one pair <= 20 ms) and of
``sim.encounters.simulate_encounters`` (target: 500 pairs <= 120 s on 2 cores).

    python benchmarks/conflict_speed.py [--pairs-sim N] [--forecaster models/forecaster_plan]

With ``--forecaster`` also one pair end to end: both aircraft's forecasts from 2 s histories
(and plans, for a plan model) on the 0.5 s grid to 15 s, then the probability.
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
    ap.add_argument("--forecaster", default=None, help="also time one pair end to end with "
                    "this forecaster folder")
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
    if args.forecaster:
        _end_to_end(args.forecaster, rng)
    if args.pairs_sim:
        from concurrent.futures import ProcessPoolExecutor

        from uam_pinn.sim.encounters import EncounterConfig, simulate_encounters

        t0 = time.perf_counter()
        with ProcessPoolExecutor(2) as pool:
            simulate_encounters(EncounterConfig(n_pairs=args.pairs_sim), remote=pool.map)
        print(f"{args.pairs_sim} encounter pairs, 2 workers: {time.perf_counter() - t0:.1f} s")


def _end_to_end(folder: str, rng) -> None:
    """One pair: two 200 Hz histories of straight flight (and straight plans) -> forecasts of
    both aircraft (``conflict.evaluate.forecast_forecasters``) -> P(LoS); median of 30."""
    from uam_pinn.conflict.evaluate import ConflictSettings, forecast_forecasters
    from uam_pinn.models.forecaster import load_forecaster

    model = load_forecaster(folder)
    settings = ConflictSettings()
    t = np.arange(401) * settings.dt_s
    hist = np.zeros((2, 401, 12))
    hist[0, :, 0], hist[1, :, 0] = 150.0 * t, 6000.0 - 150.0 * t
    hist[:, :, 2], hist[0, :, 3], hist[1, :, 3], hist[1, :, 11] = -1000.0, 150.0, 150.0, np.pi
    tp = np.arange(3001) * settings.dt_s
    plans = np.zeros((2, 3001, 7))
    plans[0, :, 0], plans[1, :, 0] = 150.0 * (2 + tp), 6000.0 - 150.0 * (2 + tp)
    plans[:, :, 2], plans[0, :, 3], plans[1, :, 3], plans[1, :, 6] = -1000.0, 150.0, -150.0, np.pi
    plans = plans if model.uses_plan else None
    times = []
    for _ in range(31):
        t0 = time.perf_counter()
        fc = forecast_forecasters(hist, {"m": model}, settings, plans)["m"]
        own = type(fc)(pos_mean=fc.pos_mean[:1], pos_var=fc.pos_var[:1])
        intr = type(fc)(pos_mean=fc.pos_mean[1:], pos_var=fc.pos_var[1:])
        loss_of_separation(own, intr, times_s=np.asarray(settings.horizons_s), h_min_ft=500,
                           v_min_ft=100, n_samples=1000)
        times.append(time.perf_counter() - t0)
    times = np.sort(times[1:])
    print(f"one pair end to end with {folder} ({model.n_members} members, 150 steps): "
          f"median {np.median(times) * 1e3:.1f} ms, max {times[-1] * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
