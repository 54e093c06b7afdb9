"""dvc.lock's last complete copy and its repair (``pipeline.lockfile``), against DVC's own lock
loader and schema (no DVC run: a lock file written as DVC writes it)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from uam_pinn.pipeline import lockfile

#: A dvc.lock of two stages, as DVC 3 writes it.
LOCK = """schema: '2.0'
stages:
  a:
    cmd: python a.py
    deps:
    - path: s.txt
      hash: md5
      md5: 0dabe0ac327240bfa13585fcab742c67
      size: 5
    outs:
    - path: a.txt
      hash: md5
      md5: 7fc56270e7a70fa81a5935b72eacbe29
      size: 1
  b:
    cmd: python b.py
    deps:
    - path: a.txt
      hash: md5
      md5: 7fc56270e7a70fa81a5935b72eacbe29
      size: 1
    outs:
    - path: b.txt
      hash: md5
      md5: b86fc6b051f63d73de262d4c34e3a0a9
      size: 2
"""
#: The same file cut inside an output entry of its last stage, as a kill during DVC's
#: in-place write leaves it: DVC refuses it.
CUT = LOCK[: LOCK.rindex("\n    - path: ") + len("\n    - pa")]


def _repo(tmp_path: Path, lock: str | None) -> Path:
    (tmp_path / ".dvc").mkdir()
    if lock is not None:
        (tmp_path / "dvc.lock").write_text(lock)
    return tmp_path


def test_dvc_accepts_the_full_lock_and_refuses_the_cut_one(tmp_path) -> None:
    root = _repo(tmp_path, LOCK)
    assert lockfile.refusal(root / "dvc.lock") is None
    (root / "dvc.lock").write_text(CUT)
    why = lockfile.refusal(root / "dvc.lock")
    assert why is not None and "dvc.lock" in why and "\n" not in why


def test_the_copy_is_made_only_when_dvc_runs_the_stage(tmp_path) -> None:
    root = _repo(tmp_path, LOCK)
    assert lockfile.keep_last_good({}) is None
    assert lockfile.keep_last_good({"DVC_ROOT": str(root)}) is None  # DVC_STAGE missing
    assert not (root / lockfile.BACKUP).exists()
    got = lockfile.keep_last_good({"DVC_ROOT": str(root), "DVC_STAGE": "b"})
    assert got == root / lockfile.BACKUP and got.read_text() == LOCK
    assert [p.name for p in got.parent.iterdir()] == [got.name]  # no temp file left


def test_no_lock_yet_or_an_unwritable_copy_never_fails_the_stage(tmp_path) -> None:
    root = _repo(tmp_path, None)
    assert lockfile.keep_last_good({"DVC_ROOT": str(root), "DVC_STAGE": "a"}) is None
    (root / "dvc.lock").write_text(LOCK)
    (root / ".dvc" / "tmp").write_text("a file where the folder should be")
    assert lockfile.keep_last_good({"DVC_ROOT": str(root), "DVC_STAGE": "a"}) is None


def test_a_lock_dvc_accepts_is_left_alone(tmp_path) -> None:
    root = _repo(tmp_path, LOCK)
    (root / lockfile.BACKUP).parent.mkdir(parents=True)
    (root / lockfile.BACKUP).write_text(LOCK.replace("size: 2", "size: 3"))
    assert "left as it is" in lockfile.repair(root)
    assert (root / "dvc.lock").read_text() == LOCK


def test_a_refused_lock_gets_the_saved_copy_back(tmp_path) -> None:
    root = _repo(tmp_path, LOCK)
    lockfile.keep_last_good({"DVC_ROOT": str(root), "DVC_STAGE": "b"})
    (root / "dvc.lock").write_text(CUT)
    said = lockfile.repair(root)
    assert "put back the copy" in said and "\n" not in said
    assert (root / "dvc.lock").read_text() == LOCK
    assert lockfile.refusal(root / "dvc.lock") is None
    assert (root / lockfile.REFUSED).read_text() == CUT  # kept for inspection


def test_a_refused_lock_without_a_usable_copy_is_removed(tmp_path) -> None:
    root = _repo(tmp_path, CUT)
    said = lockfile.repair(root)
    assert "removed it" in said and not (root / "dvc.lock").exists()
    # a copy DVC would refuse too is not put back
    (root / "dvc.lock").write_text(CUT)
    (root / lockfile.BACKUP).write_text(CUT)
    assert "removed it" in lockfile.repair(root) and not (root / "dvc.lock").exists()


def test_cli_one_line_and_exit_codes(tmp_path, capsys) -> None:
    assert lockfile.main(["--root", str(tmp_path)]) == 2
    assert "not a DVC repository" in capsys.readouterr().err
    root = _repo(tmp_path, LOCK)
    os.environ.pop("DVC_STAGE", None)
    assert lockfile.main(["--root", str(root)]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and "left as it is" in out


@pytest.mark.parametrize("cut_at", [0.15, 0.5, 0.85])
def test_every_cut_either_accepted_or_repaired_to_one_dvc_accepts(tmp_path, cut_at) -> None:
    root = _repo(tmp_path, LOCK)
    lockfile.keep_last_good({"DVC_ROOT": str(root), "DVC_STAGE": "b"})
    for n in range(int(cut_at * len(LOCK)), int(cut_at * len(LOCK)) + 40):
        (root / "dvc.lock").write_text(LOCK[:n])
        lockfile.repair(root)
        assert lockfile.refusal(root / "dvc.lock") is None, n
