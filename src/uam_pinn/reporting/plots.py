"""Figures only: functions take arrays/DataFrames and return a matplotlib Figure."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # headless: stages run under DVC/CI without a display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

REGIME_COLORS = {"hover": "tab:blue", "transition": "tab:orange", "cruise": "tab:green"}


#: Columns ``fig02_profiles`` reads from a segments file.
FIG02_COLUMNS = ["segment_id", "t", "x", "y", "z", "x_dot", "y_dot", "z_dot"]


def fig02_profiles(segments: dict[str, pd.DataFrame]) -> plt.Figure:
    """Paper Fig. 2: position, velocity and acceleration in X, Y, Z against time.

    Args:
        segments: one representative segment per regime (columns t, x, y, z, x_dot, y_dot,
            z_dot). Positions are shown relative to the segment start; acceleration is the
            time derivative of the recorded NED velocity (central differences).
    """
    fig, axes = plt.subplots(3, 3, figsize=(13, 9), sharex=True)
    rows = [("position", "ft"), ("velocity", "ft/s"), ("acceleration", "ft/s$^2$")]
    for regime, seg in segments.items():
        t = seg["t"].to_numpy()
        for j, axis in enumerate("xyz"):
            pos = seg[axis].to_numpy()
            vel = seg[f"{axis}_dot"].to_numpy()
            acc = np.gradient(vel, t)
            for i, values in enumerate((pos - pos[0], vel, acc)):
                axes[i, j].plot(t, values, color=REGIME_COLORS.get(regime), lw=1.2, label=regime)
    for i, (what, unit) in enumerate(rows):
        for j, axis in enumerate("XYZ"):
            ax = axes[i, j]
            ax.grid(alpha=0.3)
            ax.set_ylabel(f"{axis} {what} ({unit})")
            if i == 2:
                ax.set_xlabel("time in segment (s)")
    axes[0, 0].legend(loc="best", fontsize=9)
    fig.suptitle("Fig. 2: NED position (from segment start), velocity and acceleration (Z down);\n"
                 "per regime the segment of median mean airspeed")
    fig.tight_layout()
    return fig
