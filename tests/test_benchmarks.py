"""The benchmark scripts run in their tiny mode, so they cannot rot (no timing is asserted)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("script,section", [("bench_simulator.py", "simulator"),
                                            ("bench_ensemble.py", "ensemble"),
                                            ("bench_serving.py", "serving")])
def test_benchmark_tiny_run_writes_its_section(tmp_path: Path, script: str, section: str) -> None:
    out = tmp_path / "benchmarks.md"
    out.write_text("# Benchmarks\n\n<!-- other:start -->\nkept\n<!-- other:end -->\n")
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / script), "--tiny",
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = out.read_text()
    assert f"<!-- {section}:start -->" in text and f"<!-- {section}:end -->" in text
    assert "kept" in text  # other sections survive the rewrite
    assert "| ratio" in text or "| speed-up" in text
    # A rerun replaces the section instead of appending a second copy.
    subprocess.run([sys.executable, str(REPO / "benchmarks" / script), "--tiny", "--out",
                    str(out)], check=True, capture_output=True, timeout=300)
    assert out.read_text().count(f"<!-- {section}:start -->") == 1
