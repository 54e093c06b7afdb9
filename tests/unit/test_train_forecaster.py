"""Training the forecaster on small synthetic segments: sequences in the origin's frame, the
multi-step loss decreasing, the trained model following straight lines, early stopping."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import torch

from uam_pinn.data.schema import STATES, TRUE_STATES
from uam_pinn.models.forecaster import FeatureConfig
from uam_pinn.training import forecaster as tf
from uam_pinn.training.forecaster import (
    ForecasterTrainConfig,
    build_sequences,
    train_forecaster,
)

DT = 0.005
SIGMA = np.repeat([0.1, 0.05, 0.002, 0.001], 3)


def segments(n: int, seconds: float = 4.0, seed: int = 0, turn: bool = True) -> pd.DataFrame:
    """Constant-speed level-ish flights (turning at a constant rate or straight), measured =
    truth + sensor-scale noise, at random places and headings."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(seconds / DT) + 1) * DT
    frames = []
    for k in range(n):
        v = rng.uniform(40, 100)
        om = rng.uniform(-0.1, 0.1) if turn else 0.0
        psi0, (x0, y0) = rng.uniform(-3, 3), rng.uniform(-5000, 5000, 2)
        psi = psi0 + om * t
        if turn:
            x = x0 + v / om * (np.sin(psi) - np.sin(psi0))
            y = y0 - v / om * (np.cos(psi) - np.cos(psi0))
        else:
            x, y = x0 + v * math.cos(psi0) * t, y0 + v * math.sin(psi0) * t
        true = np.stack([x, y, -300 + 0 * t, v + 0 * t, 0 * t, 0 * t, 0 * t, 0 * t,
                         om + 0 * t, 0 * t, 0 * t, psi], 1)
        meas = true + rng.standard_normal(true.shape) * SIGMA
        df = pd.DataFrame(meas, columns=list(STATES))
        df[list(TRUE_STATES)] = true
        df.insert(0, "t", t)
        df.insert(0, "segment_id", k)
        frames.append(df)
    return pd.concat(frames, ignore_index=True)


SMALL = {"members": 2, "hidden": (32, 32), "batch_size": 64, "lr": 3e-3, "unroll": 3, "threads": 1}


def test_sequences_in_origin_frame() -> None:
    df = segments(2, seconds=3.0, turn=False)
    seq = build_sequences(df, FeatureConfig(), unroll=4, origins_stride_s=0.5)
    # origins from 1 s (200 samples) while 4 steps of 20 samples remain: 200, 300, ..., 500
    assert len(seq) == 2 * 4
    # the latest buffered state sits at the origin with heading 0 (up to float32)
    assert torch.abs(seq.buffer[:, -1, [0, 1, 2, 11]]).max() < 1e-6
    # straight flight at speed u: the truth k steps ahead is k * 0.1 s * u straight ahead (the
    # measured origin's noise: ~0.1 ft, its heading noise: 1e-3 rad over <= 40 ft)
    u = seq.truth[:, 0, 3]
    for k in range(4):
        np.testing.assert_allclose(seq.truth[:, k, 0], (k + 1) * 0.1 * u, atol=0.6)
        np.testing.assert_allclose(seq.truth[:, k, 1], 0.0, atol=0.6)
    with pytest.raises(ValueError, match="no segment"):
        build_sequences(segments(1, seconds=1.2), FeatureConfig(), 5, 0.2)
    with pytest.raises(ValueError, match="lack columns"):
        build_sequences(df.drop(columns=["x_true"]), FeatureConfig(), 5, 0.2)


def test_multi_step_loss_decreases() -> None:
    train, val = segments(6, seed=1), segments(2, seed=2)
    config = ForecasterTrainConfig(epochs=4, patience=10, **SMALL)
    seen: list[dict] = []
    model, info = train_forecaster(train, val, config, on_epoch=seen.append)
    hist = info["history"]
    assert len(hist) == 4 and seen == hist
    assert hist[-1]["train_nll"] < hist[0]["train_nll"] - 0.5
    assert hist[-1]["val_nll"] < hist[0]["val_nll"]
    # the loss covers every unrolled step
    assert {f"val_nll_step_{k}" for k in (1, 2, 3)} <= set(hist[0])
    assert info["n_train_sequences"] > 0 and info["sequences_per_s"] > 0
    assert model.info["training"]["best_epoch"] == info["best_epoch"]


