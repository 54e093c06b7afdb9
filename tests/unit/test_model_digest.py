"""Model files carry a digest of their tensors, checked on load (issue 20).

A shard whose tensor bytes changed (one flipped byte), a shard written without the digest (old
files) and a shard holding NaN/inf weights are refused with one line naming the file; the
``uam-pinn predict`` CLI shows that line after ``error:`` and writes nothing.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from uam_pinn.data.schema import STATES
from uam_pinn.models import store
from uam_pinn.models.config import ModelConfig, build_predictor
from uam_pinn.models.loading import load_predictor
from uam_pinn.models.pinn import Normalisation
from uam_pinn.serving import cli

SHARDS = [[0, 1], [2, 3]]


def _norm() -> Normalisation:
    ones = torch.ones(len(STATES))
    return Normalisation(torch.zeros(len(STATES)), ones, ones, ones)


def _save(directory: Path, poison: float | None = None) -> Path:
    """An untrained 4-member ensemble in two shards, saved through the real writers; with
    ``poison`` one weight of shard 1 is set to it before saving."""
    directory.mkdir(parents=True, exist_ok=True)
    model = ModelConfig(hidden=(8, 8))
    norm = _norm()
    for k, ids in enumerate(SHARDS):
        predictor = build_predictor(ids, model, norm, seed=5)
        if poison is not None and k == 1:
            with torch.no_grad():
                next(iter(predictor.head.body.parameters())).view(-1)[3] = poison
        store.save_shard(directory, k, predictor)
    store.save_config(directory, model, norm, 4, SHARDS, 5, "0" * 64, {})
    return directory


def _flip_one_tensor_byte(path: Path) -> None:
    """Flip the lowest bit of the last byte of the tensor data (after the JSON header), so the
    file still parses but one weight changed."""
    raw = bytearray(path.read_bytes())
    (header_len,) = struct.unpack("<Q", raw[:8])
    assert len(raw) > 8 + header_len
    raw[-1] ^= 0x01
    path.write_bytes(bytes(raw))


def test_intact_files_load(tmp_path: Path) -> None:
    model = load_predictor(_save(tmp_path / "m"))
    pred = model.predict(np.zeros((2, len(STATES))))
    assert np.isfinite(pred.mean).all()


def test_flipped_byte_in_tensor_data_is_refused_naming_the_file(tmp_path: Path) -> None:
    directory = _save(tmp_path / "m")
    bad = store.shard_file(directory, 1)
    before = {k: v.clone() for k, v in load_file(str(bad)).items()}
    _flip_one_tensor_byte(bad)
    after = load_file(str(bad))
    # the damage is real and silent for safetensors itself: the file still reads
    assert any(not torch.equal(before[k], after[k]) for k in before)
    with pytest.raises(ValueError) as info:
        load_predictor(directory)
    msg = str(info.value)
    assert len(msg.splitlines()) == 1
    assert str(bad) in msg and "digest" in msg


@pytest.mark.parametrize("poison", [float("nan"), float("inf")], ids=["nan", "inf"])
def test_non_finite_weight_is_refused_naming_the_file(tmp_path: Path, poison: float) -> None:
    directory = _save(tmp_path / "m", poison=poison)
    bad = store.shard_file(directory, 1)
    with pytest.raises(ValueError) as info:
        load_predictor(directory)
    msg = str(info.value)
    assert len(msg.splitlines()) == 1
    assert str(bad) in msg and "finite" in msg
    assert "shard_000" not in msg


def test_old_shard_without_digest_is_refused_saying_retrain(tmp_path: Path) -> None:
    """Files written before the digest existed (member ids only in the metadata)."""
    directory = _save(tmp_path / "m")
    old = store.shard_file(directory, 0)
    save_file(load_file(str(old)), str(old), metadata={"member_ids": json.dumps(SHARDS[0])})
    with pytest.raises(ValueError) as info:
        load_predictor(directory)
    msg = str(info.value)
    assert len(msg.splitlines()) == 1
    assert str(old) in msg and "retrain" in msg


def test_cli_refuses_a_corrupt_model_with_one_line_and_writes_nothing(tmp_path: Path,
                                                                      capsys) -> None:
    directory = _save(tmp_path / "m")
    _flip_one_tensor_byte(store.shard_file(directory, 0))
    states = tmp_path / "in.parquet"
    pd.DataFrame(np.zeros((3, len(STATES))), columns=list(STATES)).to_parquet(states)
    listing = sorted(p.name for p in tmp_path.iterdir())
    out = tmp_path / "out.parquet"
    rc = cli.main(["predict", "--model", str(directory), "--input", str(states),
                   "--output", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("error: ") and "shard_000" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == listing


def test_same_tensors_and_metadata_give_the_same_bytes(tmp_path: Path) -> None:
    """The library alone writes the metadata keys in a random order per call (safetensors
    issue #584: two shard files of one training run differed), so the project's writer must
    give one byte string for one content, whatever the dict order, and stay readable."""
    tensors = {"b": torch.arange(6, dtype=torch.float32).reshape(2, 3),
               "a": torch.ones(4, dtype=torch.float64)}
    meta = {f"key_{i}": str(i) for i in range(8)}
    digests = set()
    for i in range(12):
        order = sorted(meta) if i % 2 else sorted(meta, reverse=True)
        path = store.save_tensors(tmp_path / f"f{i}.safetensors", tensors,
                                  {k: meta[k] for k in order})
        digests.add(store.sha256_file(path))
    assert len(digests) == 1
    back = load_file(str(path))
    assert set(back) == {"a", "b"} and all(torch.equal(back[k], tensors[k]) for k in tensors)
    with safe_open(str(path), framework="pt") as handle:
        assert handle.metadata() == meta
    size = struct.unpack("<Q", path.read_bytes()[:8])[0]
    assert size % 8 == 0
    header = json.loads(path.read_bytes()[8:8 + size])
    assert list(header["__metadata__"]) == sorted(meta)


def test_two_saves_of_one_ensemble_are_byte_identical(tmp_path: Path) -> None:
    """The shard writer (member ids and digest in the metadata) is deterministic."""
    one, two = _save(tmp_path / "one"), _save(tmp_path / "two")
    for shard in range(len(SHARDS)):
        assert store.sha256_file(store.shard_file(one, shard)) == \
            store.sha256_file(store.shard_file(two, shard))
