"""``train_ensemble(..., on_epoch=...)``: every shard's per-epoch losses reach the caller while
the ensemble trains (in this process and from a process pool), also when shards resume from
checkpoints, and the model files and histories are the same bytes as without it."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from test_pinn import scaler_of, segments_frame  # tests/unit is on sys.path (pyproject)

from uam_pinn.models import store
from uam_pinn.pipeline import train_config
from uam_pinn.pipeline.params import parse_params
from uam_pinn.training import ensemble as fit
from uam_pinn.training.loop import LOSS_NAMES

EPOCHS, SHARDS, MEMBERS = 4, 2, 4


@pytest.fixture(scope="module")
def processed(tmp_path_factory) -> Path:
    data = tmp_path_factory.mktemp("processed")
    df = segments_frame(6, 41, seed=41)
    df.to_parquet(data / "train.parquet")
    (data / "scaler.json").write_text(json.dumps(scaler_of(df)))
    return data


def tiny_spec(workers: int) -> fit.EnsembleSpec:
    return train_config.pinn_spec(parse_params({
        "model": {"hidden": [8, 8]},
        "ensemble": {"members": MEMBERS, "shards": SHARDS, "workers": workers},
        "train": {"epochs": EPOCHS, "batch_size": 32, "stride": 4, "n_segments": 6,
                  "device": "cpu", "threads": 1}}))


class Recorder:
    """An ``on_epoch`` that notes each call, when it came, and whether the shard's file was
    already written then (it is written only once the shard has finished training)."""

    def __init__(self, out: Path, fail_at: tuple[int, int] | None = None) -> None:
        self.out, self.fail_at = out, fail_at
        self.calls: list[tuple[int, int, dict[str, float], float, bool]] = []
        self.busy = threading.Lock()

    def __call__(self, shard: int, epoch: int, losses: dict[str, float]) -> None:
        assert self.busy.acquire(blocking=False), "on_epoch called concurrently"
        try:
            done = store.shard_file(self.out, shard).exists()
            self.calls.append((shard, epoch, dict(losses), time.monotonic(), done))
            if (shard, epoch) == self.fail_at:
                raise RuntimeError(f"tracking down at shard {shard} epoch {epoch}")
        finally:
            self.busy.release()

    def by_key(self) -> dict[tuple[int, int], dict[str, float]]:
        keys = [(s, e) for s, e, *_ in self.calls]
        assert len(keys) == len(set(keys)), f"a (shard, epoch) reported twice: {keys}"
        return {(s, e): losses for s, e, losses, *_ in self.calls}


def files(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


def expected(history: np.ndarray, spec: fit.EnsembleSpec) -> dict[tuple[int, int], dict]:
    """What on_epoch must have said: each shard's member means of each history row."""
    out = {}
    for k, members in enumerate(spec.shard_members()):
        for e in range(EPOCHS + 1):
            out[(k, e)] = {name: float(history[e, members, i].mean())
                           for i, name in enumerate(LOSS_NAMES)}
    return out


@pytest.fixture(scope="module")
def reference(processed: Path, tmp_path_factory) -> tuple[dict[str, bytes], np.ndarray]:
    """The ensemble trained without on_epoch (one process; every executor gives the same
    bytes for the same seeds and thread count)."""
    root = tmp_path_factory.mktemp("reference")
    info = fit.train_ensemble(tiny_spec(1), processed, root / "out", root / "ckpt")
    return files(root / "out"), info["history"]


@pytest.mark.parametrize("workers", [1, 2])
def test_on_epoch_reports_every_shard_epoch_live_and_changes_no_bytes(
        processed: Path, tmp_path: Path, reference, workers: int) -> None:
    ref_files, ref_history = reference
    spec = tiny_spec(workers)
    out = tmp_path / "out"
    rec = Recorder(out)
    info = fit.train_ensemble(spec, processed, out, tmp_path / "ckpt", on_epoch=rec)
    returned = time.monotonic()
    got = rec.by_key()  # read at once: nothing may arrive after train_ensemble returns
    assert set(got) == {(k, e) for k in range(SHARDS) for e in range(EPOCHS + 1)}
    assert all(t < returned for *_, t, _ in rec.calls)
    for losses in got.values():
        assert list(losses) == list(LOSS_NAMES)
        assert all(math.isfinite(v) for v in losses.values()), losses
    assert got == expected(ref_history, spec)
    for k in range(SHARDS):  # each shard's epochs in order, reported while it trained
        mine = [(e, done) for s, e, _, _, done in rec.calls if s == k]
        assert [e for e, _ in mine] == list(range(EPOCHS + 1))
        # in-process: every epoch before the shard's file; from the pool (a queue and a
        # thread in between): at least epoch 0, EPOCHS epochs of training before the file
        live = range(EPOCHS) if workers == 1 else [0]
        assert not any(done for e, done in mine if e in live), mine
    if workers == 1:  # in-process shards run one after another, reporting as they go
        assert [s for s, *_ in rec.calls] == [0] * (EPOCHS + 1) + [1] * (EPOCHS + 1)
    time.sleep(0.2)
    assert len(rec.calls) == SHARDS * (EPOCHS + 1)  # and nothing came later
    assert files(out) == ref_files
    assert np.array_equal(info["history"], ref_history)


@pytest.mark.parametrize("workers", [1, 2])
def test_resumed_shards_replay_their_checkpointed_epochs(
        processed: Path, tmp_path: Path, reference, workers: int) -> None:
    """A run stopped by on_epoch raising (at shard 0, epoch 2) resumes from its checkpoints:
    the rerun reports every (shard, epoch) once, with the values of an uninterrupted run."""
    ref_files, ref_history = reference
    spec = tiny_spec(workers)
    out, ckpt = tmp_path / "out", tmp_path / "ckpt"
    failing = Recorder(out, fail_at=(0, 2))
    with pytest.raises(RuntimeError, match="tracking down at shard 0 epoch 2"):
        fit.train_ensemble(spec, processed, out, ckpt, on_epoch=failing)
    if workers == 1:  # raised in the shard itself: it stopped after epoch 2's checkpoint
        assert [(s, e) for s, e, *_ in failing.calls] == [(0, e) for e in range(3)]
    else:  # raised in the driver's thread: no further calls, the pool finished its shards
        assert (0, 2) in failing.by_key() and len(failing.calls) <= SHARDS * (EPOCHS + 1)
    for attempt in range(2):  # resume (in-process: from epoch 2), then all finished
        again = tmp_path / f"out{attempt}"
        rec = Recorder(again)
        info = fit.train_ensemble(spec, processed, again, ckpt, on_epoch=rec)
        assert rec.by_key() == expected(ref_history, spec)
        assert files(again) == ref_files
        assert np.array_equal(info["history"], ref_history)
