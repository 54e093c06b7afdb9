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
