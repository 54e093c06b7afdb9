"""``dvc plots show`` on the repository's own dvc.yaml and committed plot files: each declared
curve plot draws one line per model (wide files), decade-spanning plots use a log axis, and
every figure is declared as an image plot (so ``dvc plots diff`` shows them side by side)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pandas as pd
import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def shown() -> dict:
    env = {**os.environ, "DVC_NO_ANALYTICS": "1"}
    out = subprocess.run(["dvc", "plots", "show", "--json"], cwd=REPO, env=env, check=True,
                         capture_output=True, text=True, timeout=300).stdout
    return json.loads(out)["data"]


def _definitions() -> dict[str, dict]:
    plots = yaml.safe_load((REPO / "dvc.yaml").read_text())["plots"]
    return {next(iter(p)): next(iter(p.values())) for p in plots if isinstance(p, dict)}


@pytest.mark.parametrize("plot_id", sorted(_definitions()))
def test_each_declared_column_is_its_own_line(shown: dict, plot_id: str) -> None:
    definition = _definitions()[plot_id]
    expected = []
    for file, cols in definition["y"].items():
        cols = [cols] if isinstance(cols, str) else cols
        header = pd.read_csv(REPO / file, nrows=0).columns
        missing = set(cols) - set(header)
        assert not missing, f"{plot_id}: {file} has no column {sorted(missing)}"
        expected += [(file, c) for c in cols]
    (entry,) = shown[plot_id]
    assert entry["type"] == "vega"
    values = entry["content"]["data"]["values"]
    # DVC tags each row with its column ("field", when one file gives several) and its file
    # ("filename", when several files give one column)
    series: dict[tuple, list] = {}
    for v in values:
        series.setdefault((v.get("filename"), v.get("field")), []).append(v[definition["x"]])
    assert len(series) == len(expected), (plot_id, sorted(series, key=str))
    for key, xs in series.items():  # a long file stacking models in one column repeats x
        assert len(xs) == len(set(xs)), (plot_id, key)


@pytest.mark.parametrize("plot_id", ["error_vs_horizon", "forecast_error_vs_horizon",
                                     "forecast_error_vs_horizon_ood", "pinn_loss"])
def test_decade_spanning_plots_use_a_log_axis(shown: dict, plot_id: str) -> None:
    (entry,) = shown[plot_id]
    assert entry["content"]["encoding"]["y"]["scale"] == {"type": "log"}, plot_id


def test_every_figure_is_an_image_plot(shown: dict) -> None:
    figures = {f"reports/figures/{p.name}" for p in (REPO / "reports" / "figures").glob("*.png")}
    images = {k for k, v in shown.items() if v and v[0]["type"] == "image"}
    assert figures and figures <= images, sorted(figures - images)


@pytest.mark.parametrize("plot_id", ["calibration", "error_vs_horizon", "forecast_error_vs_horizon"])
def test_model_comparisons_give_each_model_its_own_colour(shown: dict, plot_id: str) -> None:
    """DVC colours by revision by default and tells columns apart by dash pattern only, which
    cannot be read with 14 models: these templates colour by model (DVC's ``field``)."""
    (entry,) = shown[plot_id]
    color = entry["content"]["encoding"]["color"]
    assert color["field"] == "field", color
    assert entry["content"]["encoding"]["strokeDash"]["field"] == "rev"
