"""Build the segment data sets: runs -> recorded 20 s windows -> Parquet, in parallel chunks.

Every run's categories (regime, reference, turbulence level) come from exact quotas shuffled
by a seeded permutation; everything else about a run is drawn from generators seeded by
(seed, stream, run index), so the bytes of a run do not depend on chunking or worker count.
Sensor noise and glitches use a separate generator per run, so switching them on or off does
not change the simulated trajectories.
"""

from __future__ import annotations

import os
import queue
import shutil
import tempfile
import threading
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import Manager
from pathlib import Path
from typing import Callable

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from uam_pinn.data.schema import (
    OOD_TURBULENCE_LEVEL,
    REFERENCES,
    REGIMES,
    SEGMENT_COLUMNS,
    STATES,
    TURBULENCE_LEVELS,
)
from uam_pinn.params import SimulateParams
from uam_pinn.physics.eom import state_derivative
from uam_pinn.sim.reference import plan_run
from uam_pinn.sim.simulate import LOGGED, RunEnvironment, simulate_chunk
from uam_pinn.sim.turbulence import STATE_DIM, TURBULENCE_W20_KT, draw_gusts, mean_wind_ned
from uam_pinn.vehicle import KT_TO_FPS, LiftCruiseVehicle
from uam_pinn.io import OutputError

TRAIN_STREAM, OOD_STREAM = 0, 1
#: Floor of the glitch size per state group (ft, ft/s, rad/s, rad): a glitch on a nearly
#: constant signal must still be an outlier.
_GLITCH_FLOOR = np.array([1.0] * 3 + [0.5] * 3 + [0.01] * 3 + [0.01] * 3)


_ARROW_TYPES = {"segment_id": pa.int64(), "regime": pa.string(), "turbulence": pa.string(),
                "reference": pa.string(), "injected_glitch": pa.bool_(), "glitch_state": pa.int8()}


@dataclass(frozen=True)
class RunSpec:
    """What one run is: index, categories and the stream (training or OOD) it belongs to."""

    index: int
    regime: str
    reference: str
    turbulence: str
    stream: int


def quotas(fractions: dict[str, float], n: int) -> list[str]:
    """Exactly ``n`` labels in the given proportions (largest-remainder rounding), unshuffled."""
    names = list(fractions)
    raw = np.array([fractions[k] * n for k in names])
    counts = np.floor(raw).astype(int)
    for i in np.argsort(-(raw - counts), kind="stable")[: n - counts.sum()]:
        counts[i] += 1
    return [name for name, c in zip(names, counts) for _ in range(c)]


def run_specs(params: SimulateParams, seed: int, stream: int) -> list[RunSpec]:
    """Categories of every run of one stream, shuffled reproducibly and independently per axis."""
    n = params.n_segments if stream == TRAIN_STREAM else params.n_ood_segments
    rng = np.random.default_rng([seed, stream, 2**31 - 1])
    regimes = rng.permutation(quotas(params.regime_fractions.model_dump(), n))
    references = rng.permutation(quotas(params.reference_fractions.model_dump(), n))
    if stream == TRAIN_STREAM:
        turbulence = rng.permutation(quotas(params.turbulence_fractions.model_dump(), n))
    else:
        turbulence = [OOD_TURBULENCE_LEVEL] * n
    return [RunSpec(i, str(regimes[i]), str(references[i]), str(turbulence[i]), stream)
            for i in range(n)]


