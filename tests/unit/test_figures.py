"""Tests for uam_pinn.reporting.figures: the figures stay readable when a model diverges (its
rollout reaches 1e30 ft or overflows to NaN), and the calibration figure draws observed minus
nominal coverage."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import LogNorm, to_rgba
from mpl_toolkits.mplot3d.art3d import Line3D

from uam_pinn.reporting import figures

DT = 0.2
T = np.arange(101) * DT  # 20 s


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _cruise() -> tuple[np.ndarray, np.ndarray]:
    """Recorded cruise path (ft, NED, not starting at 0) and a PINN path that follows it for
    3 s, then grows exponentially to about 1e30 ft."""
    truth = np.stack([150 * T, 120 * T, 40 * np.sin(T / 4)], axis=1) + [1e3, -2e3, -500.0]
    grow = np.expm1(np.clip(T - 3.0, 0.0, None) * 4.1)
    pred = truth + np.stack([grow, -0.5 * grow, 0.2 * grow], axis=1)
    assert np.nanmax(np.abs(pred)) > 1e29
    return truth, pred


def _box(ax) -> np.ndarray:
    return np.array([ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()])


def _plotted(line: Line3D) -> np.ndarray:
    return np.stack(line.get_data_3d(), axis=1)


def test_fig03_limits_come_from_the_recorded_path_when_the_rollout_diverges():
    truth, pred = _cruise()
    fig = figures.fig03_paths({"cruise": (truth, {"pinn": pred})}, "t", t=T)
    ax = fig.axes[0]
    rec = (truth - truth[0]) * [1.0, 1.0, -1.0]  # north, east, altitude from start
    lo, hi = rec.min(axis=0), rec.max(axis=0)
    box = _box(ax)
    extent = hi - lo + 2 * figures.PATH_MARGIN_FT
    assert np.all(box[:, 0] <= lo) and np.all(box[:, 1] >= hi)  # the recorded path fits
    assert np.all(box[:, 1] - box[:, 0] <= 3 * extent)  # and fills the view
    recorded = [ln for ln in ax.lines if ln.get_label() == "recorded"]
    assert len(recorded) == 1
    assert to_rgba(recorded[0].get_color()) == to_rgba("black")
    np.testing.assert_allclose(_plotted(recorded[0]), rec)
    assert recorded[0].get_zorder() > max(ln.get_zorder() for ln in ax.lines
                                          if ln is not recorded[0])
    (pinn,) = [ln for ln in ax.lines if ln.get_label().startswith("PINN ensemble")]
    shown = _plotted(pinn)
    finite = np.all(np.isfinite(shown), axis=1)
    assert finite[0] and not finite[-1]  # cut, not dropped
    tol = 1e-6 * (box[:, 1] - box[:, 0])
    assert np.all(shown[finite] >= box[:, 0] - tol) and np.all(shown[finite] <= box[:, 1] + tol)
    # It leaves through the box's face: the last drawn point lies on it.
    last = shown[finite][-1]
    assert np.any(np.isclose(last, box[:, 0]) | np.isclose(last, box[:, 1]))
    rel = (pred - truth[0]) * [1.0, 1.0, -1.0]
    k = int(np.argmax(np.any((rel < box[:, 0]) | (rel > box[:, 1]), axis=1)))
    assert 0 < k < len(T) - 1 and np.isnan(shown[k + 1:]).all()
    assert f"leaves the plot at t = {T[k]:.3g} s" in pinn.get_label()
    legend = [tx.get_text() for tx in ax.get_legend().get_texts()]
    assert legend[0] == "recorded" and legend[1] == pinn.get_label()


def test_fig03_hover_is_not_a_point_and_overflow_is_cut():
    truth = np.tile([5.0, 7.0, -100.0], (len(T), 1))  # holds position
    pred = truth + 0.5 * T[:, None]
    pred[T > 10] = np.nan  # the rollout overflowed
    fig = figures.fig03_paths({"hover": (truth, {"pinn": pred})}, "t")
    ax = fig.axes[0]
    box = _box(ax)
    np.testing.assert_allclose(box, [[-figures.PATH_MARGIN_FT, figures.PATH_MARGIN_FT]] * 3)
    (pinn,) = [ln for ln in ax.lines if ln.get_label().startswith("PINN")]
    k = int(np.argmax(~np.all(np.isfinite(pred), axis=1)))
    assert f"leaves the plot at sample {k}" in pinn.get_label()  # no t given


def test_fig03_path_inside_the_box_is_drawn_whole():
    truth, _ = _cruise()
    pred = truth + 5.0
    fig = figures.fig03_paths({"cruise": (truth, {"pinn": pred})}, "t", t=T)
    (pinn,) = [ln for ln in fig.axes[0].lines if ln.get_label().startswith("PINN")]
    assert pinn.get_label() == "PINN ensemble"
    np.testing.assert_allclose(_plotted(pinn), (pred - truth[0]) * [1.0, 1.0, -1.0])


def test_fig09_uses_a_log_colour_scale_with_a_ceiling():
    truth, pred = _cruise()
    err = np.abs(pred - truth) + 0.05
    err[-5:, 2] = np.nan  # an overflowed prediction
    fig = figures.fig09_error_gradient({"cruise": (truth, err)}, "t")
    tracks = [c for ax in fig.axes if ax.get_label() != "<colorbar>" for c in ax.collections]
    assert len(tracks) == 3
    for j, lc in enumerate(tracks):
        norm = lc.norm
        assert isinstance(norm, LogNorm)
        assert figures.ERROR_FLOOR_FT <= norm.vmin < norm.vmax <= figures.ERROR_CEIL_FT
        rgba = lc.to_rgba(lc.get_array())
        # Not one colour: a 0.05 ft error and a 100 ft error differ (a linear scale to 1e30
        # gives both the bottom colour).
        small = int(np.nanargmin(np.abs(err[:-1, j] - 0.05)))
        mid = int(np.nanargmin(np.abs(np.log10(err[:-1, j]) - 2.0)))
        assert err[small, j] < 0.1 and 30 < err[mid, j] < 300
        assert np.abs(rgba[small] - rgba[mid]).max() > 0.2
        # Every segment is drawn, the overflowed ones in the top colour.
        assert np.all(rgba[:, 3] == 1.0)
        np.testing.assert_allclose(rgba[-1], lc.cmap(1.0))
    bars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
    assert len(bars) == 3
    for bar in bars:
        assert "(ft, log scale)" in bar.get_ylabel()
        assert bar._colorbar.extend in ("max", "both")


def test_calibration_draws_observed_minus_nominal():
    levels = [0.1, 0.5, 0.9, 0.99]
    observed = {"pinn": [0.14, 0.66, 0.93, 0.995], "gmr": [0.05, 0.45, 0.88, 0.97]}
    fig = figures.calibration(levels, observed, "t")
    ax = fig.axes[0]
    by_label = {ln.get_label(): ln for ln in ax.lines}
    for name, obs in observed.items():
        line = by_label[figures.MODEL_STYLE[name]["label"]]
        np.testing.assert_allclose(line.get_xdata(), levels)
        np.testing.assert_allclose(line.get_ydata(), np.subtract(obs, levels))
    np.testing.assert_allclose(by_label["perfect calibration"].get_ydata(), 0.0)
    assert ax.get_ylabel() == "observed - nominal coverage"
    lo, hi = ax.get_ylim()
    assert lo < -0.05 and hi > 0.05 and hi - lo < 0.5  # zoomed on the differences


def test_error_vs_horizon_sorts_horizons_and_names_non_finite_medians():
    fig = figures.error_vs_horizon([0.1, 1.0, 10.0, 20.0, 5.0],
                                   {"pinn": [0.6, 5.7, 3e19, None, 1e5],
                                    "persistence": [6.0, 60.0, 700.0, 1800.0, 300.0]}, "t")
    lines = {ln.get_label(): ln for ln in fig.axes[0].lines}
    pinn = lines["PINN ensemble (not finite at 20 s)"]
    np.testing.assert_allclose(pinn.get_xdata(), [0.1, 1.0, 5.0, 10.0, 20.0])
    np.testing.assert_allclose(pinn.get_ydata(), [0.6, 5.7, 1e5, 3e19, np.nan])
    np.testing.assert_allclose(lines["persistence"].get_ydata(), [6, 60, 300, 700, 1800])
