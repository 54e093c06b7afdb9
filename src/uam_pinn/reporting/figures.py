"""Figures of the evaluate stage (paper Figs. 3-7, 9, 10 and the extra plots).

Functions take arrays and return a matplotlib Figure. Positions are NED (x north, y east,
z down) in ft, shown relative to the segment's first recorded position; time in s. Which
segment a figure shows is chosen by the caller and stated in its title (the evaluate stage
picks the median-error test segment of each regime, never the best one).
"""

from __future__ import annotations

from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.colors import LogNorm

matplotlib.use("Agg")  # before any figure is made; no display needed

AXES = ("X (north)", "Y (east)", "Z (down)")
MODEL_STYLE = {
    "truth": {"color": "black", "lw": 1.8, "label": "recorded"},
    "pinn": {"color": "tab:red", "lw": 1.3, "ls": "--", "label": "PINN ensemble"},
    "physics_free": {"color": "tab:purple", "lw": 1.1, "ls": "-.",
                     "label": "physics-free ensemble"},
    "standard_nn": {"color": "tab:blue", "lw": 1.1, "ls": ":", "label": "standard NN"},
    "gmr": {"color": "tab:green", "lw": 1.1, "ls": "--", "label": "GMR"},
    "persistence": {"color": "grey", "lw": 1.0, "ls": ":", "label": "persistence"},
    "constant_velocity": {"color": "tab:brown", "lw": 1.0, "ls": ":",
                          "label": "constant velocity"},
}


# Fig. 3's view box: the recorded path's range on each axis widened by this fraction of that
# range plus this many feet each side (so a hover segment is not a point).
PATH_MARGIN_FRAC = 0.25
PATH_MARGIN_FT = 10.0
# Fig. 9's logarithmic colour scale: errors below the floor or above the ceiling (ft) take the
# end colours and the colorbar shows an arrow for them.
ERROR_FLOOR_FT = 1e-2
ERROR_CEIL_FT = 1e4


def _style(name: str) -> dict:
    return MODEL_STYLE.get(name, {"lw": 1.0, "label": name})


