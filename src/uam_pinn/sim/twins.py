"""Turbulence twins: re-flights of a data-set run that share its past exactly and draw a new
future of the disturbances no forecaster can know.

A twin of run r cut at step c of the run has run r's reference plan, mean wind, turbulence
filter start and Dryden noise for steps 0..c-1 and the 1-cosine gusts that started before
``c dt``; from step c on it draws fresh Dryden noise and fresh gusts (those of a new draw that
start at or after ``c dt``, so the gust rate after the cut is the data set's). The noise of
step c first moves the Dryden filter's state of step c + 1, whose turbulence first acts on the
vehicle's state of step c + 2: a twin's states up to and including step c + 1 are bitwise run
r's (``fly_twins`` checks those up to the cut), and its future differs only through the
turbulence and gusts. The oracle below thus knows the air the aircraft flies in at the cut,
and nothing of the turbulence after it.

The spread of twins around the original is what an oracle that knows the vehicle, its
controller, the flight plan, the wind and the past turbulence exactly cannot forecast: the
predictability floor of a forecast origin (``benchmarks/predictability_floor.py``).

Units as in the simulator: ft, s, rad, NED; states in ``data.schema.STATES`` order.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np

from uam_pinn.sim.config import DatasetConfig
from uam_pinn.sim.dataset import RunSpec, run_gusts, run_inputs
from uam_pinn.sim.simulate import RunEnvironment, integrate_chunk, prepare_chunk
from uam_pinn.sim.vehicle import LiftCruiseVehicle

#: Third entry of a twin's generator key (seed, stream, index, TWIN_KEY, cut, twin); the
#: sensor model uses 1 (``dataset._tables``).
TWIN_KEY = 2


def oracle_error(original: np.ndarray, twins: np.ndarray) -> np.ndarray:
    """(..., H) 3-D position error (ft) of the oracle that forecasts the twins' mean:
    ``original`` (..., H, 3), ``twins`` (..., K, H, 3) (NaN: not valid).

    |original - twins' mean| is scaled by sqrt(K / (K + 1)): with the original and its K
    twins independent draws of one conditional distribution, E|original - mean of K|^2 is
    (1 + 1/K) times E|original - conditional mean|^2, the oracle's own squared error."""
    k = twins.shape[-3]
    return np.linalg.norm(original - twins.mean(axis=-3), axis=-1) * np.sqrt(k / (k + 1.0))


def twin_environment(env: RunEnvironment, cut_step: int, dt: float, rng: np.random.Generator,
                     params: DatasetConfig, stream: int) -> RunEnvironment:
    """``env`` with fresh Dryden noise from ``cut_step`` on and fresh gusts starting at or after
    ``cut_step * dt`` (drawn from ``rng``); everything before the cut kept."""
    n_t = len(env.turbulence_noise)
    if not 0 < cut_step < n_t:
        raise ValueError(f"cut_step = {cut_step}: must lie in 1..{n_t - 1} (the run's steps)")
    t_cut = cut_step * dt
    noise = env.turbulence_noise.copy()
    noise[cut_step:] = rng.standard_normal((n_t - cut_step, noise.shape[1])).astype(noise.dtype)
    start, dur, amp = run_gusts(rng, params, stream)
    old, new = env.gust_start < t_cut, start >= t_cut
    return replace(env, turbulence_noise=noise,
                   gust_start=np.concatenate([env.gust_start[old], start[new]]),
                   gust_duration=np.concatenate([env.gust_duration[old], dur[new]]),
                   gust_amplitude=np.concatenate([env.gust_amplitude[old], amp[new]]))


@dataclass(frozen=True)
class TwinFlights:
    """Re-flown runs and their twins (true states, ``STATES`` order, physical units).

    Attributes:
        original: (n, W, 12) each run's recorded window, re-flown (the data set's true states).
        at_cut: (n, C, K, 12) each twin's state at its cut (equal to the original's there).
        twins: (n, C, K, H, 12) each twin's state ``horizons_s`` after its cut, NaN beyond the
            window's end or where the twin diverged.
        cut_samples: (C,) window samples of the cuts; horizon_steps: (H,) samples per horizon.
        diverged: (n,) original run diverged; twin_diverged: (n, C, K).
    """

    original: np.ndarray
    at_cut: np.ndarray
    twins: np.ndarray
    cut_samples: np.ndarray
    horizon_steps: np.ndarray
    diverged: np.ndarray
    twin_diverged: np.ndarray


