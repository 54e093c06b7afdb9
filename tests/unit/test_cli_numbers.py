"""``uam-pinn predict`` refuses numeric options that are not finite, positive and bounded,
with one ``error:`` line naming the option, before reading any file or loading a model."""

from __future__ import annotations

from pathlib import Path

import pytest

from uam_pinn.serving import cli


@pytest.mark.parametrize("option, value", [
    ("--rollout", "inf"), ("--rollout", "-inf"), ("--rollout", "nan"), ("--rollout", "-1"),
    ("--rollout", "0"), ("--rollout", "1e9"), ("--dt-s", "0"), ("--dt-s", "nan"),
    ("--dt-s", "1"),
])
def test_bad_number_is_one_line_naming_the_option(option: str, value: str, tmp_path: Path,
                                                  capsys) -> None:
    out = tmp_path / "out.parquet"
    args = ["predict", "--model", str(tmp_path / "no-model"), "--input",
            str(tmp_path / "no-input.parquet"), "--output", str(out), f"{option}={value}"]
    if option == "--dt-s":
        args += ["--rollout", "1"]
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {option} "), err
    assert "finite number of seconds" in err[0]
    assert not out.exists()


def test_a_good_number_gets_past_the_check(tmp_path: Path, capsys) -> None:
    """The check is not a blanket refusal: a valid rollout reaches the input file."""
    args = ["predict", "--model", str(tmp_path / "m"), "--input", str(tmp_path / "in.parquet"),
            "--output", str(tmp_path / "o.parquet"), "--rollout", "5"]
    assert cli.main(args) == 2
    assert "input file not found" in capsys.readouterr().err


def test_rollout_over_the_output_row_cap_is_refused_before_any_step(tmp_path: Path,
                                                                   capsys) -> None:
    """28 input rows x 720,001 steps (3600 s at 5 ms) = 20,160,028 output rows > 20,000,000:
    refused in one line after the model is read and before the rollout allocates anything;
    one row over 0.05 s is written."""
    import numpy as np
    import pandas as pd
    from test_model_digest import _save  # tests/unit is on sys.path

    from uam_pinn.data.schema import STATES

    model = _save(tmp_path / "model")
    inp = tmp_path / "in.parquet"
    pd.DataFrame(np.zeros((28, len(STATES))), columns=list(STATES)).to_parquet(inp)
    out = tmp_path / "out.parquet"
    args = ["predict", "--model", str(model), "--input", str(inp), "--output", str(out),
            "--rollout", "3600", "--dt-s", "0.005"]
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --rollout 3600.0: 28 input rows x 720001 steps exceed 20,000,000 "
                   "output rows; shorten the rollout or split the input"], err
    assert not out.exists()
    pd.DataFrame(np.zeros((1, len(STATES))), columns=list(STATES)).to_parquet(inp)
    assert cli.main(args[:-4] + ["--rollout", "0.05", "--dt-s", "0.005"]) == 0
    assert len(pd.read_parquet(out)) == 11  # t = 0, 0.005, ..., 0.05
