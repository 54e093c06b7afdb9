"""Build the segment data sets: runs -> recorded 20 s windows -> Parquet, in parallel chunks.

Every run's categories (regime, reference, turbulence level) come from exact quotas shuffled
by a seeded permutation; everything else about a run is drawn from generators seeded by
(seed, stream, run index), so the bytes of a run do not depend on chunking or worker count.
Sensor noise and glitches use a separate generator per run, so switching them on or off does
not change the simulated trajectories.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import shutil
import tempfile
import threading
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

from uam_pinn.data.schema import (
    OOD_TURBULENCE_LEVEL,
    PARQUET_WRITE_OPTIONS,
    SEGMENT_COLUMNS,
    STATES,
    TRUE_STATES,
)
from uam_pinn.io import OutputError
from uam_pinn.physics.constants import KT_TO_FPS
from uam_pinn.physics.eom import state_derivative
from uam_pinn.sim.config import DatasetConfig
from uam_pinn.sim.reference import RunPlan, plan_run
from uam_pinn.sim.sensors import measure
from uam_pinn.sim.simulate import (
    LOGGED,
    ChunkResult,
    RunEnvironment,
    integrate_chunk,
    prepare_chunk,
)
from uam_pinn.sim.turbulence import (
    STATE_DIM,
    TURBULENCE_W20_KT,
    draw_gusts,
    mean_wind_ned,
)
from uam_pinn.sim.vehicle import LiftCruiseVehicle

#: Runs ``fn`` over ``jobs`` elsewhere and returns the results in job order, calling
#: ``on_result(i, result)`` as each arrives: ``remote(fn, jobs, on_result=...)``. The pipeline
#: hands one in for ``executor: ray`` (``uam_pinn.pipeline.executors.RayMap``).
TaskMap = Callable[..., list]

TRAIN_STREAM, OOD_STREAM = 0, 1
_ARROW_TYPES = {"segment_id": pa.int64(), "regime": pa.string(), "turbulence": pa.string(),
                "reference": pa.string(), "injected_glitch": pa.bool_(), "glitch_state": pa.int8()}
#: Schema of the segment files (floats unless listed above).
_SCHEMA = pa.schema([(name, _ARROW_TYPES.get(name, pa.float64())) for name in SEGMENT_COLUMNS])
#: Per-segment label columns (constant over a segment; RunSpec attributes of the same name).
_LABELS = ("regime", "turbulence", "reference")
#: Segments per Parquet row group: what a reader holds in memory at once (~170 MB decoded).
ROW_GROUP_SEGMENTS = 100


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


def run_specs(params: DatasetConfig, seed: int, stream: int) -> list[RunSpec]:
    """Categories of every run of one stream, shuffled reproducibly and independently per axis."""
    n = params.n_segments if stream == TRAIN_STREAM else params.n_ood_segments
    rng = np.random.default_rng([seed, stream, 2**31 - 1])
    regimes = rng.permutation(quotas(params.regime_fractions, n))
    references = rng.permutation(quotas(params.reference_fractions, n))
    if stream == TRAIN_STREAM:
        turbulence = rng.permutation(quotas(params.turbulence_fractions, n))
    else:
        turbulence = [OOD_TURBULENCE_LEVEL] * n
    return [RunSpec(i, str(regimes[i]), str(references[i]), str(turbulence[i]), stream)
            for i in range(n)]


def run_gusts(rng: np.random.Generator, params: DatasetConfig, stream: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The discrete 1-cosine gusts of one run of ``stream``: ``turbulence.draw_gusts`` with the
    stream's amplitude range, peak speeds mapped from U[0, hi] onto U[lo, hi] (ft/s), directions
    kept. Returns (start (k,) s, duration (k,) s, amplitude (k, 3) NED ft/s)."""
    wind = params.wind
    amp_lo, amp_hi = (wind.gust_amplitude_fps if stream == TRAIN_STREAM
                      else params.ood.gust_amplitude_fps)
    t0, dur, amp = draw_gusts(rng, wind.gusts_max, params.run_duration_s, max(amp_hi, 1e-9),
                              tuple(wind.gust_duration_s))
    norm = np.linalg.norm(amp, axis=1, keepdims=True)
    amp = np.where(norm > 0, amp / np.maximum(norm, 1e-12) * (amp_lo + norm / max(amp_hi, 1e-9)
                                                              * (amp_hi - amp_lo)), 0.0)
    return t0, dur, amp