def _path_box(rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo (3,), hi (3,)) of the view box around a recorded path ``rel`` (T, 3)."""
    lo, hi = np.nanmin(rel, axis=0), np.nanmax(rel, axis=0)
    margin = PATH_MARGIN_FRAC * (hi - lo) + PATH_MARGIN_FT
    return lo - margin, hi + margin


def _cut_at_box(rel: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, int | None]:
    """``rel`` (T, 3) up to its first sample outside [lo, hi] (or non-finite), NaN after it.

    Matplotlib's 3-D axes do not clip lines, so a path that leaves the box is cut there: the
    sample where it leaves is moved onto the box's face along the last segment, and every later
    sample is NaN. Returns the cut path and the index of the first sample outside (None if the
    path stays inside).
    """
    with np.errstate(invalid="ignore"):
        inside = np.all(np.isfinite(rel) & (rel >= lo) & (rel <= hi), axis=1)
    if inside.all():
        return rel.copy(), None
    k = int(np.argmin(inside))
    out = np.array(rel, dtype=float)
    out[k:] = np.nan
    if k > 0 and np.all(np.isfinite(rel[k])):
        p0, d = rel[k - 1], rel[k] - rel[k - 1]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            frac = np.where(d > 0, (hi - p0) / d, np.where(d < 0, (lo - p0) / d, np.inf))
        out[k] = p0 + float(np.clip(np.nanmin(frac), 0.0, 1.0)) * d
    return out, k


def fig03_paths(panels: dict[str, tuple[np.ndarray, dict[str, np.ndarray]]], title: str,
                t: np.ndarray | None = None) -> plt.Figure:
    """Paper Fig. 3: 3-D recorded vs predicted path, one panel per regime.

    The view is the recorded path's box (its range on each axis plus ``PATH_MARGIN_FRAC`` of
    that range and ``PATH_MARGIN_FT`` each side), so a diverging prediction cannot shrink the
    recorded path to a point: a predicted path is cut where it leaves the box, and its legend
    entry says when. The recorded path is drawn last, thick and black.

    Args:
        panels: regime -> (recorded xyz (T, 3), {model: predicted xyz (T, 3)}), ft.
        t: (T,) time of each sample (s), for the legend; without it the legend gives the
            sample index.
    """
    fig = plt.figure(figsize=(5.6 * len(panels), 5.4))
    for i, (regime, (truth, preds)) in enumerate(panels.items()):
        ax = fig.add_subplot(1, len(panels), i + 1, projection="3d")
        ax.computed_zorder = False  # draw in zorder, so the recorded path stays on top
        o = truth[0]
        flip = np.array([1.0, 1.0, -1.0])  # NED down -> altitude
        rec = (truth - o) * flip
        lo, hi = _path_box(rec)
        handles = []
        for name, xyz in preds.items():
            cut, k = _cut_at_box((np.asarray(xyz, dtype=float) - o) * flip, lo, hi)
            style = _style(name)
            if k is not None:
                when = f"t = {t[k]:.3g} s" if t is not None else f"sample {k}"
                style = {**style, "label": f"{style['label']} (leaves the plot at {when})"}
            handles += ax.plot(cut[:, 0], cut[:, 1], cut[:, 2], zorder=2, **style)
        truth_line, = ax.plot(rec[:, 0], rec[:, 1], rec[:, 2], zorder=3,
                              **{**_style("truth"), "lw": 2.6})
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_xlabel("north from start (ft)")
        ax.set_ylabel("east from start (ft)")
        ax.set_zlabel("altitude change (ft)")
        ax.set_title(regime)
        ax.legend(handles=[truth_line, *handles], loc="upper center", bbox_to_anchor=(0.5, 0.02),
                  fontsize=8, frameon=False)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def fig_xyz_time(rows: dict[str, tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]],
                 title: str) -> plt.Figure:
    """Paper Figs. 4 and 10: X, Y, Z against time, recorded and per model (regime rows).

    The y range is the recorded range widened by one span each side, so a model that diverges
    leaves the frame instead of squashing the others.

    Args:
        rows: regime -> (t (T,), recorded xyz (T, 3), {model: xyz (T, 3)}).
    """
    fig, axes = plt.subplots(len(rows), 3, figsize=(14, 3.2 * len(rows)), squeeze=False)
    for i, (regime, (t, truth, preds)) in enumerate(rows.items()):
        o = truth[0]
        for j in range(3):
            ax = axes[i, j]
            for name, xyz in {"truth": truth, **preds}.items():
                ax.plot(t, xyz[:, j] - o[j], **_style(name))
            # A diverging model must not flatten the recorded curve: the view is the recorded
            # range plus one span (at least 20 ft) each side; curves beyond it are clipped.
            lo, hi = np.min(truth[:, j] - o[j]), np.max(truth[:, j] - o[j])
            span = max(hi - lo, 20.0)
            ax.set_ylim(lo - span, hi + span)
            ax.set_ylabel(f"{AXES[j]} from start (ft)")
            ax.set_title(f"{regime}: {AXES[j]}", fontsize=10)
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time in segment (s)")
    axes[0, 0].legend(fontsize=8, loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def fig_bands(rows: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]], kind: str,
              title: str) -> plt.Figure:
    """Paper Figs. 5-7: one-step prediction error of X, Y, Z with its 95% band.

    At 200 Hz the band around the position itself is far thinner than a line, so the figure
    shows the error (prediction - recorded) and +/- 1.96 sigma around zero.

    Args:
        rows: regime -> (t (T,), error xyz (T, 3) ft, sigma xyz (T, 3) ft).
        kind: 'epistemic', 'aleatoric' or 'combined' (legend text).
    """
    fig, axes = plt.subplots(len(rows), 3, figsize=(14, 3.0 * len(rows)), squeeze=False)
    for i, (regime, (t, err, sigma)) in enumerate(rows.items()):
        for j in range(3):
            ax = axes[i, j]
            ax.fill_between(t, -1.96 * sigma[:, j], 1.96 * sigma[:, j], color="tab:red",
                            alpha=0.3, lw=0, label=f"95% {kind} band")
            ax.plot(t, err[:, j], color="black", lw=0.7, label="error (predicted - recorded)")
            ax.set_ylabel(f"{AXES[j]} (ft)")
            ax.set_title(f"{regime}: {AXES[j]}", fontsize=10)
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time in segment (s)")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _error_norm(err: np.ndarray) -> tuple[LogNorm, str]:
    """Log colour norm for absolute errors ``err`` (ft, NaN allowed) and the colorbar's extend.

    Floor: the 1st percentile of the positive errors, at least ``ERROR_FLOOR_FT``; ceiling: the
    largest error, at most ``ERROR_CEIL_FT`` (and a decade above the floor at least).
    """
    pos = err[np.isfinite(err) & (err > 0)]
    vmin = max(ERROR_FLOOR_FT, float(np.percentile(pos, 1))) if len(pos) else ERROR_FLOOR_FT
    vmax = min(ERROR_CEIL_FT, float(pos.max())) if len(pos) else ERROR_CEIL_FT
    vmin = min(vmin, ERROR_CEIL_FT / 10)
    vmax = max(vmax, 10 * vmin)
    with np.errstate(invalid="ignore"):
        over, under = bool(np.any(err > vmax)), bool(np.any(err < vmin))
    extend = {(True, True): "both", (True, False): "max", (False, True): "min"}.get(
        (over, under), "neither")
    return LogNorm(vmin=vmin, vmax=vmax, clip=False), extend


def fig09_error_gradient(rows: dict[str, tuple[np.ndarray, np.ndarray]], title: str
                         ) -> plt.Figure:
    """Paper Fig. 9: ground track coloured blue -> red by absolute error in each axis.

    The colour scale is logarithmic from a floor (at least ``ERROR_FLOOR_FT``) to a ceiling (at
    most ``ERROR_CEIL_FT``), so a rollout that diverges to 1e36 ft does not turn the whole track
    one colour; errors above the ceiling, and non-finite ones (a prediction that overflowed),
    take the top colour, shown by the colorbar's arrow.

    Args:
        rows: regime -> (recorded xyz (T, 3) ft, absolute error xyz (T, 3) ft).
    """
    fig, axes = plt.subplots(len(rows), 3, figsize=(14, 3.8 * len(rows)), squeeze=False)
    for i, (regime, (xyz, abs_err)) in enumerate(rows.items()):
        east, north = xyz[:, 1] - xyz[0, 1], xyz[:, 0] - xyz[0, 0]
        points = np.stack([east, north], axis=1)[:, None, :]
        segs = np.concatenate([points[:-1], points[1:]], axis=1)
        for j in range(3):
            ax = axes[i, j]
            err = np.asarray(abs_err[:, j], dtype=float)
            norm, extend = _error_norm(err)
            # A non-finite error is a diverged prediction: shown as above the ceiling.
            err = np.where(np.isfinite(err), err, np.inf)
            if np.isinf(err).any() and extend in ("neither", "min"):
                extend = "max" if extend == "neither" else "both"
            # Zero (the rollout's first sample) and overflow take the end colours, not 'bad'.
            shown = np.clip(err, norm.vmin / 10, norm.vmax * 10)
            lc = LineCollection(segs, cmap="coolwarm", norm=norm, linewidths=2.5)
            lc.set_array(shown[:-1])
            ax.add_collection(lc)
            ax.autoscale()
            ax.set_aspect("equal", adjustable="datalim")
            fig.colorbar(lc, ax=ax, extend=extend,
                         label=f"|error| in {AXES[j][0]} (ft, log scale)")
            ax.set_xlabel("east from start (ft)")
            ax.set_ylabel("north from start (ft)")
            ax.set_title(f"{regime}: error in {AXES[j]}", fontsize=10)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def calibration(levels: list[float], observed: dict[str, list[float]], title: str
                ) -> plt.Figure:
    """Observed minus nominal coverage of central intervals against nominal coverage.

    Zero is perfect calibration; above zero the intervals are too wide (they cover more than
    they claim), below zero too narrow. The difference, not the observed coverage itself, is
    drawn so that models a few points apart do not lie on top of each other.
    """
    fig, ax = plt.subplots(figsize=(6.0, 4.6))
    nominal = np.asarray(levels, dtype=float)
    ax.axhline(0.0, color="black", lw=0.8, label="perfect calibration")
    spread = 0.0
    for name, obs in observed.items():
        diff = np.asarray(obs, dtype=float) - nominal
        if np.isfinite(diff).any():
            spread = max(spread, float(np.nanmax(np.abs(diff))))
        ax.plot(nominal, diff, marker="o", ms=3, **{**_style(name), "ls": "-"})
    lim = max(1.2 * spread, 0.05)
    ax.set_xlabel("nominal coverage of central interval")
    ax.set_ylabel("observed - nominal coverage")
    ax.set_xlim(0, 1)
    ax.set_ylim(-lim, lim)
    ax.text(0.99, 0.98, "above 0: intervals too wide", transform=ax.transAxes, ha="right",
            va="top", fontsize=7, color="0.35")
    ax.text(0.99, 0.02, "below 0: intervals too narrow", transform=ax.transAxes, ha="right",
            va="bottom", fontsize=7, color="0.35")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def error_vs_horizon(horizons: list[float], errors: dict[str, list[float]], title: str
                     ) -> plt.Figure:
    """Median rollout position error (ft) against prediction horizon (s), log-log.

    A median that is not finite (most rollouts diverged; the metrics hold it as inf or None)
    cannot be drawn on a log axis, so the model's legend entry names those horizons.
    """
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    h = np.asarray(horizons, dtype=float)
    order = np.argsort(h, kind="stable")
    for name, err in errors.items():
        e = np.asarray([np.nan if v is None else v for v in err], dtype=float)[order]
        bad = ~np.isfinite(e)
        style = {**_style(name), "ls": "-"}
        if bad.any():
            where = ", ".join(f"{v:g}" for v in h[order][bad])
            style["label"] = f"{style['label']} (not finite at {where} s)"
        ax.plot(h[order], np.where(~bad & (e > 0), e, np.nan), marker="o", **style)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("horizon (s)")
    ax.set_ylabel("median position error (ft)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def fig08_loss(history: Any, title: str,
               names: tuple[str, ...] = ("data", "trans", "rot", "total")) -> plt.Figure:
    """Paper Fig. 8 (and 8a/8b of Table 1): each loss term per epoch, member mean with a band of
    +/- one member std (epoch 0 = before training; log scale where the band stays positive).

    Args:
        history: the ``loss_rows`` table (``reports/plots/<model>_loss.csv``): ``epoch`` and
            ``<name>_mean`` / ``<name>_std`` per loss term.
        names: loss terms, one panel each.
    """
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.6))
    axes = np.atleast_1d(axes)
    for ax, name in zip(axes, names):
        mean, std = history[f"{name}_mean"].to_numpy(), history[f"{name}_std"].to_numpy()
        ax.plot(history["epoch"], mean, lw=1.5, label="member mean")
        ax.fill_between(history["epoch"], mean - std, mean + std, alpha=0.25,
                        label="+/- 1 std over members")
        ax.set_title(name)
        ax.set_xlabel("epoch (0 = before training)")
        ax.grid(alpha=0.3)
        if np.all(mean - std > 0):
            ax.set_yscale("log")
    axes[0].set_ylabel("loss (dimensionless)")
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig
