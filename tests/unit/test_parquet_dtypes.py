"""Parquet inputs whose columns hold the wrong type are refused naming the file and the column
(issue 20): a state written as text, a state written as booleans, a label written as numbers;
through every reader of the pipeline's files (the shared opener, evaluation's split reader, the
training loader) and the ``uam-pinn predict`` input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uam_pinn.data.schema import SEGMENT_COLUMNS, STATES
from uam_pinn.data.validate import DataError, open_segments
from uam_pinn.evaluation.suite import read_split
from uam_pinn.serving import cli

TEXT = {"regime": "hover", "turbulence": "none", "reference": "ramp"}


def segment_frame(n: int = 6) -> pd.DataFrame:
    """A valid-typed segment table (values need not be physical for a type check)."""
    rng = np.random.default_rng(0)
    cols = {}
    for c in SEGMENT_COLUMNS:
        if c in TEXT:
            cols[c] = [TEXT[c]] * n
        elif c == "segment_id":
            cols[c] = np.repeat([0, 1], n // 2).astype(np.int64)
        elif c == "injected_glitch":
            cols[c] = np.zeros(n, dtype=bool)
        elif c == "glitch_state":
            cols[c] = np.full(n, -1, dtype=np.int8)
        else:
            cols[c] = rng.normal(size=n)
    return pd.DataFrame(cols)


def _write(frame: pd.DataFrame, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    frame.to_parquet(path, index=False)
    return path


BAD = {
    "state_as_text": ("theta", lambda s: s.map(lambda v: f"{v:.3f}")),
    "state_as_bool": ("x", lambda s: s > 0),
    "force_as_text": ("X", lambda s: s.astype(str)),
    "label_as_number": ("regime", lambda s: pd.Series(np.arange(len(s)), dtype=np.int64)),
}


def _bad_frame(name: str) -> tuple[pd.DataFrame, str]:
    col, change = BAD[name]
    frame = segment_frame()
    frame[col] = change(frame[col])
    return frame, col


def _assert_one_line_naming(err: BaseException, path: Path, col: str) -> None:
    msg = str(err)
    assert len(msg.splitlines()) == 1, msg
    assert str(path) in msg, msg
    assert f"column {col} " in msg, msg


def test_valid_types_are_accepted(tmp_path: Path) -> None:
    path = _write(segment_frame(), tmp_path / "ok.parquet")
    open_segments(path, SEGMENT_COLUMNS)
    assert len(read_split(path)) == 6


@pytest.mark.parametrize("name", list(BAD))
def test_opener_refuses_wrong_dtype_naming_file_and_column(tmp_path: Path, name: str) -> None:
    frame, col = _bad_frame(name)
    path = _write(frame, tmp_path / "segments.parquet")
    with pytest.raises(DataError) as info:
        open_segments(path, SEGMENT_COLUMNS)
    _assert_one_line_naming(info.value, path, col)


@pytest.mark.parametrize("name", ["state_as_text", "force_as_text", "state_as_bool"])
def test_evaluation_split_reader_refuses_wrong_dtype(tmp_path: Path, name: str) -> None:
    frame, col = _bad_frame(name)
    path = _write(frame, tmp_path / "test.parquet")
    with pytest.raises(DataError) as info:
        read_split(path)
    _assert_one_line_naming(info.value, path, col)


def test_training_loader_refuses_a_text_state_before_writing(tmp_path: Path) -> None:
    from uam_pinn.pipeline import train_config
    from uam_pinn.pipeline.params import parse_params
    from uam_pinn.training import ensemble as fit

    frame, col = _bad_frame("state_as_text")
    path = _write(frame, tmp_path / "processed" / "train.parquet")
    spec = train_config.pinn_spec(parse_params({"ensemble": {"members": 2, "shards": 1},
                                                "train": {"device": "cpu", "threads": 1}}))
    out, ckpt = tmp_path / "models" / "pinn", tmp_path / "ckpt"
    with pytest.raises(DataError) as info:
        fit.train_ensemble(spec, path.parent, out, ckpt)
    _assert_one_line_naming(info.value, path, col)
    assert not out.exists() and not ckpt.exists()


@pytest.mark.parametrize("change", ["text", "bool"])
def test_cli_input_with_a_text_state_is_refused_naming_file_and_column(
        tmp_path: Path, capsys, change: str) -> None:
    frame = segment_frame()[list(STATES)]
    frame["psi"] = frame["psi"].astype(str) if change == "text" else frame["psi"] > 0
    states = _write(frame, tmp_path / "in.parquet")
    out = tmp_path / "out.parquet"
    # the model folder need not exist: the input is checked first
    rc = cli.main(["predict", "--model", str(tmp_path / "no-model"), "--input", str(states),
                   "--output", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"error: {states}:") and "column psi " in err[0], err
    assert not out.exists()
