"""Turbulence response of the closed-loop simulator: std of the vertical force and position error.

    python benchmarks/turbulence_response.py [--seeds 2] [--duration 40]

For each regime (steady flight: hover at 300 ft; transition-speed level flight at 50 kt,
1000 ft; cruise at 120 kt, 1000 ft) and each Dryden level (none/light/moderate/severe, no mean
wind, no gusts) it simulates ``--seeds`` runs in one vectorised chunk and records the last
``duration - 10`` s. Printed (markdown table on stdout):

* ``std Z`` (lbf): standard deviation of the body-z aero-propulsive force over the window,
  mean over seeds;
* ``pos dev std`` (ft): sqrt of the summed per-axis variances of position minus the reference
  position (the hover station-keeping figure; for the moving regimes the along-track part is
  included), mean over seeds.

Units: ft, lbf, s. Cost: 12 cells x 2 seeds x 40 s at dt = 0.005, ~1 min on one core.
"""

from __future__ import annotations

import argparse

import numpy as np

from uam_pinn.physics.constants import KT_TO_FPS as KT
from uam_pinn.sim.reference import RunPlan, build_reference
from uam_pinn.sim.simulate import LOGGED, RunEnvironment, simulate_chunk
from uam_pinn.sim.turbulence import STATE_DIM, TURBULENCE_W20_KT
from uam_pinn.sim.vehicle import LiftCruiseVehicle

DT = 0.005
REGIMES = {"hover": (0.0, 300.0), "transition": (50.0, 1000.0), "cruise": (120.0, 1000.0)}
LEVELS = ("none", "light", "moderate", "severe")
SETTLE_S = 10.0


def _plan(speed_kt: float, alt_ft: float, n_t: int) -> RunPlan:
    vel = np.zeros((n_t, 3))
    vel[:, 0] = speed_kt * KT
    return RunPlan("cruise" if speed_kt > 60 else "hover", "ramp", vel, np.zeros(n_t),
                   np.array([0.0, 0.0, -alt_ft]), SETTLE_S)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--duration", type=float, default=40.0)
    args = ap.parse_args()
    n_steps = int(round(args.duration / DT))
    window = n_steps - int(round(SETTLE_S / DT)) + 1
    cells, plans, envs = [], [], []
    for regime, (speed, alt) in REGIMES.items():
        for level in LEVELS:
            for s in range(args.seeds):
                rng = np.random.default_rng([23, s])
                plans.append(_plan(speed, alt, n_steps + 1))
                envs.append(RunEnvironment(
                    TURBULENCE_W20_KT[level] * KT, np.zeros(3), np.zeros(0), np.zeros(0),
                    np.zeros((0, 3)), rng.standard_normal((n_steps + 1, 3)),
                    rng.standard_normal(STATE_DIM)))
                cells.append((regime, level))
    vehicle = LiftCruiseVehicle()
    with np.errstate(all="ignore"):
        res = simulate_chunk(vehicle, plans, envs, DT, n_steps, window)
    col = {n: i for i, n in enumerate(LOGGED)}
    k0 = int(round(SETTLE_S / DT))
    rows: dict[tuple[str, str], list[tuple[float, float, bool]]] = {}
    for i, (cell, plan) in enumerate(zip(cells, plans)):
        ref = build_reference(plan, DT)[k0:k0 + window, 0:3]
        run = res.samples[i]
        pos = run[:, [col["x"], col["y"], col["z"]]]
        dev = np.sqrt(np.sum(np.var(pos - ref, axis=0)))
        rows.setdefault(cell, []).append((float(np.std(run[:, col["Z"]])), float(dev),
                                          bool(res.diverged[i])))
    print("| regime | turbulence | std Z (lbf) | pos dev std (ft) | diverged |")
    print("|---|---|---:|---:|---:|")
    for (regime, level), vals in rows.items():
        v = np.array([x[:2] for x in vals])
        print(f"| {regime} | {level} | {v[:, 0].mean():.1f} | {v[:, 1].mean():.2f} | "
              f"{sum(x[2] for x in vals)} |")


if __name__ == "__main__":
    main()