def fly_twins(specs: Sequence[RunSpec], params: DatasetConfig, seed: int, dt: float,
              cut_samples: Sequence[int], horizons_s: Sequence[float], n_twins: int,
              runs_per_chunk: int = 200, progress: Callable[[int], None] | None = None
              ) -> TwinFlights:
    """Re-fly ``specs`` (runs of one data set: the same ``params`` and ``seed``) and ``n_twins``
    twins of each cut at window samples ``cut_samples``; ``progress(k)`` after each k runs.

    Raises:
        ValueError: a cut outside the window, no twin, or a twin whose state at its cut is not
            the original's (the cut would leak the future).
    """
    window = int(round(params.segment_duration_s / dt)) + 1
    n_steps = int(round(params.run_duration_s / dt))
    cuts = np.asarray(cut_samples, dtype=int)
    hsteps = np.rint(np.asarray(horizons_s, dtype=float) / dt).astype(int)
    if n_twins < 1:
        raise ValueError(f"n_twins = {n_twins}: must be >= 1")
    if cuts.ndim != 1 or not len(cuts) or (cuts < 1).any() or (cuts >= window).any():
        raise ValueError(f"cut_samples = {list(cut_samples)}: each must lie in 1..{window - 1} "
                         "(samples of the recorded window)")
    if hsteps.ndim != 1 or not len(hsteps) or (hsteps < 1).any():
        raise ValueError(f"horizons_s = {list(horizons_s)}: must be positive, >= one step")
    n, n_c = len(specs), len(cuts)
    original = np.empty((n, window, 12))
    at_cut = np.empty((n, n_c, n_twins, 12))
    twins = np.full((n, n_c, n_twins, len(hsteps), 12), np.nan)
    diverged = np.zeros(n, dtype=bool)
    twin_div = np.zeros((n, n_c, n_twins), dtype=bool)
    per_spec = 1 + n_c * n_twins
    group = max(1, runs_per_chunk // per_spec)
    vehicle = LiftCruiseVehicle()
    for g0 in range(0, n, group):
        plans, envs = [], []
        for spec in specs[g0:g0 + group]:
            plan, env = run_inputs(spec, params, seed, dt)
            k0 = int(round(plan.window_start_s / dt))
            plans.append(plan)
            envs.append(env)
            for c, cut in enumerate(cuts):
                for k in range(n_twins):
                    rng = np.random.default_rng([seed, spec.stream, spec.index, TWIN_KEY, c, k])
                    plans.append(plan)
                    envs.append(twin_environment(env, k0 + int(cut), dt, rng, params,
                                                 spec.stream))
        with np.errstate(all="ignore"):
            res = integrate_chunk(vehicle, prepare_chunk(vehicle, plans, envs, dt), dt,
                                  n_steps, window)
        states = res.samples[:, :, :12]
        for j in range(len(plans) // per_spec):
            i, r = g0 + j, j * per_spec
            original[i] = states[r]
            diverged[i] = res.diverged[r]
            for c, cut in enumerate(cuts):
                rows = r + 1 + c * n_twins + np.arange(n_twins)
                at_cut[i, c] = states[rows, cut]
                if not np.array_equal(states[rows, :cut + 1], np.broadcast_to(
                        states[r, :cut + 1], (n_twins, cut + 1, 12))):
                    raise ValueError(f"run {specs[i].index}: a twin's past differs from the "
                                     f"original's before its cut at sample {cut}")
                ok = cut + hsteps < window
                block = twins[i, c]  # (K, H, 12) view
                block[:, ok] = states[rows][:, cut + hsteps[ok]]
                block[res.diverged[rows]] = np.nan
                twin_div[i, c] = res.diverged[rows]
        if progress is not None:
            progress(len(plans))
    return TwinFlights(original, at_cut, twins, cuts, hsteps, diverged, twin_div)
