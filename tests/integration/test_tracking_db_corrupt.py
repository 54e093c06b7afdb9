"""A corrupt or foreign ``mlflow.db`` stops the stage with one line naming the file and the fix
(issue 20), whatever ``tracking.required`` says, and leaves the file as it was; an unreachable
server still only warns (its tests: test_tracking_required.py). Before: both were reported as
"tracking unreachable" and the stage ran without logging anything."""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

import pytest
import warm


def _random_bytes(db: Path) -> None:
    db.write_bytes(os.urandom(4096))


def _foreign_sqlite(db: Path) -> None:
    con = sqlite3.connect(db)
    con.execute("CREATE TABLE invoices (id INTEGER PRIMARY KEY, amount REAL)")
    con.execute("INSERT INTO invoices (amount) VALUES (12.5)")
    con.commit()
    con.close()


def _sqlite_header_then_garbage(db: Path) -> None:
    db.write_bytes(b"SQLite format 3\x00" + os.urandom(4080))


DAMAGE = {"random-bytes": _random_bytes, "foreign-schema": _foreign_sqlite,
          "sqlite-header-garbage": _sqlite_header_then_garbage}


def _listing(root: Path) -> dict[str, tuple[int, int]]:
    return {p.relative_to(root).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in root.rglob("*")}


@pytest.mark.parametrize("required", [False, True], ids=["not-required", "required"])
@pytest.mark.parametrize("damage", list(DAMAGE))
def test_bad_db_stops_the_stage_in_one_line_naming_the_file(
        damage: str, required: bool, tmp_path: Path, tiny_params, write_yaml, subprocess_env,
        repo_root: Path) -> None:
    db = tmp_path / "mlflow.db"
    DAMAGE[damage](db)
    write_yaml(tmp_path / "params.yaml", {**tiny_params(), "tracking": {"required": required}})
    before = _listing(tmp_path)
    db_bytes = db.read_bytes()
    res = warm.run(  # the real script, started warm (tests/warm.py)
        [repo_root / "stages" / "simulate.py", "--params", "params.yaml",
         "--out-dir", tmp_path / "D", "--reports-dir", tmp_path / "R"],
        cwd=tmp_path, env=subprocess_env(MLFLOW_TRACKING_URI=f"sqlite:///{db}"), timeout=120)
    assert res.returncode == 2, (res.returncode, res.stderr[-3000:])
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr[-3000:]
    line = lines[0]
    assert str(db) in line and "not an MLflow tracking DB" in line, line
    assert "unreachable" not in line, line
    assert f"mv {db}" in line, line  # the fix
    assert db.read_bytes() == db_bytes
    assert _listing(tmp_path) == before  # no output, no lock file, no temporary DB


def test_library_check_passes_a_real_mlflow_db_and_refuses_a_foreign_one(tmp_path: Path) -> None:
    from uam_pinn.pipeline.tracking import TrackingDBError, ensure_experiment
    from uam_pinn.pipeline.tracking.db import check_db_file

    good = tmp_path / "good" / "mlflow.db"
    ensure_experiment(uri=f"sqlite:///{good}")
    check_db_file(good)  # an MLflow DB made by MLflow passes
    bad = tmp_path / "mlflow.db"
    _foreign_sqlite(bad)
    with pytest.raises(TrackingDBError, match="another schema"):
        check_db_file(bad)
