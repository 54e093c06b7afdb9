"""Tests of the preprocess stage: outlier filter, derivatives, split, scaler, stage outputs, bad input.

Unit tests use synthetic signals with known answers (spike positions and sizes, analytic
derivatives). Stage tests simulate a tiny data set ONCE per module (``sim_raw``, ~30 s) and run
``stages/preprocess.py``'s ``main`` on it; every stage call gets its own MLflow SQLite DB under a
temp dir (``MLFLOW_TRACKING_URI``) and runs with the temp dir as cwd, so the repository is
never touched.

Thresholds (stated here so they are not read off the code's output):
  * filter on spiky smooth signals (8 sigma spikes): recall >= 0.95, precision >= 0.90;
  * filter on the simulated data against ``injected_glitch``: recall >= 0.90, precision >= 0.90;
  * central differences: error ratio for dt -> dt/2 in [3, 5]; exact on quadratics (1e-9);
  * Savitzky-Golay (window 11, order 3): exact on cubics (1e-9), < 1e-4 relative on a 1 Hz sine;
  * scaler: normalised training states span [-1, 1] within 1e-12.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
import warm
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import savgol_coeffs

from uam_pinn.data.filtering import (
    DerivativeMethod,
    differentiate,
    flag_outliers,
    interpolate_flagged,
    moving_average,
)
from uam_pinn.data.scaler import MinMaxScaler
from uam_pinn.data.split import stratified_split

REPO = Path(__file__).resolve().parents[2]
STAGES = REPO / "stages"
STATES = ("x", "y", "z", "u", "v", "w", "p", "q", "r", "phi", "theta", "psi")  # docs/design.md order
# Units per docs/design.md ("Data schema and units").
STATE_UNITS = dict(zip(STATES, ["ft"] * 3 + ["ft/s"] * 3 + ["rad/s"] * 3 + ["rad"] * 3))

DT = 0.005
N = 2001  # 10 s at 200 Hz
T = np.arange(N) * DT
WINDOW, K = 21, 3.0  # the filter defaults of params.yaml


def _load_stage(name: str):
    spec = importlib.util.spec_from_file_location(f"_stage_{name}_under_test", STAGES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# =============================================================== 1. outlier filter
# Smooth signals (value, sensor-noise sigma). Noise sigmas are of the order of the simulator's.
SMOOTH = {
    "position_ramp": (200.0 * T + 5.0, 0.1),
    "velocity_ramp": (-3.0 * T + 120.0, 0.05),
    "quadratic": (3.0 * T**2 - 2.0 * T + 1.0, 0.05),
    "sinusoid": (np.sin(2 * np.pi * 0.5 * T + 0.3), 0.01),
    "two_tone": (5.0 * np.sin(2 * np.pi * 0.2 * T) + 2.0 * np.cos(2 * np.pi * 0.7 * T), 0.05),
    "angle_sine": (0.2 * np.sin(2 * np.pi * 0.1 * T), 0.001),
}


def _inject(x: np.ndarray, rng: np.random.Generator, n_spikes: int, size: float,
            lo: int = 1, hi: int = N - 1, min_gap: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Add +-size spikes at n_spikes distinct random positions in [lo, hi), at least
    ``min_gap`` samples apart."""
    y = x.copy()
    while True:
        pos = rng.choice(np.arange(lo, hi), n_spikes, replace=False)
        if np.diff(np.sort(pos)).min() >= min_gap:
            break
    y[pos] += rng.choice([-1.0, 1.0], n_spikes) * size
    truth = np.zeros(len(x), bool)
    truth[pos] = True
    return y, truth