def _environment(rng: np.random.Generator, spec: RunSpec, params: DatasetConfig,
                 n_steps: int) -> RunEnvironment:
    wind = params.wind
    if spec.stream == TRAIN_STREAM:
        speed_kt = rng.uniform(*wind.mean_speed_kt)
        w20 = TURBULENCE_W20_KT[spec.turbulence] * KT_TO_FPS
    else:
        speed_kt = rng.uniform(*params.ood.mean_speed_kt)
        w20 = TURBULENCE_W20_KT["severe"] * params.ood.turbulence_scale * KT_TO_FPS
    wind_ned = mean_wind_ned(np.array([speed_kt * KT_TO_FPS]), np.array([rng.uniform(-np.pi, np.pi)]))[0]
    t0, dur, amp = run_gusts(rng, params, spec.stream)
    init = rng.standard_normal(STATE_DIM)
    noise = rng.standard_normal((n_steps + 1, 3)).astype(np.float32)
    return RunEnvironment(w20, wind_ned, t0, dur, amp, noise, init)


def run_inputs(spec: RunSpec, params: DatasetConfig, seed: int, dt: float
               ) -> tuple[RunPlan, RunEnvironment]:
    """The reference plan and disturbances of one run, drawn from its own generator
    (seed, stream, index): exactly what the data set simulated for it."""
    n_steps = int(round(params.run_duration_s / dt))
    t = np.arange(n_steps + 1) * dt
    rng = np.random.default_rng([seed, spec.stream, spec.index])
    env = _environment(rng, spec, params, n_steps)
    plan = plan_run(rng, spec.regime, spec.reference, t, params.segment_duration_s, env.wind_ned,
                    takeoff_landing_fraction=params.takeoff_landing_fraction)
    return plan, env


def _simulate(specs: list[RunSpec], params: DatasetConfig, seed: int, dt: float,
              progress: Callable[[int], None] | None) -> ChunkResult:
    """Draw every run's plan and disturbances from its own generators and integrate the chunk."""
    n_steps = int(round(params.run_duration_s / dt))
    window = int(round(params.segment_duration_s / dt)) + 1
    plans, envs = [], []
    for spec in specs:
        plan, env = run_inputs(spec, params, seed, dt)
        plans.append(plan)
        envs.append(env)
    vehicle = LiftCruiseVehicle()
    inputs = prepare_chunk(vehicle, plans, envs, dt)
    del plans, envs  # their copies of the references and noise are in ``inputs`` now
    with np.errstate(all="ignore"):  # diverged runs may overflow; they are flagged below
        return integrate_chunk(vehicle, inputs, dt, n_steps, window, progress)


def _segment_id(spec: RunSpec, params: DatasetConfig) -> int:
    """Training segments are numbered 0..n-1, OOD segments from n on (one id space)."""
    return spec.index + (0 if spec.stream == TRAIN_STREAM else params.n_segments)


def _tables(specs: list[RunSpec], samples: np.ndarray, rows: np.ndarray, params: DatasetConfig,
            seed: int, dt: float) -> Iterator[pa.Table]:
    """The runs ``specs`` (recorded in ``samples[rows]``) as Arrow tables of at most
    ``ROW_GROUP_SEGMENTS`` segments; an empty list gives one empty table with the schema.

    Building one row group at a time keeps a chunk's memory at its raw samples plus one row
    group, instead of a second copy of the whole chunk.
    """
    window = samples.shape[1]
    for start in range(0, max(len(specs), 1), ROW_GROUP_SEGMENTS):
        stop = min(start + ROW_GROUP_SEGMENTS, len(specs))
        group = specs[start:stop]
        # (variable, run, sample) copy: each logged column of the row group is then one
        # contiguous array, with no per-run pieces to concatenate. Transposed run by run, the
        # source stays in cache (3x faster than one transposing copy of the group).
        cols = np.empty((samples.shape[2], len(group), window))
        true_cols = np.empty((len(STATES), len(group), window))
        flags, glitch_states = [], []
        for j, spec in enumerate(group):
            run = samples[rows[start + j]]
            cols[:, j] = run.T
            true_cols[:, j] = cols[:12, j]
            states, flagged, glitch_state = measure(
                np.random.default_rng([seed, spec.stream, spec.index, 1]), run[:, :12],
                params.sensor_noise, params.glitches)
            cols[:12, j] = states.T  # the recorded (noisy) states replace the clean ones
            flags.append(flagged)
            glitch_states.append(glitch_state)
        arrays = {name: pa.array(cols[i].reshape(-1)) for i, name in enumerate(LOGGED)}
        arrays.update({name: pa.array(true_cols[i].reshape(-1))
                       for i, name in enumerate(TRUE_STATES)})
        arrays["segment_id"] = pa.array(np.repeat(
            np.array([_segment_id(s, params) for s in group], dtype=np.int64), window))
        arrays["t"] = pa.array(np.tile(np.arange(window) * dt, len(group)))
        arrays["injected_glitch"] = pa.array(np.concatenate(flags) if flags else [], pa.bool_())
        arrays["glitch_state"] = pa.array(np.concatenate(glitch_states) if flags else [], pa.int8())
        for name in _LABELS:
            # A label is constant over a segment: repeat its index and take from the few
            # distinct strings (converting millions of Python strings costs ~1 s per chunk).
            values = [getattr(s, name) for s in group]
            distinct = sorted(set(values))
            index = np.repeat(np.array([distinct.index(v) for v in values], dtype=np.int64), window)
            arrays[name] = pa.array(distinct, type=pa.string()).take(pa.array(index, pa.int64()))
        yield pa.table({name: arrays[name].cast(_SCHEMA.field(name).type)
                        for name in SEGMENT_COLUMNS})


def _by_stream(specs: list[RunSpec], result: ChunkResult, dt: float
               ) -> dict[int, tuple[list[RunSpec], np.ndarray, list[int], dict[str, np.ndarray]]]:
    """Split a chunk's result by stream: (kept specs, their rows in the chunk, indices of the
    diverged runs, consistency statistics of the kept runs)."""
    out = {}
    streams = np.array([s.stream for s in specs])
    for stream in dict.fromkeys(int(s) for s in streams):
        rows = np.flatnonzero(streams == stream)
        keep = rows[~result.diverged[rows]]
        diverged = [specs[i].index for i in rows[result.diverged[rows]]]
        stats = _consistency_stats(LiftCruiseVehicle(), result.samples, keep, dt)
        out[stream] = ([specs[i] for i in keep], keep, diverged, stats)
    return out


def simulate_specs(specs: list[RunSpec], params: DatasetConfig, seed: int, dt: float,
                   progress: Callable[[int], None] | None = None
                   ) -> tuple[pa.Table, list[int], dict[str, np.ndarray]]:
    """Simulate the runs of ONE stream as one vectorised chunk, in memory.

    Returns:
        (table, indices of diverged runs, consistency statistics of the clean recorded data:
        ``eom_abs_max`` = max |stored derivative - EoM(stored state, stored forces)| and sums of
        squares of central-difference minus stored derivative per state, see
        ``consistency_metrics``).
    """
    if len({s.stream for s in specs}) != 1:
        raise ValueError("simulate_specs takes the runs of one stream")
    result = _simulate(specs, params, seed, dt, progress)
    ((kept, rows, diverged, stats),) = _by_stream(specs, result, dt).values()
    table = pa.concat_tables(list(_tables(kept, result.samples, rows, params, seed, dt)))
    return table, diverged, stats