def _environment(rng: np.random.Generator, spec: RunSpec, params: SimulateParams,
                 n_steps: int) -> RunEnvironment:
    wind = params.wind
    if spec.stream == TRAIN_STREAM:
        speed_kt = rng.uniform(*wind.mean_speed_kt)
        w20 = TURBULENCE_W20_KT[spec.turbulence] * KT_TO_FPS
        amp_lo, amp_hi = wind.gust_amplitude_fps
    else:
        speed_kt = rng.uniform(*params.ood.mean_speed_kt)
        w20 = TURBULENCE_W20_KT["severe"] * params.ood.turbulence_scale * KT_TO_FPS
        amp_lo, amp_hi = params.ood.gust_amplitude_fps
    wind_ned = mean_wind_ned(np.array([speed_kt * KT_TO_FPS]), np.array([rng.uniform(-np.pi, np.pi)]))[0]
    t0, dur, amp = draw_gusts(rng, wind.gusts_max, params.run_duration_s, max(amp_hi, 1e-9),
                              tuple(wind.gust_duration_s))
    # Map peak speeds from U[0, hi] onto U[lo, hi], keeping directions.
    norm = np.linalg.norm(amp, axis=1, keepdims=True)
    amp = np.where(norm > 0, amp / np.maximum(norm, 1e-12) * (amp_lo + norm / max(amp_hi, 1e-9)
                                                              * (amp_hi - amp_lo)), 0.0)
    init = rng.standard_normal(STATE_DIM)
    noise = rng.standard_normal((n_steps + 1, 3)).astype(np.float32)
    return RunEnvironment(w20, wind_ned, t0, dur, amp, noise, init)


