"""Summaries of a simulated data set: the data-set table, the representative segments and the
turbulence response (force and position-deviation statistics per regime x turbulence level)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from uam_pinn.data.schema import FORCES_MOMENTS, REGIMES, TURBULENCE_LEVELS
from uam_pinn.physics.constants import KT_TO_FPS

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


# --- turbulence response: force and position-deviation statistics per regime x level ---------

#: Columns ``turbulence_response`` reads.
RESPONSE_COLUMNS = (["segment_id", "regime", "turbulence"] + list(FORCES_MOMENTS)
                    + ["x_true", "y_true", "z_true", "ref_x", "ref_y", "ref_z"])


def _response_parts(df: pd.DataFrame) -> tuple[pd.DataFrame, dict[tuple[str, str], np.ndarray]]:
    """Per-segment force/moment std (over the segment's samples, ddof 0) with its labels, and
    the per-sample 3-D position deviation |true - ref| (ft) per (regime, turbulence)."""
    g = df.groupby("segment_id", sort=True)
    seg = g[["regime", "turbulence"]].first()
    stds = g[list(FORCES_MOMENTS)].std(ddof=0)
    seg = seg.join(stds.add_prefix("std_"))
    dev = np.sqrt((df["x_true"].to_numpy() - df["ref_x"].to_numpy()) ** 2
                  + (df["y_true"].to_numpy() - df["ref_y"].to_numpy()) ** 2
                  + (df["z_true"].to_numpy() - df["ref_z"].to_numpy()) ** 2)
    devs = {}
    for key, idx in df.groupby(["regime", "turbulence"], sort=False).indices.items():
        devs[(str(key[0]), str(key[1]))] = dev[idx].astype(np.float64)
    return seg, devs


def _response_table(seg: pd.DataFrame, devs: dict[tuple[str, str], np.ndarray],
                    levels: tuple[str, ...]) -> pd.DataFrame:
    rows = []
    regimes = [r for r in REGIMES if r in set(seg["regime"])]
    order = [lv for lv in levels if lv in set(seg["turbulence"])]
    for regime in regimes:
        for level in order:
            mine = seg[(seg["regime"] == regime) & (seg["turbulence"] == level)]
            if mine.empty:
                continue
            d = devs[(regime, level)]
            row = {"regime": regime, "turbulence": level, "n_segments": len(mine)}
            for name in FORCES_MOMENTS:
                row[f"std_{name}"] = float(mine[f"std_{name}"].mean())
            row["pos_dev_std_ft"] = float(np.std(d))
            row["pos_dev_p95_ft"] = float(np.percentile(d, 95.0))
            rows.append(row)
    return pd.DataFrame(rows).set_index(["regime", "turbulence"])


def turbulence_response(df: pd.DataFrame, levels: tuple[str, ...] = TURBULENCE_LEVELS
                        ) -> pd.DataFrame:
    """Force and position-deviation statistics per regime x turbulence level.

    Args:
        df: segment samples with ``RESPONSE_COLUMNS`` (the true states ``x_true..`` and the
            plan ``ref_x..``, so sensor noise and glitches play no part).
        levels: turbulence levels in table order.

    Returns:
        One row per (regime, turbulence) present: ``n_segments``; ``std_X std_Y std_Z`` (lbf)
        and ``std_L std_M std_N`` (ft*lbf), each the std over a segment's samples averaged over
        the group's segments (so differences between segments' trims do not count);
        ``pos_dev_std_ft`` and ``pos_dev_p95_ft``: std and 95th percentile of the 3-D distance
        |true position - plan position| (ft) over all the group's samples.
    """
    return _response_table(*_response_parts(df), levels)


def turbulence_response_file(path: Path, levels: tuple[str, ...] = TURBULENCE_LEVELS
                             ) -> pd.DataFrame:
    """``turbulence_response`` of a segments file, one row group at a time (whole segments
    per row group, as the simulate stage writes them)."""
    pf = pq.ParquetFile(path)
    segs, devs = [], {}
    for i in range(pf.metadata.num_row_groups):
        seg, dev = _response_parts(pf.read_row_group(i, columns=RESPONSE_COLUMNS).to_pandas())
        segs.append(seg)
        for key, d in dev.items():
            devs.setdefault(key, []).append(d)
    seg = pd.concat(segs)
    if seg.index.has_duplicates:
        raise ValueError(f"{path}: a segment spans two row groups (not a file the simulate "
                         "stage wrote)")
    return _response_table(seg, {k: np.concatenate(v) for k, v in devs.items()}, levels)
