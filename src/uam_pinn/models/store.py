"""Ensemble files: one safetensors file per shard plus a JSON config; no pickled code.

``config.json`` holds everything needed to rebuild the predictor from the files alone:
architecture, output parameterisation, horizon, members and shards, the seeds, the
normalisation statistics and the sha256 of the ``scaler.json`` it was trained with.

Each shard's safetensors metadata holds ``tensors_sha256``, a digest of its tensors (names,
dtypes, shapes and bytes; :func:`tensor_digest`). Loading recomputes it and refuses a shard
whose tensors changed (a flipped byte), a shard without one (written before the digest
existed: retrain) and a shard holding NaN/inf weights, each with one line naming the file.

Files are written by :func:`save_tensors`, whose bytes depend on the tensors and metadata
only (the library alone writes the metadata keys in a random order).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save

from uam_pinn.io import atomic_path, write_json
from uam_pinn.models.config import ModelConfig, build_predictor
from uam_pinn.models.pinn import Normalisation, StatePredictor

CONFIG = "config.json"
#: safetensors metadata key of a shard's :func:`tensor_digest`.
DIGEST_KEY = "tensors_sha256"


def sha256_file(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def shard_file(directory: Path, shard: int) -> Path:
    return Path(directory) / f"shard_{shard:03d}.safetensors"


def tensor_digest(tensors: dict[str, torch.Tensor]) -> str:
    """sha256 over each tensor's name, dtype, shape and raw bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def save_shard(directory: Path, shard: int, predictor: StatePredictor) -> Path:
    """Write one shard's weights atomically (member ids in the safetensors metadata)."""
    tensors = {k: v.detach().cpu().contiguous() for k, v in predictor.head.body.state_dict().items()}
    meta = {"member_ids": json.dumps(list(predictor.head.body.member_ids)),
            DIGEST_KEY: tensor_digest(tensors)}
    return save_tensors(shard_file(directory, shard), tensors, meta)


def save_config(directory: Path, model: ModelConfig, norm: Normalisation, members: int,
                shards: list[list[int]], seed: int, scaler_sha256: str, extra: dict) -> None:
    write_json(Path(directory) / CONFIG, {
        "format": "uam-pinn ensemble v1",
        "model": asdict(model),
        "members": members,
        "shards": shards,
        "seed": seed,
        "member_seeds": [seed + i for i in range(members)],
        "normalisation": {k: getattr(norm, k).tolist() for k in
                          ("centre", "half_range", "delta_std", "deriv_std")},
        "scaler_sha256": scaler_sha256,
        **extra,
    })


def save_tensors(dest: str | Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str]
                 ) -> Path:
    """Write a safetensors file atomically, its header in a canonical order.

    ``safetensors`` keeps the header's ``__metadata__`` in a hash map and writes its keys in a
    random order per call (safetensors issue #584), so the same weights gave different bytes
    and DVC saw a changed model. The header (8-byte little-endian length, JSON, space padding
    to a multiple of 8; the data offsets count from the end of the header) is rewritten with
    the metadata keys sorted; the tensor bytes are the library's.
    """
    raw = save(tensors, metadata=metadata)
    n = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8:8 + n])
    header["__metadata__"] = dict(sorted(header.get("__metadata__", {}).items()))
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    with atomic_path(dest, suffix=".safetensors") as tmp:
        tmp.write_bytes(len(text).to_bytes(8, "little") + text + raw[8 + n:])
    return Path(dest)


def check_tensors(path: Path, tensors: dict[str, torch.Tensor], stored: str | None) -> None:
    """Refuse a shard whose tensors do not hash to the digest stored with them, that has no
    digest, or that holds a NaN/inf weight (one-line ValueError naming the file)."""
    if stored is None:
        raise ValueError(f"{path}: no {DIGEST_KEY} in the shard's metadata (written before "
                         "model files carried a digest); retrain the model (dvc repro "
                         "train_pinn train_baselines)")
    if tensor_digest(tensors) != stored:
        raise ValueError(f"{path}: tensor data do not match the digest stored with them "
                         f"({DIGEST_KEY} {stored[:12]}...); the file is corrupt: restore it "
                         "(dvc checkout) or retrain")
    for k in sorted(tensors):
        n_bad = int((~torch.isfinite(tensors[k])).sum())
        if n_bad:
            raise ValueError(f"{path}: tensor {k} holds {n_bad} NaN/inf weight(s); every "
                             "weight must be finite (retrain, e.g. with a smaller train.lr)")


def load_ensemble(directory: str | Path) -> tuple[StatePredictor, dict]:
    """Rebuild the whole ensemble (all shards, members in id order) from its files.

    Raises:
        ValueError: missing/corrupt files, or shard files that do not match the config.
    """
    directory = Path(directory)
    try:
        config = json.loads((directory / CONFIG).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{directory / CONFIG}: ensemble config not found") from None
    except UnicodeDecodeError:
        raise ValueError(f"{directory / CONFIG}: not valid JSON (not UTF-8 text)") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{directory / CONFIG}: not valid JSON ({err.msg})") from None
    try:
        model = ModelConfig(**{**config["model"], "hidden": tuple(config["model"]["hidden"])})
        stats = [torch.tensor(config["normalisation"][k])
                 for k in ("centre", "half_range", "delta_std", "deriv_std")]
        if any(tuple(v.shape) != (12,) for v in stats):
            raise ValueError("normalisation: each statistic must hold 12 numbers")
        norm = Normalisation(*stats)
        members = list(range(config["members"]))
        shards = [list(ids) for ids in config["shards"]]
        predictor = build_predictor(members, model, norm, config["seed"])
    except KeyError as err:
        raise ValueError(f"{directory / CONFIG}: missing key {err}; not a complete "
                         "'uam-pinn ensemble v1' config (retrain or restore the folder)") from None
    except (TypeError, ValueError, AttributeError, RuntimeError) as err:
        msg = (str(err).splitlines() or [type(err).__name__])[0][:160]
        raise ValueError(f"{directory / CONFIG}: invalid ensemble config ({msg})") from None
    body = predictor.head.body
    merged = {k: torch.empty_like(v) for k, v in body.state_dict().items()}
    seen: list[int] = []
    for shard, ids in enumerate(shards):
        path = shard_file(directory, shard)
        try:
            tensors = load_file(str(path))
            with safe_open(str(path), framework="pt") as handle:
                meta = handle.metadata() or {}
            stored_ids = json.loads(meta.get("member_ids", "null"))
        except (FileNotFoundError, SafetensorError, OSError, json.JSONDecodeError) as err:
            raise ValueError(f"{path}: cannot read shard ({err})") from None
        if stored_ids != list(ids):
            raise ValueError(f"{path}: holds members {stored_ids}, config.json expects {list(ids)}")
        if set(tensors) != set(merged):
            raise ValueError(f"{path}: tensors {sorted(tensors)} do not match the config's "
                             f"architecture {sorted(merged)}")
        for k, v in tensors.items():
            want = (len(ids), *merged[k].shape[1:])
            if tuple(v.shape) != want:
                raise ValueError(f"{path}: tensor {k} {tuple(v.shape)} does not match the "
                                 f"config's architecture {want} (model.hidden "
                                 f"{list(model.hidden)}, {len(ids)} members)")
            merged[k][ids] = v
        check_tensors(path, tensors, meta.get(DIGEST_KEY))
        seen += ids
    if sorted(seen) != members:
        raise ValueError(f"{directory}: shards cover members {sorted(seen)}, expected 0..{len(members) - 1}")
    body.load_state_dict(merged)
    predictor.eval()
    return predictor, config
