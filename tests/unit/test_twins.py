"""Turbulence twins (uam_pinn.sim.twins): re-flights that share a run's past exactly and draw
a new future of the turbulence and gusts; and the oracle's error with its finite-K factor.

Checked against: the data set's own simulation of the same runs (bitwise), a calm run whose
twins must equal it (nothing unknown is left, so the oracle's error is exactly zero), the
noise and gust arrays themselves, and Gaussian draws for the sqrt(K/(K+1)) factor.
Cost: two short vectorised chunks (2 s runs), a few seconds.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import REPO_ROOT as ROOT

from uam_pinn.data.schema import TRUE_STATES
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.sim_config import dataset_config
from uam_pinn.sim.dataset import TRAIN_STREAM, RunSpec, run_inputs, simulate_specs
from uam_pinn.sim.simulate import integrate_chunk, prepare_chunk
from uam_pinn.sim.twins import fly_twins, oracle_error, twin_environment
from uam_pinn.sim.vehicle import LiftCruiseVehicle

DT = 0.005
SEED = 7
CUT = 120  # window sample of the cut (0.6 s)
HORIZONS = (0.1, 0.5, 1.0)


def _config(**changes):
    cfg = dataset_config(load_params(ROOT / "params.yaml").simulate)
    return dataclasses.replace(cfg, run_duration_s=2.4, segment_duration_s=1.6,
                               takeoff_landing_fraction=0.0, **changes)


def _specs(turbulence: str) -> list[RunSpec]:
    return [RunSpec(i, regime, "sinusoid", turbulence, TRAIN_STREAM)
            for i, regime in enumerate(("hover", "cruise", "transition"))]


@pytest.fixture(scope="module")
def severe() -> dict:
    cfg = _config()
    specs = _specs("severe")
    table, diverged, _ = simulate_specs(specs, cfg, SEED, DT)
    assert not diverged
    flights = fly_twins(specs, cfg, SEED, DT, [CUT], HORIZONS, 3)
    return {"cfg": cfg, "specs": specs, "table": table.to_pandas(), "flights": flights}


def test_the_original_is_the_data_sets_run_bit_for_bit(severe: dict) -> None:
    df, flights = severe["table"], severe["flights"]
    for i, spec in enumerate(severe["specs"]):
        rec = df.loc[df["segment_id"] == spec.index, list(TRUE_STATES)].to_numpy()
        assert np.array_equal(flights.original[i], rec), spec


def test_twins_share_the_state_at_the_cut_and_differ_after_it(severe: dict) -> None:
    f = severe["flights"]
    assert f.twins.shape == (3, 1, 3, len(HORIZONS), 12)
    assert np.array_equal(f.at_cut[:, 0], np.broadcast_to(f.original[:, None, CUT], (3, 3, 12)))
    steps = np.rint(np.asarray(HORIZONS) / DT).astype(int)
    truth = f.original[:, CUT + steps]  # (3, H, 12)
    gap = np.linalg.norm(f.twins[:, 0, :, :, 0:3] - truth[:, None, :, 0:3], axis=-1)
    assert np.all(gap > 0), gap  # severe turbulence: every twin's future is its own
    between = np.linalg.norm(f.twins[:, 0, 0, :, 0:3] - f.twins[:, 0, 1, :, 0:3], axis=-1)
    assert np.all(between > 0)
    assert np.all(gap[..., -1] > gap[..., 0])  # the twins drift apart with time
    assert not f.twin_diverged.any()


def test_the_twins_first_differ_two_steps_after_the_cut(severe: dict) -> None:
    """The noise of the cut's step moves the Dryden state of the next step, whose turbulence
    moves the vehicle one step later: re-flown whole, a twin equals the original through
    sample cut + 1 and differs from cut + 2 on."""
    cfg, spec = severe["cfg"], severe["specs"][1]
    plan, env = run_inputs(spec, cfg, SEED, DT)
    k0 = int(round(plan.window_start_s / DT))
    tw = twin_environment(env, k0 + CUT, DT, np.random.default_rng(9), cfg, TRAIN_STREAM)
    vehicle = LiftCruiseVehicle()
    window = int(round(cfg.segment_duration_s / DT)) + 1
    res = integrate_chunk(vehicle, prepare_chunk(vehicle, [plan, plan], [env, tw], DT),
                          DT, int(round(cfg.run_duration_s / DT)), window)
    same = np.all(res.samples[0, :, :12] == res.samples[1, :, :12], axis=1)
    assert same[:CUT + 2].all()
    assert int(np.argmin(same)) == CUT + 2


def test_calm_twins_without_gusts_equal_the_original() -> None:
    """No turbulence and no gust: nothing unknown is left after the cut, so every twin flies
    the original's future and the oracle's error is exactly zero."""
    cfg = _config(wind=dataclasses.replace(_config().wind, gusts_max=0))
    specs = _specs("none")
    f = fly_twins(specs, cfg, SEED, DT, [CUT], HORIZONS, 2)
    steps = np.rint(np.asarray(HORIZONS) / DT).astype(int)
    truth = f.original[:, CUT + steps]
    assert np.array_equal(f.twins[:, 0], np.broadcast_to(truth[:, None], f.twins[:, 0].shape))
    assert np.all(oracle_error(truth[..., 0:3], f.twins[:, 0, ..., 0:3]) == 0.0)


def test_twin_environment_keeps_the_past_and_redraws_the_future() -> None:
    cfg = _config()
    spec = RunSpec(0, "cruise", "bezier", "moderate", TRAIN_STREAM)
    _, env = run_inputs(spec, cfg, SEED, DT)
    cut = 200
    t_cut = cut * DT
    env = dataclasses.replace(env, gust_start=np.array([0.3, 1.5]),
                              gust_duration=np.array([1.0, 0.5]),
                              gust_amplitude=np.array([[1.0, 2.0, 0.0], [0.0, 0.0, 3.0]]))
    tw = twin_environment(env, cut, DT, np.random.default_rng(1), cfg, TRAIN_STREAM)
    assert np.array_equal(tw.turbulence_noise[:cut], env.turbulence_noise[:cut])
    assert not np.any(tw.turbulence_noise[cut:] == env.turbulence_noise[cut:])
    assert tw.turbulence_noise.dtype == env.turbulence_noise.dtype
    # the gust begun before the cut is kept; the one after it is replaced by fresh draws
    assert tw.gust_start[0] == 0.3 and np.array_equal(tw.gust_amplitude[0], [1.0, 2.0, 0.0])
    assert 1.5 not in tw.gust_start
    assert np.all(tw.gust_start[1:] >= t_cut)
    assert np.array_equal(tw.turbulence_init, env.turbulence_init)
    assert np.array_equal(tw.wind_ned, env.wind_ned) and tw.w20_fps == env.w20_fps
    with pytest.raises(ValueError, match="cut_step"):
        twin_environment(env, 0, DT, np.random.default_rng(1), cfg, TRAIN_STREAM)


def test_bad_cuts_and_twin_counts_are_refused() -> None:
    cfg, specs = _config(), _specs("light")[:1]
    window = int(round(cfg.segment_duration_s / DT)) + 1
    with pytest.raises(ValueError, match="cut_samples"):
        fly_twins(specs, cfg, SEED, DT, [window], HORIZONS, 2)
    with pytest.raises(ValueError, match="n_twins"):
        fly_twins(specs, cfg, SEED, DT, [CUT], HORIZONS, 0)


@pytest.mark.parametrize("k", [2, 6])
def test_oracle_error_factor_removes_the_twins_sampling_noise(k: int) -> None:
    """Original and K twins drawn iid around a conditional mean mu (sigma 2 ft per axis): the
    scaled error's mean square is the oracle's, E|original - mu|^2 = 3 sigma^2 (1 %)."""
    rng = np.random.default_rng(3)
    n, sigma = 200_000, 2.0
    mu = rng.normal(size=(n, 1, 3)) * 50.0
    original = mu + sigma * rng.standard_normal((n, 1, 3))
    twins = mu[:, None] + sigma * rng.standard_normal((n, k, 1, 3))
    err = oracle_error(original, twins)
    assert err.shape == (n, 1)
    assert np.mean(err ** 2) == pytest.approx(3 * sigma ** 2, rel=0.01)
    raw = np.linalg.norm(original - twins.mean(axis=1), axis=-1)
    assert np.mean(raw ** 2) == pytest.approx(3 * sigma ** 2 * (1 + 1 / k), rel=0.01)
