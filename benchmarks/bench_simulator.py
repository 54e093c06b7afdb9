"""Simulator benchmarks: vectorised RK4 vs per-trajectory scipy solve_ivp, and the stage itself.

    python benchmarks/bench_simulator.py [--tiny] [--skip-stage]

Both integrators fly the same closed-loop dynamics (vehicle, controller, actuator lags) in calm
air; the solve_ivp right-hand side evaluates the controller continuously (no zero-order hold,
integral action off, since scipy's stages cannot carry discrete controller state). The figure
of merit is vehicle-seconds simulated per wall-clock second, measured in one run, and the ratio.
The stage benchmark runs ``stages/simulate.py`` with the default params.yaml and samples the
summed RSS of its process tree for the peak memory. Results replace the ``simulator`` section
of reports/benchmarks.md.
"""

from __future__ import annotations

import argparse
import datetime as dt_
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import measure, update_section  # noqa: E402

from uam_pinn.physics.eom import state_derivative
from uam_pinn.sim.controller import CascadeController, ControllerGains, ReferenceSample
from uam_pinn.sim.reference import build_reference, plan_run
from uam_pinn.sim.simulate import RunEnvironment, simulate_chunk, trim_state
from uam_pinn.sim.vehicle import Effectors, LiftCruiseVehicle, forces_moments

ROOT = Path(__file__).resolve().parents[1]
DT = 0.005


