"""Summaries of a simulated data set: the data-set table and the representative segments."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq

from uam_pinn.data.schema import REGIMES, TURBULENCE_LEVELS
from uam_pinn.physics.constants import KT_TO_FPS_ROUNDED as KT_TO_FPS

SUMMARY_COLUMNS = ["segment_id", "regime", "turbulence", "reference", "airspeed", "z",
                   "injected_glitch"]


def per_segment(df: pd.DataFrame) -> pd.DataFrame:
    """One row per segment: labels, airspeed (kt) and altitude (ft) min/mean/max.

    Samples with an injected glitch are left out of the ranges (a glitch on z would otherwise
    show as an altitude hundreds of feet off).
    """
    if "injected_glitch" in df:
        df = df[~df["injected_glitch"].to_numpy()]
    g = df.assign(airspeed_kt=df["airspeed"] / KT_TO_FPS, altitude_ft=-df["z"]).groupby(
        "segment_id", sort=True)
    out = g[["regime", "turbulence", "reference"]].first()
    for col in ("airspeed_kt", "altitude_ft"):
        out[f"{col}_min"] = g[col].min()
        out[f"{col}_mean"] = g[col].mean()
        out[f"{col}_max"] = g[col].max()
    return out


def per_segment_file(path: Path) -> pd.DataFrame:
    """``per_segment`` of a segments file, read one row group at a time (the simulator writes
    whole runs per row group), so memory stays at one row group whatever the file size."""
    pf = pq.ParquetFile(path)
    parts = [per_segment(pf.read_row_group(i, columns=SUMMARY_COLUMNS).to_pandas())
             for i in range(pf.metadata.num_row_groups)]
    out = pd.concat(parts).sort_index()
    if out.index.has_duplicates:
        raise ValueError(f"{path}: a segment spans two row groups (not a file the simulate "
                         "stage wrote)")
    return out


def dataset_table(seg: pd.DataFrame, levels: tuple[str, ...] = TURBULENCE_LEVELS) -> pd.DataFrame:
    """Segments per regime x turbulence level, with airspeed and altitude ranges per regime."""
    counts = pd.crosstab(seg["regime"], seg["turbulence"]).reindex(
        index=[r for r in REGIMES if r in set(seg["regime"])], fill_value=0)
    counts = counts.reindex(columns=[lv for lv in levels if lv in counts.columns]
                            + [c for c in counts.columns if c not in levels], fill_value=0)
    counts.columns = [f"n_{c}" for c in counts.columns]
    g = seg.groupby("regime")
    table = counts.assign(
        n_total=counts.sum(axis=1),
        airspeed_kt_min=g["airspeed_kt_min"].min(),
        airspeed_kt_max=g["airspeed_kt_max"].max(),
        altitude_ft_min=g["altitude_ft_min"].min(),
        altitude_ft_max=g["altitude_ft_max"].max(),
    )
    return table.round(1)


def representative_segments(seg: pd.DataFrame) -> dict[str, int]:
    """Segment id per regime chosen by a fixed rule: the median mean-airspeed segment.

    The rule is stated in the figure caption and never picks "the nicest" segment.
    """
    out = {}
    for regime, group in seg.groupby("regime"):
        ordered = group.sort_values(["airspeed_kt_mean"], kind="stable")
        out[str(regime)] = int(ordered.index[(len(ordered) - 1) // 2])
    return {r: out[r] for r in REGIMES if r in out}