@pytest.mark.parametrize("window", [3, 5, 21, 101])
def test_moving_average_of_linear_signal_is_the_signal_including_ends(window: int) -> None:
    ramps = np.stack([200.0 * T + 5.0, -37.3 * T + 1.0e4, 0.01 * T - 3.0, np.full(N, 2.5)], axis=1)
    got = moving_average(ramps, window)
    assert got.shape == ramps.shape
    np.testing.assert_allclose(got, ramps, rtol=0, atol=1e-9 * np.abs(ramps).max())
    # 1-D input gives the same per column.
    np.testing.assert_allclose(moving_average(ramps[:, 0], window), got[:, 0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("n", [
    11, 21, 40, 5,
])
def test_moving_average_linear_short_signals(n: int) -> None:
    x = 3.0 * np.arange(n) + 1.0
    np.testing.assert_allclose(moving_average(x, WINDOW), x, rtol=0, atol=1e-9)


def test_moving_average_interior_is_the_centred_mean() -> None:
    # Known answers away from the ends: box impulse response, and for x_k = k^2 the window mean
    # is k^2 + h(h+1)/3 (sum of j^2 over j = -h..h divided by 2h+1).
    h = WINDOW // 2
    imp = np.zeros(N)
    imp[1000] = 1.0
    got = moving_average(imp, WINDOW)
    expected = np.zeros(N)
    expected[1000 - h:1000 + h + 1] = 1.0 / WINDOW
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)
    k = np.arange(N, dtype=float)
    got = moving_average(k**2, WINDOW)
    np.testing.assert_allclose(got[h:-h], (k**2 + h * (h + 1) / 3.0)[h:-h], rtol=1e-12)


@pytest.mark.parametrize("name", ["sinusoid", "two_tone", "angle_sine", "cubic", "exponential",
                                  "constant", "fast_sine"])
def test_noise_free_smooth_signals_get_no_flags(name: str) -> None:
    x = {
        "sinusoid": SMOOTH["sinusoid"][0], "two_tone": SMOOTH["two_tone"][0],
        "angle_sine": SMOOTH["angle_sine"][0], "cubic": T**3 - 5.0 * T,
        "exponential": np.exp(0.3 * T), "constant": np.full(N, 3.0),
        "fast_sine": 10.0 * np.sin(2 * np.pi * 3.0 * T + 0.3),
    }[name]
    mask = flag_outliers(x, WINDOW, K)
    assert mask.shape == x.shape and mask.dtype == bool
    assert not mask.any(), f"{name}: {mask.sum()} flags at {np.flatnonzero(mask)[:10]}"


@pytest.mark.parametrize("name", ["ramps", "quadratics"])
def test_noise_free_ramps_and_quadratics_get_no_flags(name: str) -> None:
    if name == "ramps":  # position ramps (cruise), velocity ramp, angle ramp; incl. segment ends
        signals = [200.0 * T + 5.0, -37.3 * T + 1.0e4, -3.0 * T + 120.0, 0.05 * T + 0.1]
    else:
        signals = [3.0 * T**2 - 2.0 * T + 1.0, -0.5 * T**2 + 40.0 * T]
    counts = [int(flag_outliers(x, WINDOW, K).sum()) for x in signals]
    assert counts == [0] * len(signals)


def test_noisy_ramp_ends_are_not_flagged() -> None:
    # With 'nearest' padding the end samples of a 200 ft/s ramp (1 ft per sample) would be
    # ~2.75 ft = 27 sigma off their reference, so every one of them would be flagged; point
    # reflection must keep them clean. (Its pad carries the noise of x_0 twice, so the deviation
    # spread next to the ends is ~1.4x the interior one: a rare false flag there is allowed.)
    x0, sigma = SMOOTH["position_ramp"]
    ends = total = 0
    for seed in range(20):
        x = x0 + sigma * np.random.default_rng(seed).standard_normal(N)
        mask = flag_outliers(x, WINDOW, K)
        ends += int(mask[:WINDOW].sum() + mask[-WINDOW:].sum())
        total += 2 * WINDOW
    assert ends <= 0.01 * total


def test_clean_noisy_signals_have_few_false_flags() -> None:
    # Gaussian noise: the k = 3 fence lies at ~4.7 sigma, so false flags are ~1e-5 per sample.
    flagged = total = 0
    for i, (x0, sigma) in enumerate(SMOOTH.values()):
        for seed in range(5):
            x = x0 + sigma * np.random.default_rng([i, seed]).standard_normal(N)
            flagged += int(flag_outliers(x, WINDOW, K).sum())
            total += N
    assert flagged <= 1e-3 * total


def test_spikes_found_with_high_recall_and_precision() -> None:
    """8-sigma spikes (sigma = sensor noise) at random positions on noisy smooth signals, and
    isolated (> 2 windows apart) 8-std spikes on noise-free sinusoids (the simulator's glitch
    size): recall >= 0.95, precision >= 0.90 per signal. Close pairs on noise-free signals:
    see test_close_spike_pair_on_noise_free_signal."""
    per_signal = {}
    cases = [(name, x0, sigma, 8.0 * sigma, 1) for name, (x0, sigma) in SMOOTH.items()]
    cases += [(f"{name}_noise_free", SMOOTH[name][0], 0.0, 8.0 * SMOOTH[name][0].std(),
               2 * WINDOW + 1) for name in ("sinusoid", "two_tone", "angle_sine")]
    for i, (name, x0, sigma, size, gap) in enumerate(cases):
        tp = fl = inj = 0
        for seed in range(15):
            rng = np.random.default_rng([7, i, seed])
            x = x0 + sigma * rng.standard_normal(N)
            y, truth = _inject(x, rng, 10, size, min_gap=gap)
            mask = flag_outliers(y, WINDOW, K)
            tp += int((mask & truth).sum())
            fl += int(mask.sum())
            inj += int(truth.sum())
        per_signal[name] = (tp / inj, tp / max(fl, 1))
    for name, (recall, precision) in per_signal.items():
        assert recall >= 0.95, (name, recall)
        assert precision >= 0.90, (name, precision)


@pytest.mark.parametrize("run", [2, 3])
def test_run_of_adjacent_spikes_is_found(run: int) -> None:
    found = total = false = 0
    for i, (x0, sigma) in enumerate(SMOOTH.values()):
        for seed in range(5):
            rng = np.random.default_rng([11, run, i, seed])
            y = x0 + sigma * rng.standard_normal(N)
            start = int(rng.integers(50, N - 50))
            y[start:start + run] += 8.0 * sigma * rng.choice([-1.0, 1.0])
            mask = flag_outliers(y, WINDOW, K)
            found += int(mask[start:start + run].sum())
            total += run
            false += int(mask.sum() - mask[start:start + run].sum())
    assert found == total
    assert found / (found + false) >= 0.90


def test_close_spike_pair_on_noise_free_signal() -> None:
    x0 = SMOOTH["angle_sine"][0]
    y = x0.copy()
    y[[600, 618]] += 8.0 * x0.std()
    assert np.flatnonzero(flag_outliers(y, WINDOW, K)).tolist() == [600, 618]


def test_huge_spike_does_not_drag_its_neighbours_into_the_mask() -> None:
    # A 1000-sigma spike moves the leave-one-out mean of its neighbours by 50 sigma; the
    # iteration with the flagged sample interpolated must clear them again.
    x0, sigma = SMOOTH["sinusoid"]
    y = x0 + sigma * np.random.default_rng(3).standard_normal(N)
    y[700] += 1000.0 * sigma
    assert np.flatnonzero(flag_outliers(y, WINDOW, K)).tolist() == [700]


@pytest.mark.parametrize("where", ["first", "last"])
def test_spike_on_the_end_sample_is_found(where: str) -> None:
    x0, sigma = SMOOTH["position_ramp"]
    x = x0 + sigma * np.random.default_rng(5).standard_normal(N)
    pos = 0 if where == "first" else N - 1
    y = x.copy()
    y[pos] += 8.0 * x.std()
    mask = flag_outliers(y, WINDOW, K)
    assert np.flatnonzero(mask).tolist() == [pos]


def test_flag_outliers_treats_columns_independently() -> None:
    rng = np.random.default_rng(9)
    cols = []
    for x0, sigma in SMOOTH.values():
        y, _ = _inject(x0 + sigma * rng.standard_normal(N), rng, 6, 8.0 * sigma)
        cols.append(y)
    stack = np.stack(cols, axis=1)
    got = flag_outliers(stack, WINDOW, K)
    assert got.shape == stack.shape
    for j, col in enumerate(cols):
        np.testing.assert_array_equal(got[:, j], flag_outliers(col, WINDOW, K))


def test_interpolation_restores_linear_signal_at_spikes() -> None:
    clean = 200.0 * T + 5.0
    y = clean.copy()
    y[500] += 3000.0  # single spike
    y[1200:1203] -= 800.0  # run of 3
    mask = flag_outliers(y, WINDOW, K)
    assert mask[500] and mask[1200:1203].all()
    restored = interpolate_flagged(y, mask)
    np.testing.assert_allclose(restored, clean, rtol=0, atol=1e-9 * np.abs(clean).max())
    # The input is not modified in place.
    assert y[500] == clean[500] + 3000.0


def test_interpolate_flagged_known_values() -> None:
    x = np.array([[0.0, 10.0], [1.0, 11.0], [100.0, 12.0], [-50.0, 13.0], [4.0, 99.0]])
    mask = np.array([[False, False], [False, False], [True, False], [True, False],
                     [False, True]])
    got = interpolate_flagged(x, mask)
    # Column 0: linear between (1, 1) and (4, 4); column 1: end sample holds the last good value.
    np.testing.assert_allclose(got[:, 0], [0.0, 1.0, 2.0, 3.0, 4.0])
    # A flagged end sample is extrapolated along the line of its two good neighbours.
    np.testing.assert_allclose(got[:, 1], [10.0, 11.0, 12.0, 13.0, 14.0])
    np.testing.assert_allclose(interpolate_flagged(x[:, 0], mask[:, 0]), [0, 1, 2, 3, 4.0])


# ========================================================= 2. numerical derivatives
def _max_err(method: DerivativeMethod, dt: float, omega: float) -> float:
    t = np.arange(0.0, 2.0 + dt / 2, dt)
    return float(np.abs(differentiate(np.sin(omega * t), dt, method) - omega * np.cos(omega * t)).max())


def test_central_difference_error_is_second_order() -> None:
    omega = 2 * np.pi * 1.0
    errs = [_max_err(DerivativeMethod.central, dt, omega) for dt in (0.02, 0.01, 0.005, 0.0025)]
    ratios = [a / b for a, b in zip(errs, errs[1:])]
    assert all(3.0 <= r <= 5.0 for r in ratios), ratios
    # Truncation error of the one-sided 2nd-order end formula is (omega dt)^2 / 3 relative.
    assert errs[2] <= 1.2 * omega * (omega * 0.005) ** 2 / 3.0


def test_central_difference_exact_on_quadratic_including_ends() -> None:
    x = np.stack([3.0 * T**2 - 2.0 * T + 1.0, -0.5 * T**2 + 40.0 * T], axis=1)
    exact = np.stack([6.0 * T - 2.0, -T + 40.0], axis=1)
    np.testing.assert_allclose(differentiate(x, DT, DerivativeMethod.central), exact,
                               rtol=0, atol=1e-9)


def test_savgol_exact_on_cubic_including_ends() -> None:
    t = np.arange(0.0, 2.0 + DT / 2, DT)
    x = np.stack([2.0 * t**3 - t**2 + 3.0 * t - 1.0, -0.7 * t**3 + 4.0 * t], axis=1)
    exact = np.stack([6.0 * t**2 - 2.0 * t + 3.0, -2.1 * t**2 + 4.0], axis=1)
    got = differentiate(x, DT, DerivativeMethod.savgol, window=11, order=3)
    np.testing.assert_allclose(got, exact, rtol=0, atol=1e-9)


def test_both_methods_match_the_derivative_of_a_sine() -> None:
    omega = 2 * np.pi * 1.0
    sav = _max_err(DerivativeMethod.savgol, DT, omega)
    cen = _max_err(DerivativeMethod.central, DT, omega)
    assert sav < 1e-4 * omega
    assert cen < 5e-4 * omega
    # Default window/order of differentiate are the params defaults (11, 3).
    t = np.arange(0.0, 2.0 + DT / 2, DT)
    np.testing.assert_allclose(differentiate(np.sin(omega * t), DT, DerivativeMethod.savgol),
                               omega * np.cos(omega * t), rtol=0, atol=1e-4 * omega)


# ========================================================================= 3. split
def _labels(counts: dict[tuple[str, str], int], start: int = 0) -> pd.DataFrame:
    rows, sid = [], start
    for (regime, turb), n in counts.items():
        for _ in range(n):
            rows.append({"segment_id": sid, "regime": regime, "turbulence": turb})
            sid += 3  # non-contiguous ids
    return pd.DataFrame(rows).set_index("segment_id")


def _check_split(labels: pd.DataFrame, split: pd.Series, f: float) -> None:
    assert set(split.index) == set(labels.index) and len(split) == len(labels)
    assert set(split.unique()) <= {"train", "test"}
    train = set(split.index[split == "train"])
    test = set(split.index[split == "test"])
    assert not train & test and train | test == set(labels.index)
    assert len(train) == round(f * len(labels))
    for _, grp in labels.groupby(["regime", "turbulence"]):
        n_tr = sum(1 for i in grp.index if i in train)
        assert abs(n_tr - f * len(grp)) < 1.0 + 1e-9, (len(grp), n_tr)


LARGE = {(r, t): n for (r, t), n in zip(
    [(r, t) for r in ("hover", "transition", "cruise") for t in ("none", "light", "moderate",
                                                                  "severe")],
    [17, 23, 9, 31, 12, 5, 28, 14, 19, 7, 22, 13])}


@pytest.mark.parametrize("f", [0.8, 0.7, 0.33])
def test_split_large_label_set(f: float) -> None:
    labels = _labels(LARGE)
    split = stratified_split(labels, f, seed=42)
    _check_split(labels, split, f)


def test_split_seed_reproducible_and_seed_dependent() -> None:
    labels = _labels(LARGE)
    a = stratified_split(labels, 0.8, seed=1)
    b = stratified_split(labels, 0.8, seed=1)
    c = stratified_split(labels.sample(frac=1.0, random_state=0), 0.8, seed=1)  # row order
    d = stratified_split(labels, 0.8, seed=2)
    pd.testing.assert_series_equal(a.sort_index(), b.sort_index())
    pd.testing.assert_series_equal(a.sort_index(), c.sort_index())
    assert set(a.index[a == "train"]) != set(d.index[d == "train"])


@pytest.mark.parametrize("f", [0.8, 0.5, 0.75])
def test_split_one_segment_per_stratum_keeps_a_test_split(f: float) -> None:
    labels = _labels({k: 1 for k in LARGE})  # 12 strata of one segment
    split = stratified_split(labels, f, seed=0)
    _check_split(labels, split, f)
    assert (split == "test").sum() >= 1 and (split == "train").sum() >= 1


@settings(max_examples=60, deadline=None)
@given(sizes=st.lists(st.integers(0, 9), min_size=12, max_size=12).filter(lambda s: sum(s) > 0),
       f=st.floats(0.05, 0.95), seed=st.integers(0, 2**31))
def test_split_properties(sizes: list[int], f: float, seed: int) -> None:
    counts = {k: n for k, n in zip(LARGE, sizes) if n}
    labels = _labels(counts)
    if abs(f * len(labels) % 1.0 - 0.5) < 1e-6:  # round-half is ambiguous; skip exact ties
        return
    _check_split(labels, stratified_split(labels, f, seed), f)


# ======================================================================== 4. scaler
def test_scaler_unit_roundtrip_and_range() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal([100.0, -5.0, 0.01], [1000.0, 3.0, 1e-3], size=(500, 3))
    sc = MinMaxScaler(("x", "u", "p"), x.min(axis=0), x.max(axis=0))
    z = sc.transform(x)
    np.testing.assert_allclose(z.min(axis=0), -1.0, atol=1e-12)
    np.testing.assert_allclose(z.max(axis=0), 1.0, atol=1e-12)
    np.testing.assert_allclose(sc.inverse(z), x, rtol=1e-12, atol=1e-12 * np.abs(x).max())
    back = MinMaxScaler.from_json(json.loads(json.dumps(sc.to_json())))
    np.testing.assert_allclose(back.transform(x), z, rtol=0, atol=1e-15)
    assert {c: v["unit"] for c, v in sc.to_json()["columns"].items()} == {
        "x": "ft", "u": "ft/s", "p": "rad/s"}


def test_scaler_load_keeps_column_order(tmp_path: Path) -> None:
    from uam_pinn import io

    lo, hi = -np.arange(1.0, 13.0), np.arange(1.0, 13.0) ** 2
    io.write_json(tmp_path / "scaler.json", MinMaxScaler(STATES, lo, hi).to_json())
    back = MinMaxScaler.load(tmp_path / "scaler.json")
    assert back.columns == STATES
    x = np.stack([lo, hi])
    np.testing.assert_allclose(back.transform(x), [[-1.0] * 12, [1.0] * 12])


def test_scaler_load_malformed_names_file(tmp_path: Path) -> None:
    bad = tmp_path / "scaler.json"
    bad.write_text('{"columns": {"x": {"min": 0.0}}}')
    with pytest.raises(ValueError, match=re.escape(str(bad))):
        MinMaxScaler.load(bad)


# ============================================================ stage fixtures
TINY = {
    "simulate": {"n_segments": 8, "n_ood_segments": 3, "run_duration_s": 25.0,
                 "segment_duration_s": 10.0, "chunk_size": 4, "workers": 1,
                 "glitches": {"rate": 0.002}},
}


@dataclass(frozen=True)
class Sim:
    root: Path
    params: Path
    raw: Path
    db_uri: str


def _stage_context(mp: pytest.MonkeyPatch, cwd: Path, db_uri: str) -> None:
    mp.setenv("MLFLOW_TRACKING_URI", db_uri)
    for var in ("DVC_ROOT", "DVC_STAGE", "DVC_EXP_NAME", "DVC_EXP_BASELINE_REV"):
        mp.delenv(var, raising=False)
    mp.chdir(cwd)


@pytest.fixture(scope="module")
def sim_raw(tmp_path_factory: pytest.TempPathFactory) -> Sim:
    root = tmp_path_factory.mktemp("preprocess_stage")
    params = root / "params.yaml"
    params.write_text(yaml.safe_dump(TINY))
    db_uri = f"sqlite:///{root / 'mlflow.db'}"
    with pytest.MonkeyPatch.context() as mp:
        _stage_context(mp, root, db_uri)
        rc = _load_stage("simulate").main(["--params", str(params), "--out-dir", str(root / "raw"),
                                           "--reports-dir", str(root / "sim_reports")])
    assert rc == 0
    return Sim(root, params, root / "raw", db_uri)


@pytest.fixture(scope="module")
def preprocess_main():
    return _load_stage("preprocess").main


def _run_preprocess(main, sim: Sim, raw: Path, out: Path, reports: Path,
                    params: Path | None = None) -> int:
    with pytest.MonkeyPatch.context() as mp:
        _stage_context(mp, sim.root, sim.db_uri)
        return main(["--params", str(params or sim.params), "--raw-dir", str(raw),
                     "--out-dir", str(out), "--reports-dir", str(reports)])


@pytest.fixture(scope="module")
def processed(sim_raw: Sim, preprocess_main) -> tuple[Path, Path]:
    out, reports = sim_raw.root / "processed", sim_raw.root / "reports"
    assert _run_preprocess(preprocess_main, sim_raw, sim_raw.raw, out, reports) == 0
    return out, reports


# ================================================================= 5. stage outputs
def test_stage_writes_every_output(processed: tuple[Path, Path]) -> None:
    out, reports = processed
    for name in ("train.parquet", "val.parquet", "test.parquet", "ood.parquet", "scaler.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for name in ("tables/preprocess_filter.md", "tables/preprocess_filter.csv",
                 "tables/split.md", "metrics/preprocess.json"):
        assert (reports / name).is_file() and (reports / name).stat().st_size > 0, name
    # No temp leftovers in the output dir.
    assert sorted(p.name for p in out.iterdir()) == ["ood.parquet", "scaler.json",
                                                      "test.parquet", "train.parquet",
                                                      "val.parquet"]


def test_stage_columns_and_segment_split(sim_raw: Sim, processed: tuple[Path, Path]) -> None:
    out, reports = processed
    metrics = json.loads((reports / "metrics" / "preprocess.json").read_text())
    raw_ids = set(pd.read_parquet(sim_raw.raw / "segments.parquet",
                                  columns=["segment_id"])["segment_id"])
    raw_ood = set(pd.read_parquet(sim_raw.raw / "ood.parquet", columns=["segment_id"])["segment_id"])
    ids = {}
    for name in ("train", "val", "test", "ood"):
        cols = pq.ParquetFile(out / f"{name}.parquet").schema_arrow.names
        for s in STATES:
            for c in (s, f"{s}_true", f"{s}_dot", f"{s}_dot_num", f"{s}_norm"):
                assert c in cols, (name, c)
        assert "filter_flags" in cols
        ids[name] = set(pd.read_parquet(out / f"{name}.parquet", columns=["segment_id"])
                        ["segment_id"])
        assert ids[name], name
    assert not ids["train"] & ids["test"] and not ids["val"] & (ids["train"] | ids["test"])
    fitted = ids["train"] | ids["val"]
    assert (fitted | ids["test"]) <= raw_ids
    assert len(fitted | ids["test"]) + metrics["segments_dropped"] == len(raw_ids)
    assert ids["ood"] <= raw_ood and not ids["ood"] & raw_ids
    assert metrics["n_train_segments"] == len(ids["train"])
    assert metrics["n_val_segments"] == len(ids["val"])
    assert metrics["n_test_segments"] == len(ids["test"])
    # With 8 segments and train_fraction 0.8: round(6.4) = 6 training + validation segments,
    # of which validation_fraction 0.125 -> round(0.75) = 1 is validation.
    assert metrics["segments_dropped"] == 0
    assert len(fitted) == 6 and len(ids["val"]) == 1


def _merged(raw: Path, processed_file: Path) -> pd.DataFrame:
    a = pd.read_parquet(raw)
    b = pd.read_parquet(processed_file)
    return a.merge(b, on=["segment_id", "t"], suffixes=("_raw", ""), validate="one_to_one")


def test_stage_keeps_exact_derivatives_and_unflagged_samples(sim_raw: Sim,
                                                             processed: tuple[Path, Path]) -> None:
    out, _ = processed
    for raw_name, names in (("segments", ("train", "val", "test")), ("ood", ("ood",))):
        for name in names:
            m = _merged(sim_raw.raw / f"{raw_name}.parquet", out / f"{name}.parquet")
            flags = m["filter_flags"].to_numpy().astype(np.int64)
            for j, s in enumerate(STATES):
                # The truth and the plan are carried through untouched (only the measured
                # states are filtered).
                np.testing.assert_array_equal(m[f"{s}_true"], m[f"{s}_true_raw"])
                # The simulator's exact derivative passes through untouched.
                np.testing.assert_array_equal(m[f"{s}_dot"], m[f"{s}_dot_raw"])
                # smoothing_window 0: a sample not flagged keeps its recorded value.
                keep = (flags >> j) & 1 == 0
                np.testing.assert_array_equal(m.loc[keep, s], m.loc[keep, f"{s}_raw"])


def test_stage_filter_finds_injected_glitches(sim_raw: Sim, processed: tuple[Path, Path]) -> None:
    """Against ``injected_glitch``/``glitch_state``: recall >= 0.90, precision >= 0.90."""
    out, reports = processed
    df = pd.concat([pd.read_parquet(out / f"{n}.parquet") for n in ("train", "test")])
    flags = df["filter_flags"].to_numpy().astype(np.int64)
    bits = (flags[:, None] >> np.arange(len(STATES))) & 1 == 1
    gs = df["glitch_state"].to_numpy().astype(int)
    truth = gs[:, None] == np.arange(len(STATES))[None, :]
    assert np.array_equal(truth.any(axis=1), df["injected_glitch"].to_numpy())
    n_inj = int(truth.sum())
    assert n_inj >= 15, "fixture should inject enough glitches to measure the filter"
    tp = int((bits & truth).sum())
    assert tp / n_inj >= 0.90
    assert tp / bits.sum() >= 0.90
    # The report table and the metrics agree on the same bound.
    table = pd.read_csv(reports / "tables" / "preprocess_filter.csv", index_col="signal")
    assert list(table.index) == list(STATES)
    assert table["true_positive"].sum() / table["injected"].sum() >= 0.90
    assert table["true_positive"].sum() / table["flagged"].sum() >= 0.90
    metrics = json.loads((reports / "metrics" / "preprocess.json").read_text())
    for s in STATES:
        if table.loc[s, "injected"] > 0:
            assert metrics[f"recall.{s}"] == pytest.approx(
                table.loc[s, "true_positive"] / table.loc[s, "injected"])


def test_stage_derivative_error_is_the_savgol_noise_gain(processed: tuple[Path, Path]) -> None:
    # Default params: savgol window 11, order 3, on states with Gaussian sensor noise sigma
    # (0.1 ft, 0.05 ft/s, 0.002 rad/s, 0.001 rad): RMS(num - exact) ~ sigma ||c|| / dt.
    _, reports = processed
    metrics = json.loads((reports / "metrics" / "preprocess.json").read_text())
    gain = np.sqrt((savgol_coeffs(11, 3, deriv=1, delta=1.0) ** 2).sum()) / DT
    sigma = np.repeat([0.1, 0.05, 0.002, 0.001], 3)
    for s, sg in zip(STATES, sigma):
        ratio = metrics[f"derivative_rms_diff.{s}"] / (sg * gain)
        assert 0.9 <= ratio <= 1.2, (s, ratio)


# ========================================================= 4b. scaler in the stage
def test_stage_scaler_spans_training_and_roundtrips(processed: tuple[Path, Path]) -> None:
    out, _ = processed
    obj = json.loads((out / "scaler.json").read_text())
    assert {c: v["unit"] for c, v in obj["columns"].items()} == STATE_UNITS
    # Built by name: MinMaxScaler.load reorders the columns (see
    # test_scaler_load_keeps_column_order).
    sc = MinMaxScaler(STATES, np.array([obj["columns"][s]["min"] for s in STATES]),
                      np.array([obj["columns"][s]["max"] for s in STATES]))
    train = pd.read_parquet(out / "train.parquet")
    x = train[list(STATES)].to_numpy()
    z = train[[f"{s}_norm" for s in STATES]].to_numpy()
    np.testing.assert_allclose(z.min(axis=0), -1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(z.max(axis=0), 1.0, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sc.minimum, x.min(axis=0))
    np.testing.assert_array_equal(sc.maximum, x.max(axis=0))
    scale = 0.5 * (sc.maximum - sc.minimum)
    np.testing.assert_allclose(sc.transform(x), z, rtol=0, atol=1e-12)
    for j in range(len(STATES)):  # per column: tolerance relative to that column's magnitude
        tol = 1e-12 * np.abs(x[:, j]).max()
        np.testing.assert_allclose(sc.inverse(sc.transform(x))[:, j], x[:, j], rtol=0, atol=tol)
        np.testing.assert_allclose(sc.inverse(z)[:, j], x[:, j], rtol=0, atol=tol)
    for name in ("test", "ood"):
        df = pd.read_parquet(out / f"{name}.parquet")
        np.testing.assert_allclose(df[[f"{s}_norm" for s in STATES]].to_numpy(),
                                   (df[list(STATES)].to_numpy() - sc.centre) / scale,
                                   rtol=1e-12, atol=1e-12)
    # Derivative statistics come from the training split's exact derivatives (population std).
    std = obj["derivative_std"]
    for s in STATES:
        assert std[f"{s}_dot"] == pytest.approx(train[f"{s}_dot"].std(ddof=0), rel=1e-9)


def test_stage_scaler_fitted_on_training_only(sim_raw: Sim, processed: tuple[Path, Path],
                                              preprocess_main, tmp_path: Path) -> None:
    out_a, _ = processed
    test_ids = sorted(set(pd.read_parquet(out_a / "test.parquet", columns=["segment_id"])
                          ["segment_id"]))
    assert test_ids
    # Raw file B = raw file A with the test segments' states mapped x -> 3 x + 500 (and their
    # exact derivatives x3, consistently); every other byte of data is the same.
    table = pq.read_table(sim_raw.raw / "segments.parquet")
    in_test = pc.is_in(table["segment_id"], value_set=pa.array(test_ids, pa.int64()))
    for s in STATES:
        for col, a, b in ((s, 3.0, 500.0), (f"{s}_dot", 3.0, 0.0)):
            i = table.schema.get_field_index(col)
            new = pc.if_else(in_test, pc.add(pc.multiply(table[col], a), b), table[col])
            table = table.set_column(i, table.schema.field(i), new)
    raw_b = tmp_path / "raw"
    raw_b.mkdir()
    pq.write_table(table, raw_b / "segments.parquet")
    shutil.copy(sim_raw.raw / "ood.parquet", raw_b / "ood.parquet")
    out_b = tmp_path / "processed"
    assert _run_preprocess(preprocess_main, sim_raw, raw_b, out_b, tmp_path / "reports") == 0

    assert (out_b / "scaler.json").read_bytes() == (out_a / "scaler.json").read_bytes()
    test_a = pd.read_parquet(out_a / "test.parquet")
    test_b = pd.read_parquet(out_b / "test.parquet")
    assert sorted(set(test_b["segment_id"])) == test_ids
    assert not np.allclose(test_a[list(STATES)].to_numpy(), test_b[list(STATES)].to_numpy())
    # The changed test states lie outside the training range: their normalised values leave [-1, 1].
    assert np.abs(test_b[[f"{s}_norm" for s in STATES]].to_numpy()).max() > 1.5
    pd.testing.assert_frame_equal(pd.read_parquet(out_a / "train.parquet"),
                                  pd.read_parquet(out_b / "train.parquet"))


# ================================================================== 6. bad input
def _copy_raw(sim: Sim, dst: Path) -> Path:
    dst.mkdir(parents=True)
    for name in ("segments.parquet", "ood.parquet"):
        shutil.copy(sim.raw / name, dst / name)
    return dst


def _set_value(path: Path, column: str, value: float) -> None:
    table = pq.read_table(path)
    arr = table[column].to_numpy().copy()
    arr[len(arr) // 3] = value
    i = table.schema.get_field_index(column)
    pq.write_table(table.set_column(i, table.schema.field(i), pa.array(arr)), path)


def _make_bad(case: str, sim: Sim, tmp: Path) -> tuple[Path, Path, Path, tuple[str, ...]]:
    """Returns (raw dir, params file, file named in the error, words the error must contain)."""
    raw = _copy_raw(sim, tmp / "raw")
    seg, ood = raw / "segments.parquet", raw / "ood.parquet"
    params = sim.params
    if case == "missing_column":
        table = pq.read_table(seg)
        pq.write_table(table.drop(["theta"]), seg)
        return raw, params, seg, ("theta",)
    if case == "no_truth":  # a data set written before the truth columns existed
        table = pq.read_table(seg)
        pq.write_table(table.drop([c for c in table.column_names if c.endswith("_true")]), seg)
        return raw, params, seg, ("predate", "truth", "simulate")
    if case == "nan_state":
        _set_value(seg, "q", float("nan"))
        return raw, params, seg, ("q",)
    if case == "inf_state":
        _set_value(ood, "theta", float("-inf"))
        return raw, params, ood, ("theta",)
    if case == "empty_file":
        schema = pq.read_schema(seg)
        pq.write_table(schema.empty_table(), seg)
        return raw, params, seg, ()
    if case == "truncated":
        data = seg.read_bytes()
        seg.write_bytes(data[: len(data) // 2])
        return raw, params, seg, ()
    if case == "missing_file":
        ood.unlink()
        return raw, params, ood, ()
    cfg = yaml.safe_load(sim.params.read_text())
    params = tmp / "bad_params.yaml"
    if case == "even_window":
        cfg["preprocess"] = {"filter": {"window": 20}}
        words = ("window",)
    elif case == "train_fraction":
        cfg["preprocess"] = {"train_fraction": 1.5}
        words = ("train_fraction",)
    else:
        raise AssertionError(case)
    params.write_text(yaml.safe_dump(cfg))
    return raw, params, params, words


BAD_CASES = ["missing_column", "no_truth", "nan_state", "inf_state", "empty_file", "truncated",
             "missing_file", "even_window", "train_fraction"]


def _files_under(*dirs: Path) -> list[Path]:
    return [p for d in dirs if d.exists() for p in d.rglob("*")]


@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_input_raises_one_line_and_writes_nothing(case: str, sim_raw: Sim, preprocess_main,
                                                      tmp_path: Path) -> None:
    raw, params, named, words = _make_bad(case, sim_raw, tmp_path)
    out, reports = tmp_path / "out", tmp_path / "reports"
    with pytest.raises(ValueError) as info:
        _run_preprocess(preprocess_main, sim_raw, raw, out, reports, params)
    msg = str(info.value).strip()
    assert len(msg.splitlines()) == 1, msg
    assert str(named) in msg, msg
    for word in words:
        assert re.search(rf"\b{re.escape(word)}\b", msg), msg
    assert _files_under(out, reports) == []


@pytest.mark.parametrize("case", ["missing_column", "no_truth", "inf_state", "train_fraction"])
def test_bad_input_cli_exit_code(case: str, sim_raw: Sim, tmp_path: Path) -> None:
    raw, params, named, words = _make_bad(case, sim_raw, tmp_path)
    out, reports = tmp_path / "out", tmp_path / "reports"
    env = {k: v for k, v in os.environ.items() if not k.startswith("DVC_")}
    env["MLFLOW_TRACKING_URI"] = sim_raw.db_uri
    res = warm.run(  # the real script, started warm (tests/warm.py)
        [STAGES / "preprocess.py", "--params", params, "--raw-dir", raw, "--out-dir", out,
         "--reports-dir", reports], cwd=tmp_path, env=env, timeout=120)
    assert res.returncode != 0
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, res.stderr
    assert str(named) in errors[0] and all(w in errors[0] for w in words), errors[0]
    assert "Traceback" not in res.stderr
    assert _files_under(out, reports) == []
