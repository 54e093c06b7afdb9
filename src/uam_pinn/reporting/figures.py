"""Figures of the evaluate stage (paper Figs. 3-7, 9, 10 and the extra plots).

Functions take arrays and return a matplotlib Figure. Positions are NED (x north, y east,
z down) in ft, shown relative to the segment's first recorded position; time in s. Which
segment a figure shows is chosen by the caller and stated in its title (the evaluate stage
picks the median-error test segment of each regime, never the best one).
"""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

AXES = ("X (north)", "Y (east)", "Z (down)")
MODEL_STYLE = {
    "truth": dict(color="black", lw=1.8, label="recorded"),
    "pinn": dict(color="tab:red", lw=1.3, ls="--", label="PINN ensemble"),
    "physics_free": dict(color="tab:purple", lw=1.1, ls="-.", label="physics-free ensemble"),
    "standard_nn": dict(color="tab:blue", lw=1.1, ls=":", label="standard NN"),
    "gmr": dict(color="tab:green", lw=1.1, ls="--", label="GMR"),
    "persistence": dict(color="grey", lw=1.0, ls=":", label="persistence"),
    "constant_velocity": dict(color="tab:brown", lw=1.0, ls=":", label="constant velocity"),
}


def _style(name: str) -> dict:
    return MODEL_STYLE.get(name, dict(lw=1.0, label=name))


def fig03_paths(panels: dict[str, tuple[np.ndarray, dict[str, np.ndarray]]], title: str
                ) -> plt.Figure:
    """Paper Fig. 3: 3-D recorded vs predicted path, one panel per regime.

    Args:
        panels: regime -> (recorded xyz (T, 3), {model: predicted xyz (T, 3)}), ft.
    """
    fig = plt.figure(figsize=(5.2 * len(panels), 5.0))
    for i, (regime, (truth, preds)) in enumerate(panels.items()):
        ax = fig.add_subplot(1, len(panels), i + 1, projection="3d")
        o = truth[0]
        for name, xyz in {"truth": truth, **preds}.items():
            ax.plot(xyz[:, 0] - o[0], xyz[:, 1] - o[1], -(xyz[:, 2] - o[2]), **_style(name))
        ax.set_xlabel("north (ft)")
        ax.set_ylabel("east (ft)")
        ax.set_zlabel("altitude change (ft)")
        ax.set_title(regime)
    fig.axes[0].legend(loc="upper left", fontsize=8)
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


def fig09_error_gradient(rows: dict[str, tuple[np.ndarray, np.ndarray]], title: str
                         ) -> plt.Figure:
    """Paper Fig. 9: ground track coloured blue -> red by absolute error in each axis.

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
            err = np.where(np.isfinite(abs_err[:, j]), abs_err[:, j], np.nan)
            lc = LineCollection(segs, cmap="coolwarm", linewidths=2.5)
            lc.set_array(err[:-1])
            lc.set_clim(0.0, np.nanmax(err) if np.isfinite(np.nanmax(err)) else 1.0)
            ax.add_collection(lc)
            ax.autoscale()
            ax.set_aspect("equal", adjustable="datalim")
            fig.colorbar(lc, ax=ax, label=f"|error| in {AXES[j][0]} (ft)")
            ax.set_xlabel("east from start (ft)")
            ax.set_ylabel("north from start (ft)")
            ax.set_title(f"{regime}: error in {AXES[j]}", fontsize=10)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def calibration(levels: list[float], observed: dict[str, list[float]], title: str
                ) -> plt.Figure:
    """Observed vs nominal coverage of central intervals; the diagonal is perfect."""
    fig, ax = plt.subplots(figsize=(5.5, 5.0))
    ax.plot([0, 1], [0, 1], color="black", lw=0.8, label="perfect calibration")
    for name, obs in observed.items():
        ax.plot(levels, obs, marker="o", ms=3, **{**_style(name), "ls": "-"})
    ax.set_xlabel("nominal coverage of central interval")
    ax.set_ylabel("observed coverage")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def error_vs_horizon(horizons: list[float], errors: dict[str, list[float]], title: str
                     ) -> plt.Figure:
    """Median rollout position error (ft) against prediction horizon (s), log-log."""
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for name, err in errors.items():
        e = np.asarray(err, dtype=float)
        ax.plot(horizons, np.where(np.isfinite(e) & (e > 0), e, np.nan), marker="o",
                **{**_style(name), "ls": "-"})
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
