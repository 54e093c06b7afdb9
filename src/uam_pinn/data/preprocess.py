"""The preprocess pipeline: filter -> augment -> split -> normalise, streamed by segment chunks.

Pass 1 reads the raw file in chunks of whole segments, filters outliers, optionally smooths,
appends numerical derivatives and writes the cleaned segments to a temporary file, collecting
per-segment labels and extremes. The split and the scaler (training segments only) are then
fixed, and pass 2 adds the normalised columns and routes each segment to its split file. Memory
stays at one chunk of segments whatever the data set size.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from uam_pinn.data.filtering import (
    differentiate,
    flag_outliers,
    interpolate_flagged,
    moving_average,
)
from uam_pinn.data.options import DerivativeMethod
from uam_pinn.data.scaler import MinMaxScaler
from uam_pinn.data.schema import (
    PARQUET_WRITE_OPTIONS,
    SEGMENT_COLUMNS,
    STATE_DOTS,
    STATES,
)
from uam_pinn.data.split import three_way_split
from uam_pinn.data.validate import DataError, check_finite, open_segments

NUM_DOTS: tuple[str, ...] = tuple(f"{s}_num" for s in STATE_DOTS)  # x_dot_num, ...
NORM: tuple[str, ...] = tuple(f"{s}_norm" for s in STATES)


@dataclass(frozen=True, kw_only=True)
class FilterConfig:
    """Outlier filter and derivative settings (validated upstream by ``params``)."""

    window: int = 21
    k: float = 4.0
    max_flagged_fraction: float = 0.05
    smoothing_window: int = 0
    derivative: DerivativeMethod = DerivativeMethod.savgol
    savgol_window: int = 11
    savgol_order: int = 3
    k_sweep: tuple[float, ...] = ()  # other fence multipliers scored on the first segments
    sweep_segments: int = 50


@dataclass
class PassOneStats:
    """What pass 1 learned about a file."""

    labels: list[dict] = field(default_factory=list)  # one per kept segment
    dropped: list[int] = field(default_factory=list)
    # Per-state filter confusion counts against the injected glitches.
    flagged: np.ndarray = field(default_factory=lambda: np.zeros(len(STATES), int))
    true_pos: np.ndarray = field(default_factory=lambda: np.zeros(len(STATES), int))
    injected: np.ndarray = field(default_factory=lambda: np.zeros(len(STATES), int))
    # Sum of squares of (numerical - exact) derivative and sample count.
    deriv_sq: np.ndarray = field(default_factory=lambda: np.zeros(len(STATES)))
    samples: int = 0
    # k -> [flagged, true positives, injected] summed over signals, first segments only.
    sweep: dict = field(default_factory=dict)
    sweep_done: int = 0


def iter_segments(pf: pq.ParquetFile, path: Path, chunk_segments: int) -> Iterator[pd.DataFrame]:
    """Yield DataFrames holding whole segments (about ``chunk_segments`` at a time).

    Reads one row group at a time: ``ParquetFile.iter_batches`` (pyarrow 26) keeps the decoded
    row groups it has passed until the iteration ends, so memory grew with the file (12.5 GiB
    for 10,000 segments); this stays at one row group."""
    leftover: pd.DataFrame | None = None
    for batch in _batches(pf, max(chunk_segments, 1) * 4001):
        table = pa.Table.from_batches([batch])
        check_finite(table, path)
        df = table.to_pandas()
        if leftover is not None:
            df = pd.concat([leftover, df], ignore_index=True)
        last = df["segment_id"].iloc[-1]
        tail = df["segment_id"].to_numpy() == last
        leftover, df = df[tail], df[~tail]
        if len(df):
            yield df
    if leftover is not None and len(leftover):
        yield leftover


def _batches(pf: pq.ParquetFile, rows: int) -> Iterator[pa.RecordBatch]:
    """Record batches of at most ``rows`` rows, one row group in memory at a time."""
    for i in range(pf.metadata.num_row_groups):
        group = pf.read_row_group(i)
        yield from group.to_batches(max_chunksize=rows)
        del group


def count_segments(path: Path) -> int:
    """Number of segments in a file, reading only the id column one row group at a time."""
    pf = pq.ParquetFile(path)
    ids: set[int] = set()
    for i in range(pf.metadata.num_row_groups):
        ids.update(pf.read_row_group(i, columns=["segment_id"]).column(0).unique().to_pylist())
    return len(ids)


def read_labels(path: Path) -> pd.DataFrame:
    """Per-segment regime and turbulence labels of a segment file (label columns only)."""
    table = pq.read_table(path, columns=["segment_id", "regime", "turbulence"])
    df = table.to_pandas()
    df[["regime", "turbulence"]] = df[["regime", "turbulence"]].astype(str)
    return df.groupby("segment_id", sort=True).first()


def clean_segment(seg: pd.DataFrame, dt: float, cfg: FilterConfig
                  ) -> tuple[pd.DataFrame, np.ndarray]:
    """Filter, smooth and augment one segment. Returns (cleaned frame, flag mask (n_t, 12))."""
    x = seg[list(STATES)].to_numpy(dtype=float)
    mask = flag_outliers(x, cfg.window, cfg.k)
    clean = interpolate_flagged(x, mask)
    if cfg.smoothing_window > 1:
        clean = moving_average(clean, cfg.smoothing_window)
    out = seg.copy()
    out[list(STATES)] = clean
    num = differentiate(clean, dt, cfg.derivative, cfg.savgol_window, cfg.savgol_order)
    for j, name in enumerate(NUM_DOTS):
        out[name] = num[:, j]
    out["filter_flags"] = (mask * (1 << np.arange(len(STATES)))).sum(axis=1).astype(np.int16)
    return out, mask


def pass_one(path: Path, tmp_out: Path, dt: float, cfg: FilterConfig, chunk_segments: int,
             progress: Callable[[int], None] | None = None,
             sweep_ids: set[int] | None = None) -> PassOneStats:
    """Filter and augment every segment of ``path`` into ``tmp_out``; collect statistics.

    The fence-multiplier sweep is scored on the first ``cfg.sweep_segments`` segments whose ids
    are in ``sweep_ids`` (the validation split; None: any segment)."""
    pf = open_segments(path, SEGMENT_COLUMNS)
    stats = PassOneStats()
    writer: pq.ParquetWriter | None = None
    try:
        for df in iter_segments(pf, path, chunk_segments):
            kept = []
            for sid, seg in df.groupby("segment_id", sort=False):
                cleaned, mask = clean_segment(seg, dt, cfg)
                glitch = seg["glitch_state"].to_numpy()
                truth = glitch[:, None] == np.arange(len(STATES))[None, :]
                if stats.sweep_done < cfg.sweep_segments and (sweep_ids is None
                                                                or int(sid) in sweep_ids):
                    _score_sweep(stats, seg[list(STATES)].to_numpy(dtype=float), truth, cfg)
                stats.flagged += mask.sum(axis=0)
                stats.true_pos += (mask & truth).sum(axis=0)
                stats.injected += truth.sum(axis=0)
                if mask.any(axis=1).mean() > cfg.max_flagged_fraction:
                    stats.dropped.append(int(sid))
                    continue
                num = cleaned[list(NUM_DOTS)].to_numpy()
                exact = cleaned[list(STATE_DOTS)].to_numpy()
                stats.deriv_sq += ((num - exact) ** 2).sum(axis=0)
                stats.samples += len(cleaned)
                x = cleaned[list(STATES)].to_numpy()
                first = cleaned.iloc[0]
                stats.labels.append({
                    "segment_id": int(sid), "regime": first["regime"],
                    "turbulence": first["turbulence"], "reference": first["reference"],
                    "min": x.min(axis=0), "max": x.max(axis=0),
                    "dot_sum": exact.sum(axis=0), "dot_sq": (exact ** 2).sum(axis=0),
                    "n": len(cleaned),
                })
                kept.append(cleaned)
            if progress is not None:
                progress(df["segment_id"].nunique())
            if kept:
                table = pa.Table.from_pandas(pd.concat(kept, ignore_index=True),
                                             preserve_index=False)
                if writer is None:
                    writer = pq.ParquetWriter(tmp_out, table.schema, **PARQUET_WRITE_OPTIONS)
                writer.write_table(table)
    finally:
        if writer is not None:
            writer.close()
    if writer is None:
        raise DataError(f"{path}: every segment was dropped by the outlier filter "
                        f"(max_flagged_fraction {cfg.max_flagged_fraction:g})")
    return stats


def _score_sweep(stats: PassOneStats, x: np.ndarray, truth: np.ndarray, cfg: FilterConfig) -> None:
    for k in sorted(set(cfg.k_sweep) | {cfg.k}):
        mask = flag_outliers(x, cfg.window, k)
        counts = stats.sweep.setdefault(k, np.zeros(3, int))
        counts += [mask.sum(), (mask & truth).sum(), truth.sum()]
    stats.sweep_done += 1


def sweep_table(stats: PassOneStats) -> pd.DataFrame:
    """Precision and recall of the filter for each fence multiplier k (all signals pooled)."""
    rows = []
    for k, (flagged, tp, injected) in sorted(stats.sweep.items()):
        rows.append({"k": k, "flagged": int(flagged), "true_positive": int(tp),
                     "injected": int(injected),
                     "precision": tp / flagged if flagged else float("nan"),
                     "recall": tp / injected if injected else float("nan")})
    return pd.DataFrame(rows).set_index("k")


def fit_scaler(labels: list[dict], train_ids: set[int]) -> MinMaxScaler:
    """Min-max scaler of the 12 states over training segments, with derivative statistics."""
    rows = [lab for lab in labels if lab["segment_id"] in train_ids]
    if not rows:
        raise DataError("the training split is empty; lower train_fraction or add segments")
    lo = np.min([r["min"] for r in rows], axis=0)
    hi = np.max([r["max"] for r in rows], axis=0)
    n = sum(r["n"] for r in rows)
    mean = np.sum([r["dot_sum"] for r in rows], axis=0) / n
    var = np.sum([r["dot_sq"] for r in rows], axis=0) / n - mean ** 2
    std = np.sqrt(np.maximum(var, 0.0))
    extra = {"derivative_std": {c: float(s) for c, s in zip(STATE_DOTS, std)},
             "n_train_segments": len(rows)}
    return MinMaxScaler(STATES, lo, hi, extra)


def pass_two(tmp_in: Path, outputs: dict[str, Path], split_of: dict[int, str],
             scaler: MinMaxScaler) -> dict[str, int]:
    """Add ``<state>_norm`` columns and write each segment to its split's file (temp paths)."""
    writers: dict[str, pq.ParquetWriter] = {}
    rows = {name: 0 for name in outputs}
    try:
        pf = pq.ParquetFile(tmp_in)
        for i in range(pf.num_row_groups):
            df = pf.read_row_group(i).to_pandas()
            norm = scaler.transform(df[list(STATES)].to_numpy())
            for j, name in enumerate(NORM):
                df[name] = norm[:, j]
            where = df["segment_id"].map(split_of)
            for name in outputs:
                part = df[where.to_numpy() == name]
                if not len(part):
                    continue
                table = pa.Table.from_pandas(part, preserve_index=False)
                if name not in writers:
                    writers[name] = pq.ParquetWriter(outputs[name], table.schema,
                                                     **PARQUET_WRITE_OPTIONS)
                writers[name].write_table(table)
                rows[name] += len(part)
    finally:
        for w in writers.values():
            w.close()
    missing = [n for n in outputs if rows[n] == 0]
    if missing:
        raise DataError(f"split(s) {', '.join(missing)} would be empty")
    return rows