def _plans(n: int, duration: float):
    t = np.arange(int(round(duration / DT)) + 1) * DT
    regimes = ("hover", "transition", "cruise")
    refs = ("ramp", "sinusoid", "bezier")
    return [plan_run(np.random.default_rng([7, i]), regimes[i % 3], refs[(i // 3) % 3], t,
                     duration - 1.0) for i in range(n)]


def bench_vectorised(n: int, duration: float) -> float:
    """Vehicle-seconds per wall second of ``simulate_chunk`` for n runs."""
    plans = _plans(n, duration)
    n_steps = int(round(duration / DT))
    for p in plans:
        p.window_start_s = 0.0
    envs = [RunEnvironment(0.0, np.zeros(3), np.zeros(0), np.zeros(0), np.zeros((0, 3)),
                           np.zeros((n_steps + 1, 3), np.float32)) for _ in plans]
    t0 = time.perf_counter()
    # The window spans the whole run: the integrator drops a run once its window has ended,
    # and every run must be integrated for all of ``duration``, like solve_ivp's.
    simulate_chunk(LiftCruiseVehicle(), plans, envs, DT, n_steps, n_steps + 1)
    return n * duration / (time.perf_counter() - t0)


def bench_solve_ivp(n: int, duration: float) -> float:
    """Vehicle-seconds per wall second of scipy's RK45, one trajectory at a time."""
    vehicle = LiftCruiseVehicle()
    tau = np.concatenate([np.full(8, vehicle.tau_rotor), [vehicle.tau_pusher],
                          np.full(3, vehicle.tau_surface)])
    total = 0.0
    for plan in _plans(n, duration):
        ref = build_reference(plan, DT)
        controller = CascadeController(vehicle, 1, DT, ControllerGains(ki=0.0))
        s0, e0 = trim_state(vehicle, plan, np.zeros(3))
        y0 = np.concatenate([s0, e0.rotor_omega[0], e0.pusher_omega, e0.surfaces[0]])

        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            s, a = y[None, :12], y[None, 12:]
            eff = Effectors(a[:, 0:8], a[:, 8], a[:, 9:12])
            fm, air = forces_moments(vehicle, s, np.zeros((1, 3)), eff)
            k = min(int(t / DT), len(ref) - 1)
            r = ref[k:k + 1]
            cmd = controller(s, air, eff, ReferenceSample(r[:, 0:3], r[:, 3:6], r[:, 6:9],
                                                          r[:, 9], r[:, 10]))
            cmd_a = np.concatenate([cmd.rotor_omega, cmd.pusher_omega[:, None], cmd.surfaces], 1)
            return np.concatenate([state_derivative(s, fm, vehicle.body)[0],
                                   ((cmd_a - a) / tau)[0]])

        t0 = time.perf_counter()
        sol = solve_ivp(rhs, (0.0, duration), y0, method="RK45", rtol=1e-6, atol=1e-8)
        total += time.perf_counter() - t0
        if not sol.success:
            raise RuntimeError(sol.message)
    return n * duration / total


def bench_stage(existing_db: bool = False) -> tuple[float, float]:
    """Wall time (s) and peak summed RSS (GiB) of the default simulate stage.

    With ``existing_db`` the MLflow DB is created before the clock starts, as it is for every
    stage run but the first one of a fresh clone (creating it runs migrations for seconds).
    """
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{tmp}/mlflow.db")
        if existing_db:
            subprocess.run([sys.executable, "-c", "import mlflow; mlflow.search_experiments()"],
                           env=env, check=True, capture_output=True)
        return measure([sys.executable, str(ROOT / "stages/simulate.py"), "--params",
                        str(ROOT / "params.yaml"), "--out-dir", f"{tmp}/raw", "--reports-dir",
                        f"{tmp}/rep"], Path(tmp), env)


def _stage_runs(repeats: int) -> dict[bool, tuple[list[float], list[float]]]:
    """``repeats`` stage runs per MLflow DB condition, interleaved so that a change in the
    machine's load falls on both: {existing_db: (walls s, peaks GiB)}."""
    runs: dict[bool, tuple[list[float], list[float]]] = {True: ([], []), False: ([], [])}
    for _ in range(repeats):
        for existing in (True, False):
            wall, peak = bench_stage(existing)
            print(f"simulate stage, {'existing' if existing else 'fresh'} MLflow DB: "
                  f"{wall:.1f} s, {peak:.2f} GiB", flush=True)
            runs[existing][0].append(wall)
            runs[existing][1].append(peak)
    return runs


def _walls(walls: list[float]) -> str:
    """'median of n runs (min-max)'."""
    if len(walls) == 1:
        return "1 run"
    return f"median of {len(walls)} runs ({min(walls):.1f}-{max(walls):.1f} s)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--tiny", action="store_true", help="seconds-long smoke version (CI)")
    ap.add_argument("--skip-stage", action="store_true")
    ap.add_argument("--stage-only", action="store_true",
                    help="only the stage wall time / peak memory (keeps the recorded ratio rows)")
    ap.add_argument("--stage-repeats", type=int, default=3,
                    help="stage runs per MLflow DB condition (the VM's timing noise is ~8%%)")
    ap.add_argument("--out", type=Path, default=ROOT / "reports/benchmarks.md")
    args = ap.parse_args(argv)
    if args.stage_repeats < 1:
        ap.error(f"--stage-repeats must be >= 1, got {args.stage_repeats}")
    if args.stage_only:
        for existing, (walls, peaks) in _stage_runs(args.stage_repeats).items():
            db = "existing" if existing else "fresh"
            print(f"simulate stage ({db} MLflow DB): {_walls(walls)} wall, peak {max(peaks):.2f} GiB")
        return 0
    n_vec, dur, n_ivp = (6, 2.0, 1) if args.tiny else (500, 10.0, 3)
    vec = bench_vectorised(n_vec, dur)
    ivp = bench_solve_ivp(n_ivp, dur)
    lines = [
        "## Simulator (`benchmarks/bench_simulator.py`)", "",
        f"{dt_.datetime.now().isoformat(timespec='seconds')}, {platform.processor() or platform.machine()}, "
        f"{psutil.cpu_count()} CPUs, {psutil.virtual_memory().total / 2**30:.0f} GiB, "
        f"numpy {np.__version__}, python {platform.python_version()}" + (" (tiny run)" if args.tiny else ""),
        "", "| measurement | value |", "|---|---|",
        f"| vectorised RK4, {n_vec} runs x {dur:g} s, dt 5 ms | {vec:.1f} vehicle-s / s |",
        f"| scipy solve_ivp RK45 (rtol 1e-6), {n_ivp} runs x {dur:g} s, one at a time | {ivp:.2f} vehicle-s / s |",
        f"| ratio (target >= 100x) | {vec / ivp:.0f}x |",
    ]
    if not args.skip_stage and not args.tiny:
        when = {True: "MLflow DB in place, as for every run but a clone's first",
                False: "fresh MLflow DB, the first stage run of a new clone"}
        for existing, (walls, peaks) in _stage_runs(args.stage_repeats).items():
            lines.append(f"| default `simulate` stage (1000 + 100 runs x 80 s), {when[existing]}: "
                         f"wall, {_walls(walls)} (target <= 60 s) | {np.median(walls):.1f} s |")
            lines.append(f"| the same, largest peak RSS of all its processes (target <= 4 GB) "
                         f"| {max(peaks):.2f} GiB |")
    update_section(args.out, "simulator", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