def _consistency_stats(vehicle: LiftCruiseVehicle, samples: np.ndarray, rows: np.ndarray,
                       dt: float, batch: int = 50) -> dict[str, np.ndarray]:
    """EoM and central-difference statistics of the runs ``rows``, 50 runs at a time (memory)."""
    eom_max, cd_sq, ref_sq, count = 0.0, np.zeros(12), np.zeros(12), 0
    for start in range(0, len(rows), batch):
        # Column-major copy: every per-variable slice below is then contiguous (2.6x faster).
        block = np.asfortranarray(samples[rows[start:start + batch], :, :30])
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


def chunk_bounds(n_runs: int, chunk_size: int, workers: int) -> list[tuple[int, int]]:
    """Split ``n_runs`` runs into chunks of at most ``chunk_size`` that keep ``workers`` busy.

    A step costs about 1.1 ms of numpy call overhead plus 2.8 us per run, so fewer, larger
    chunks are faster: the count is the smallest multiple of ``workers`` that respects
    ``chunk_size`` (at most one chunk per run), and sizes differ by at most one run.
    """
    n_chunks = max(-(-n_runs // chunk_size), workers)  # at least one chunk per worker
    n_chunks = -(-n_chunks // workers) * workers  # whole rounds of the workers
    n_chunks = max(1, min(n_chunks, n_runs))
    edges = [n_runs * c // n_chunks for c in range(n_chunks + 1)]
    return list(zip(edges[:-1], edges[1:]))


#: What a chunk returns per stream: (part file path or the part's bytes, diverged run indices,
#: consistency statistics). Parts are uncompressed Arrow IPC files, one record batch per row
#: group of the final Parquet file: 2-5x cheaper to write and read back than Parquet parts,
#: and the merge encodes each batch once (measured: part write 0.3 vs 1.9 s, merge 2.2 vs
#: 3.5 s per 550 runs).
ChunkOut = dict[int, tuple["str | pa.Buffer", list[int], dict[str, np.ndarray]]]


def _write_parts(specs: list[RunSpec], params: DatasetConfig, seed: int, dt: float,
                 sinks: dict[int, "str | pa.BufferOutputStream"], progress: Callable[[int], None] | None
                 ) -> dict[int, tuple[list[int], dict[str, np.ndarray]]]:
    """Simulate one chunk and write each stream's segments to its sink (path or buffer) as an
    Arrow IPC file, one record batch per future row group."""
    result = _simulate(specs, params, seed, dt, progress)
    out = {}
    for stream, (kept, rows, diverged, stats) in _by_stream(specs, result, dt).items():
        with ipc.new_file(sinks[stream], _SCHEMA) as writer:
            for table in _tables(kept, result.samples, rows, params, seed, dt):
                writer.write_table(table)  # one record batch: each column is one array
        out[stream] = (diverged, stats)
    return out


def _run_chunk(specs: list[RunSpec], params: DatasetConfig, seed: int, dt: float,
               part_paths: dict[int, str], progress: Callable[[int], None] | None) -> ChunkOut:
    done = _write_parts(specs, params, seed, dt, part_paths, progress)
    return {s: (part_paths[s], div, stats) for s, (div, stats) in done.items()}


def _chunk_bytes(args: tuple) -> ChunkOut:
    """Ray task: one chunk's part file bytes per stream (the bytes ``_run_chunk`` writes)."""
    specs, params, seed, dt = args
    sinks = {s: pa.BufferOutputStream() for s in {spec.stream for spec in specs}}
    done = _write_parts(specs, params, seed, dt, sinks, None)
    return {s: (sinks[s].getvalue(), div, stats) for s, (div, stats) in done.items()}


def _run_chunks_remote(chunks: list[list[RunSpec]], params: DatasetConfig, seed: int,
                       dt: float, parts: list[dict[int, str]], remote: TaskMap,
                       on_chunk: Callable[[int, ChunkOut], None]) -> None:
    """The chunks as remote tasks (e.g. Ray); each chunk's bytes are written to its part
    files on arrival and handed to ``on_chunk``."""

    def arrived(c: int, result: ChunkOut) -> None:
        for stream, (data, _, _) in result.items():
            Path(parts[c][stream]).write_bytes(memoryview(data))
        on_chunk(c, {s: (parts[c][s], div, stats) for s, (_, div, stats) in result.items()})

    remote(_chunk_bytes, [(chunk, params, seed, dt) for chunk in chunks], on_result=arrived)


_PROGRESS_QUEUE = None  # set in each pool worker by ``_init_worker``


def _init_worker(progress_queue) -> None:
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = progress_queue


def _worker(args: tuple) -> ChunkOut:
    pending = [0]

    def tick(k: int) -> None:  # batch the progress updates to keep queue traffic low
        pending[0] += k
        if pending[0] >= 200:
            _PROGRESS_QUEUE.put(pending[0])
            pending[0] = 0

    return _run_chunk(*args, tick)


def _run_local(chunks: list[list[RunSpec]], params: DatasetConfig, seed: int, dt: float,
               parts: list[dict[int, str]], workers: int, bar,
               on_chunk: Callable[[int, ChunkOut], None]) -> None:
    """The chunks in this process (one worker) or on a process pool, with a shared progress
    bar; each chunk's result goes to ``on_chunk`` as soon as it and those before it are done."""
    if workers <= 1 or len(chunks) == 1:
        for c, chunk in enumerate(chunks):
            on_chunk(c, _run_chunk(chunk, params, seed, dt, parts[c], bar.update))
        return
    # A plain queue handed to the workers at start-up (a Manager would add a server process).
    progress_queue = multiprocessing.get_context().Queue()
    stop = threading.Event()

    def pump() -> None:
        while not stop.is_set():
            try:
                bar.update(progress_queue.get(timeout=0.2))
            except queue.Empty:
                pass

    pumper = threading.Thread(target=pump, daemon=True)
    pumper.start()
    jobs = [(chunk, params, seed, dt, parts[c]) for c, chunk in enumerate(chunks)]
    try:
        with ProcessPoolExecutor(max_workers=min(workers, len(chunks)), initializer=_init_worker,
                                 initargs=(progress_queue,)) as pool:
            for c, result in enumerate(pool.map(_worker, jobs)):  # in chunk order
                on_chunk(c, result)
    finally:
        stop.set()
        pumper.join()
        progress_queue.close()


def write_datasets(outputs: list[tuple[list[RunSpec], Path]], params: DatasetConfig,
                   seed: int, dt: float, workers: int, desc: str = "simulate",
                   remote: TaskMap | None = None) -> list[tuple[list[int], dict[str, float]]]:
    """Simulate the runs of several files (e.g. training and OOD) and write each atomically.

    All runs share one set of chunks (``chunk_bounds``), so a small file (the OOD set) does not
    get a poorly filled chunk of its own; chunks run on ``workers`` processes, or through
    ``remote`` (a task map such as ``uam_pinn.pipeline.executors.RayMap``) when given. Each chunk writes one part file per output it holds runs
    of (Arrow IPC, see ``ChunkOut``), and the parts are appended to each output's Parquet file
    in run order as the chunks finish (``_Merger``); the files replace ``dest`` at the end.

    Args:
        outputs: (runs, destination) per file; the runs of one file share one stream.

    Returns:
        Per output: (indices of runs that diverged and were left out of the file, consistency
        metrics of its clean recorded data).
    """
    for specs, dest in outputs:
        if not specs:
            raise ValueError(f"no runs to simulate for {dest}")
        if len({s.stream for s in specs}) != 1:
            raise ValueError(f"the runs for {dest} mix streams")
    if len({specs[0].stream for specs, _ in outputs}) != len(outputs):
        raise ValueError("two outputs with runs of the same stream")
    from tqdm import tqdm

    dest_of = {specs[0].stream: dest for specs, dest in outputs}
    every = [spec for specs, _ in outputs for spec in specs]
    chunks = [every[a:b] for a, b in chunk_bounds(len(every), params.chunk_size, workers)]
    n_steps = int(round(params.run_duration_s / dt))
    tmp_dirs: dict[int, Path] = {}
    try:
        try:
            for stream, dest in dest_of.items():
                dest.parent.mkdir(parents=True, exist_ok=True)
                tmp_dirs[stream] = Path(tempfile.mkdtemp(prefix=f".{dest.name}.parts.",
                                                         dir=dest.parent))
        except OSError as err:
            raise OutputError(f"cannot write {dest}: {err.strerror or err}") from None
        parts = [{s: str(tmp_dirs[s] / f"part{c:05d}.arrow") for s in {x.stream for x in chunk}}
                 for c, chunk in enumerate(chunks)]
        bar = tqdm(total=len(chunks) * n_steps, desc=desc, unit="step", unit_scale=True,
                   mininterval=1.0)
        merged = {s: tmp_dirs[s] / "merged.parquet" for s in dest_of}
        try:
            with _Merger(merged) as merger:
                if remote is not None:
                    def on_chunk(c: int, result: ChunkOut) -> None:
                        bar.update(n_steps)
                        merger.add(c, result)

                    _run_chunks_remote(chunks, params, seed, dt, parts, remote, on_chunk)
                else:
                    _run_local(chunks, params, seed, dt, parts, workers, bar, merger.add)
            for stream, dest in dest_of.items():
                os.replace(merged[stream], dest)
        except OSError as err:  # a part or output file could not be written (disk full, ...)
            names = ", ".join(str(dest) for _, dest in outputs)
            raise OutputError(f"cannot write {names}: {err.strerror or err}") from None
        bar.close()
        summary = []
        for specs, _ in outputs:
            mine = [r[specs[0].stream] for r in merger.results if specs[0].stream in r]
            summary.append(([d for _, div, _ in mine for d in div],
                            consistency_metrics([st for _, _, st in mine])))
        return summary
    finally:
        for tmp_dir in tmp_dirs.values():
            shutil.rmtree(tmp_dir, ignore_errors=True)


class _Merger:
    """Appends the chunks' Arrow IPC parts to each output's Parquet file, in chunk order, as
    the chunks finish: the first chunk's rows are encoded while the last chunk still builds
    its tables. One row group per record batch; a part is deleted once appended.

    Args:
        files: output file per stream (temporary names; the caller moves them into place).
    """

    def __init__(self, files: dict[int, Path]) -> None:
        self._files = files
        self._writers: dict[int, pq.ParquetWriter] = {}
        self._waiting: dict[int, ChunkOut] = {}
        self.results: list[ChunkOut] = []  # the chunks' results, in chunk order

    def __enter__(self) -> "_Merger":
        for stream, path in self._files.items():
            self._writers[stream] = pq.ParquetWriter(path, _SCHEMA, **PARQUET_WRITE_OPTIONS)
        return self

    def add(self, c: int, result: ChunkOut) -> None:
        """Chunk ``c`` is done; append it and any waiting chunks that now follow in order."""
        self._waiting[c] = result
        while len(self.results) in self._waiting:
            ready = self._waiting.pop(len(self.results))
            for stream, (part, _, _) in ready.items():
                with pa.memory_map(part) as source:
                    reader = ipc.open_file(source)
                    for b in range(reader.num_record_batches):
                        batch = reader.get_batch(b)
                        self._writers[stream].write_batch(batch,
                                                          row_group_size=max(batch.num_rows, 1))
                os.remove(part)
            self.results.append(ready)

    def __exit__(self, *exc) -> None:
        for writer in self._writers.values():
            writer.close()


def write_dataset(specs: list[RunSpec], params: DatasetConfig, seed: int, dt: float,
                  dest: Path, workers: int, desc: str = "simulate",
                  remote: TaskMap | None = None) -> tuple[list[int], dict[str, float]]:
    """``write_datasets`` for one file."""
    return write_datasets([(specs, dest)], params, seed, dt, workers, desc, remote)[0]