def _corrupt(rng: np.random.Generator, states: np.ndarray, params: SimulateParams
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Add sensor noise and glitches to one segment's states (n_t, 12)."""
    n_t = states.shape[0]
    noisy = states.copy()
    sn = params.sensor_noise
    sigma = np.repeat([sn.position_ft, sn.velocity_fps, sn.rate_rps, sn.angle_rad], 3)
    eta = rng.standard_normal(states.shape)
    if sn.enabled:
        noisy += eta * sigma
    flagged = rng.random(n_t) < params.glitches.rate
    which = rng.integers(0, len(STATES), n_t)
    sign = rng.choice([-1.0, 1.0], n_t)
    size = params.glitches.magnitude_sigma * np.maximum(states.std(axis=0), _GLITCH_FLOOR)
    rows = np.flatnonzero(flagged)
    noisy[rows, which[rows]] += sign[rows] * size[which[rows]]
    glitch_state = np.where(flagged, which, -1).astype(np.int8)
    return noisy, flagged, glitch_state


def simulate_specs(specs: list[RunSpec], params: SimulateParams, seed: int, dt: float,
                   progress: Callable[[int], None] | None = None
                   ) -> tuple[pa.Table, list[int], dict[str, np.ndarray]]:
    """Simulate a list of runs as one vectorised chunk.

    Returns:
        (table, indices of diverged runs, consistency statistics of the clean recorded data:
        ``eom_abs_max`` = max |stored derivative - EoM(stored state, stored forces)| and sums of
        squares of central-difference minus stored derivative per state, see
        ``consistency_metrics``).
    """
    n_steps = int(round(params.run_duration_s / dt))
    window = int(round(params.segment_duration_s / dt)) + 1
    t = np.arange(n_steps + 1) * dt
    plans, envs = [], []
    for spec in specs:
        rng = np.random.default_rng([seed, spec.stream, spec.index])
        env = _environment(rng, spec, params, n_steps)
        plans.append(plan_run(rng, spec.regime, spec.reference, t, params.segment_duration_s,
                              env.wind_ned))
        envs.append(env)
    vehicle = LiftCruiseVehicle()
    with np.errstate(all="ignore"):  # diverged runs may overflow; they are flagged below
        result = simulate_chunk(vehicle, plans, envs, dt, n_steps, window, progress)
    del plans, envs  # the references and noise of the chunk are no longer needed
    stats = _consistency_stats(vehicle, result.samples, ~result.diverged, dt)
    columns: dict[str, list[np.ndarray]] = {c: [] for c in SEGMENT_COLUMNS}
    diverged = []
    id_offset = 0 if specs[0].stream == TRAIN_STREAM else params.n_segments
    for i, spec in enumerate(specs):
        if result.diverged[i]:
            diverged.append(spec.index)
            continue
        samples = result.samples[i]
        states, flagged, glitch_state = _corrupt(
            np.random.default_rng([seed, spec.stream, spec.index, 1]), samples[:, :12], params)
        values = dict(zip(LOGGED, samples.T))
        values.update(zip(STATES, states.T))
        columns["segment_id"].append(np.full(window, id_offset + spec.index, dtype=np.int64))
        columns["t"].append(np.arange(window) * dt)
        for name, label in (("regime", spec.regime), ("turbulence", spec.turbulence),
                            ("reference", spec.reference)):
            columns[name].append(np.full(window, label, dtype=object))
        for name in LOGGED:
            columns[name].append(values[name])
        columns["injected_glitch"].append(flagged)
        columns["glitch_state"].append(glitch_state)
    arrays = {}
    for name in SEGMENT_COLUMNS:
        # Explicit types, so a chunk whose runs all diverged still has the file's schema.
        kind = _ARROW_TYPES.get(name, pa.float64())
        arrays[name] = pa.array(np.concatenate(columns[name]) if columns[name] else [], type=kind)
    return pa.table(arrays), diverged, stats


def _consistency_stats(vehicle: LiftCruiseVehicle, samples: np.ndarray, keep: np.ndarray,
                       dt: float, batch: int = 50) -> dict[str, np.ndarray]:
    """EoM and central-difference statistics of the kept runs, 50 runs at a time (memory)."""
    eom_max, cd_sq, ref_sq, count = 0.0, np.zeros(12), np.zeros(12), 0
    rows = np.flatnonzero(keep)
    for start in range(0, len(rows), batch):
        block = samples[rows[start:start + batch]]
        state, sdot, fm = block[..., 0:12], block[..., 12:24], block[..., 24:30]
        eom_max = max(eom_max, float(np.max(np.abs(state_derivative(state, fm, vehicle.body)
                                                   - sdot))))
        diff = (state[:, 2:] - state[:, :-2]) / (2.0 * dt) - sdot[:, 1:-1]
        cd_sq += np.sum(diff ** 2, axis=(0, 1))
        ref_sq += np.sum(sdot[:, 1:-1] ** 2, axis=(0, 1))
        count += diff.shape[0] * diff.shape[1]
    return {"eom_abs_max": np.array(eom_max), "cd_sq": cd_sq, "ref_sq": ref_sq,
            "count": np.array(count)}


def consistency_metrics(stats: list[dict[str, np.ndarray]]) -> dict[str, float]:
    """Combine per-chunk statistics into metrics.

    ``eom_residual_abs_max``: largest |stored derivative - EoM(stored state, forces)| (should be
    float round-off); ``central_diff_rms.<state>``: RMS of the central difference of the stored
    state minus the stored derivative, and ``central_diff_rel.<state>`` the same relative to the
    RMS of the derivative (O(dt^2) for a smooth trajectory).
    """
    out = {"eom_residual_abs_max": float(max(s["eom_abs_max"] for s in stats))}
    count = sum(int(s["count"]) for s in stats)
    cd = sum(s["cd_sq"] for s in stats)
    ref = sum(s["ref_sq"] for s in stats)
    for i, name in enumerate(STATES):
        out[f"central_diff_rms.{name}"] = float(np.sqrt(cd[i] / max(count, 1)))
        out[f"central_diff_rel.{name}"] = float(np.sqrt(cd[i] / max(ref[i], 1e-300)))
    return out


def _run_chunk(specs: list[RunSpec], params: SimulateParams, seed: int, dt: float,
               part_path: str, progress: Callable[[int], None] | None
               ) -> tuple[str, list[int], dict[str, np.ndarray]]:
    table, diverged, stats = simulate_specs(specs, params, seed, dt, progress)
    pq.write_table(table, part_path, compression="zstd", row_group_size=max(table.num_rows, 1))
    return part_path, diverged, stats


def _chunk_parquet(args: tuple) -> tuple[pa.Buffer, list[int], dict[str, np.ndarray]]:
    """Ray task: one chunk as Parquet bytes (the same bytes ``_run_chunk`` writes to disk)."""
    specs, params, seed, dt = args
    table, diverged, stats = simulate_specs(specs, params, seed, dt, None)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd", row_group_size=max(table.num_rows, 1))
    return sink.getvalue(), diverged, stats


def _run_chunks_on_ray(chunks: list[list[RunSpec]], params: SimulateParams, seed: int,
                       dt: float, tmp_dir: Path, done: Callable[[], None]
                       ) -> list[tuple[str, list[int], dict[str, np.ndarray]]]:
    """The chunks as Ray tasks; each chunk's bytes are written to its part file on arrival."""
    from uam_pinn.ray_tasks import map_tasks

    def arrived(c: int, result: tuple) -> None:
        (tmp_dir / f"part{c:05d}.parquet").write_bytes(memoryview(result[0]))
        done()

    results = map_tasks(_chunk_parquet, [(chunk, params, seed, dt) for chunk in chunks],
                        address=params.ray_address, key="simulate.executor",
                        num_cpus=params.ray_cpus_per_chunk, on_result=arrived)
    return [(str(tmp_dir / f"part{c:05d}.parquet"), div, stats)
            for c, (_, div, stats) in enumerate(results)]


def _worker(args: tuple) -> tuple[str, list[int], dict[str, np.ndarray]]:
    *chunk_args, progress_queue = args
    pending = [0]

    def tick(k: int) -> None:  # batch the progress updates to keep queue traffic low
        pending[0] += k
        if pending[0] >= 200:
            progress_queue.put(pending[0])
            pending[0] = 0

    return _run_chunk(*chunk_args, tick)


def write_dataset(specs: list[RunSpec], params: SimulateParams, seed: int, dt: float,
                  dest: Path, workers: int, desc: str = "simulate"
                  ) -> tuple[list[int], dict[str, float]]:
    """Simulate ``specs`` in chunks on ``workers`` processes (or as Ray tasks when
    ``params.executor`` is 'ray') and write one Parquet file atomically.

    Returns:
        (indices of runs that diverged and were left out of the file, consistency metrics).
    """
    if not specs:
        raise ValueError(f"no runs to simulate for {dest}")
    if params.executor == "ray":
        from uam_pinn.ray_tasks import require_ray

        require_ray("simulate.executor")  # before any work
    from tqdm import tqdm

    chunks = [specs[i:i + params.chunk_size] for i in range(0, len(specs), params.chunk_size)]
    n_steps = int(round(params.run_duration_s / dt))
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp_dir = Path(tempfile.mkdtemp(prefix=f".{dest.name}.parts.", dir=dest.parent))
    except OSError as err:
        raise OutputError(f"cannot write {dest}: {err.strerror or err}") from None
    try:
        bar = tqdm(total=len(chunks) * n_steps, desc=desc, unit="step", unit_scale=True,
                   mininterval=1.0)
        if params.executor == "ray":
            results = _run_chunks_on_ray(chunks, params, seed, dt, tmp_dir,
                                         lambda: bar.update(n_steps))
        elif workers <= 1 or len(chunks) == 1:
            results = [_run_chunk(chunk, params, seed, dt, str(tmp_dir / f"part{c:05d}.parquet"),
                                  bar.update) for c, chunk in enumerate(chunks)]
        else:
            with Manager() as manager:
                progress_queue = manager.Queue()
                stop = threading.Event()

                def pump() -> None:
                    while not stop.is_set():
                        try:
                            bar.update(progress_queue.get(timeout=0.2))
                        except queue.Empty:
                            pass

                pumper = threading.Thread(target=pump, daemon=True)
                pumper.start()
                jobs = [(chunk, params, seed, dt, str(tmp_dir / f"part{c:05d}.parquet"),
                         progress_queue) for c, chunk in enumerate(chunks)]
                with ProcessPoolExecutor(max_workers=min(workers, len(chunks))) as pool:
                    results = list(pool.map(_worker, jobs))
                stop.set()
                pumper.join()
        parts = [p for p, _, _ in results]
        diverged = [d for _, div, _ in results for d in div]
        bar.close()
        tmp_file = tmp_dir / "merged.parquet"
        schema = pq.read_schema(parts[0])
        with pq.ParquetWriter(tmp_file, schema, compression="zstd") as writer:
            for part in parts:
                pf = pq.ParquetFile(part)
                for g in range(pf.num_row_groups):
                    writer.write_table(pf.read_row_group(g))
        os.replace(tmp_file, dest)
    except OSError as err:
        raise OutputError(f"cannot write {dest}: {err.strerror or err}") from None
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    return diverged, consistency_metrics([st for _, _, st in results])
