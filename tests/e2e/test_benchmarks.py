"""The benchmark scripts run in their tiny mode, so they cannot rot (no timing is asserted)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_update_section_replaces_its_own_section_and_keeps_the_others(tmp_path: Path) -> None:
    sys.path.insert(0, str(REPO / "benchmarks"))
    from common import update_section

    out = tmp_path / "benchmarks.md"
    out.write_text("# Benchmarks\n\n<!-- other:start -->\nkept\n<!-- other:end -->\n")
    update_section(out, "mine", "first")
    update_section(out, "mine", "second")
    text = out.read_text()
    assert text.count("<!-- mine:start -->") == 1 and "second" in text and "first" not in text
    assert "kept" in text and text.index("other:start") < text.index("mine:start")


def test_run_all_tiny_writes_every_section_with_machine_and_ratios(tmp_path: Path) -> None:
    """The one command behind reports/benchmarks.md: every script's section, the header with
    the machine, and the GPU section saying whether a device was measured."""
    out = tmp_path / "benchmarks.md"
    out.write_text("# old\n\n<!-- scale:start -->\nkept scale section\n<!-- scale:end -->\n")
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "run_all.py"), "--tiny",
                           "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = out.read_text()
    assert text.startswith("# Benchmarks") and "CPUs" in text.split("<!--")[0]
    for section in ("simulator", "ensemble", "serving", "forecast", "stages-tiny", "gpu",
                    "scale"):
        assert text.count(f"<!-- {section}:start -->") == 1, section
    assert "kept scale section" in text  # a section not rerun stays
    assert "| ratio" in text and "| speed-up" in text
    assert "| simulate | " in text and "GiB" in text