def test_trained_on_straight_lines_forecasts_straight_lines() -> None:
    train, val = segments(12, seed=3, turn=False), segments(3, seed=4, turn=False)
    config = ForecasterTrainConfig(epochs=30, patience=30, noise_injection=False, **SMALL)
    model, _ = train_forecaster(train, val, config)
    untrained, _ = train_forecaster(train, val, ForecasterTrainConfig(
        epochs=1, noise_injection=False, **{**SMALL, "lr": 1e-9}))
    test = segments(4, seconds=2.0, seed=5, turn=False)
    hist = np.stack([g[list(STATES)].to_numpy()[:201] for _, g in test.groupby("segment_id")])
    truth = np.stack([g[list(TRUE_STATES)].to_numpy() for _, g in test.groupby("segment_id")])
    target = truth[:, [300, 400], 0:3]  # truth 0.5 s and 1 s after the origin (sample 200)
    err = np.linalg.norm(model.forecast(hist, [0.5, 1.0], seed=0).mean[..., 0:3] - target, axis=-1)
    err0 = np.linalg.norm(untrained.forecast(hist, [0.5, 1.0], seed=0).mean[..., 0:3] - target,
                          axis=-1)
    flown = truth[:, 0, 3] * 1.0  # ft in 1 s (40-100 ft/s)
    # a 2-member, 32-wide net fitted for ~1 s: within 5 % of the distance flown at 1 s (about
    # 1-3 ft measured), and far better than the same net untrained
    assert (err[:, 1] < 0.05 * flown).all(), (err, flown)
    assert np.median(err[:, 1]) < 0.2 * np.median(err0[:, 1]), (err, err0)


def test_early_stopping_keeps_best_epoch() -> None:
    train, val = segments(3, seed=6), segments(1, seed=7)
    config = ForecasterTrainConfig(epochs=6, patience=1, **{**SMALL, "lr": 0.3})
    _, info = train_forecaster(train, val, config)
    best = min(r["val_nll"] for r in info["history"])
    assert info["best_val_nll"] == pytest.approx(best)
    assert info["epochs_run"] <= 6


def test_noise_injection_sigma_order_and_config_checks() -> None:
    sig = tf.NoiseInjection().sigma()
    np.testing.assert_array_equal(sig[[0, 3, 6, 9]], [0.1, 0.05, 0.002, 0.001])
    assert sig.shape == (12,)
    with pytest.raises(ValueError, match="unroll"):
        ForecasterTrainConfig(unroll=0)
    with pytest.raises(ValueError, match="lr"):
        ForecasterTrainConfig(lr=0.0)


def test_cosine_schedule_anneals_the_learning_rate_to_zero_and_constant_keeps_it() -> None:
    train, val = segments(2, seconds=3.0, seed=8), segments(1, seconds=3.0, seed=9)
    lr, epochs = 2e-3, 3
    n_batches = math.ceil(len(build_sequences(train, FeatureConfig(), SMALL["unroll"], 0.2))
                          / SMALL["batch_size"])
    # patience above epochs: every epoch runs, so the schedule's whole course is seen
    common = {**SMALL, "lr": lr, "epochs": epochs, "patience": epochs + 1}
    _, cos = train_forecaster(train, val, ForecasterTrainConfig(lr_schedule="cosine", **common))
    _, const = train_forecaster(train, val, ForecasterTrainConfig(**common))
    lrs = [r["lr"] for r in cos["history"]]
    # CosineAnnealingLR over epochs x batches, stepped per batch: after epoch e
    # lr * (1 + cos(pi * e / epochs)) / 2, 0 after the last.
    expected = [lr * (1 + math.cos(math.pi * e * n_batches / (epochs * n_batches))) / 2
                for e in range(1, epochs + 1)]
    np.testing.assert_allclose(lrs, expected, atol=1e-12)
    assert lrs[-1] == pytest.approx(0.0, abs=1e-12) and lrs[0] < lr
    assert [r["lr"] for r in const["history"]] == [lr] * epochs


def test_lr_schedule_must_be_a_known_option() -> None:
    assert ForecasterTrainConfig(lr_schedule="cosine").lr_schedule.value == "cosine"
    with pytest.raises(ValueError, match="lr_schedule = 'linear': allowed constant, cosine"):
        ForecasterTrainConfig(lr_schedule="linear")