def filter_table(stats: PassOneStats) -> pd.DataFrame:
    """Per-signal filter counts, precision and recall against the injected glitches."""
    precision = np.divide(stats.true_pos, stats.flagged, out=np.full(len(STATES), np.nan),
                          where=stats.flagged > 0)
    recall = np.divide(stats.true_pos, stats.injected, out=np.full(len(STATES), np.nan),
                       where=stats.injected > 0)
    rms = np.sqrt(stats.deriv_sq / max(stats.samples, 1))
    return pd.DataFrame({
        "signal": STATES, "flagged": stats.flagged, "injected": stats.injected,
        "true_positive": stats.true_pos, "precision": precision, "recall": recall,
        "derivative_rms_diff": rms,
    }).set_index("signal")


@dataclass(frozen=True, kw_only=True)
class PreprocessResult:
    """What ``preprocess_files`` did: pass-1 statistics per input, the split of the training
    file's segments, and the rows written per split."""

    stats: dict[str, PassOneStats]
    split: pd.Series  # segment_id -> "train" / "val" / "test"
    labels: pd.DataFrame  # per kept training-file segment, indexed by segment_id
    rows: dict[str, int]
    n_ood_segments: int


def preprocess_files(raw: dict[str, Path], out_dir: Path, *, cfg: FilterConfig,
                     chunk_segments: int, train_fraction: float, validation_fraction: float,
                     seed: int, dt: float) -> PreprocessResult:
    """Raw ``segments`` and ``ood`` files -> ``out_dir/{train,val,test,ood}.parquet`` and
    ``scaler.json`` (fitted on the training segments only).

    Only the measured states are filtered, differentiated and scaled; the true states
    (``<state>_true``), the plan (``ref_*``) and the other columns are carried through unchanged.

    Works in a temporary folder beside ``out_dir`` and moves the outputs into place only when
    all of them are complete, so a failure leaves no partial output.
    """
    from tqdm import tqdm

    from uam_pinn import io

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp.", dir=out_dir.parent))
    try:
        # The split is fixed from the raw labels first, so the filter sweep can be scored on
        # validation segments only; segments the filter drops then leave their split.
        split = three_way_split(read_labels(raw["segments"]), train_fraction,
                                validation_fraction, seed)
        val_ids = {int(i) for i in split.index[split == "val"]}
        stats = {}
        for name, path in raw.items():
            with tqdm(total=count_segments(path), desc=f"preprocess {name}", unit="seg") as bar:
                stats[name] = pass_one(path, tmp / f"{name}.parquet", dt, cfg, chunk_segments,
                                       bar.update, val_ids if name == "segments" else set())
        labels = pd.DataFrame(stats["segments"].labels).set_index("segment_id")
        split = split.loc[labels.index]
        scaler = fit_scaler(stats["segments"].labels, set(split.index[split == "train"]))
        finals = {name: out_dir / f"{name}.parquet" for name in ("train", "val", "test", "ood")}
        staged = {k: tmp / f"final_{k}.parquet" for k in finals}
        rows = pass_two(tmp / "segments.parquet", {k: staged[k] for k in ("train", "val", "test")},
                        split.to_dict(), scaler)
        ood_ids = {lab["segment_id"]: "ood" for lab in stats["ood"].labels}
        rows.update(pass_two(tmp / "ood.parquet", {"ood": staged["ood"]}, ood_ids, scaler))
        io.write_json(tmp / "scaler.json", scaler.to_json())
        out_dir.mkdir(parents=True, exist_ok=True)
        for k in finals:  # all outputs complete: move them into place
            os.replace(staged[k], finals[k])
        os.replace(tmp / "scaler.json", out_dir / "scaler.json")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return PreprocessResult(stats=stats, split=split, labels=labels, rows=rows,
                            n_ood_segments=len(ood_ids))
