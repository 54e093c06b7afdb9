"""Permission and disk-full errors on an output path (issue 8, "Faults").

A stage that cannot write an output must fail with exit code 2 and ONE ``error:`` line on
stderr naming the path, without a traceback, and must leave nothing behind that looks like a
complete output. The writers of ``uam_pinn.io`` are tested directly and the ``simulate`` stage
end to end.

How the faults are made (the suite may run as root, where mode bits do not stop a write):
- read-only: a 0555 directory, written by a child process; as root the child first drops
  CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH from its capability bounding set, so the kernel
  applies the mode bits to it (EACCES). A probe (``touch`` under the same rule) checks the
  directory really refuses a write before a test relies on it.
- a folder that is a regular file (``NotADirectoryError``), for every user.
- disk full: a 32 KiB tmpfs where mounting is permitted (real ENOSPC; for a stage inside a
  private mount namespace, ``unshare -m``), otherwise and in addition ``RLIMIT_FSIZE`` in a
  child with SIGXFSZ ignored, so writes past the limit fail with EFBIG.
"""

from __future__ import annotations

import ctypes
import json
import os
import resource
import shutil
import signal
import stat
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest

from uam_pinn import io

#: Unreachable on purpose: the stage warns once and runs without MLflow (no DB to migrate).
NO_TRACKING = "nosuchscheme://tracking"
#: The smallest simulate run the params allow (one 2 s window per stream, ~130 kB of Parquet).
MICRO_SIMULATE = {"n_segments": 1, "n_ood_segments": 1, "run_duration_s": 3.0,
                  "segment_duration_s": 2.0, "chunk_size": 1, "workers": 1}
TESTS_DIR = Path(__file__).resolve().parent


# --------------------------------------------------------------------------- helpers
CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH = 1, 2  # linux/capability.h
PR_CAPBSET_DROP = 24  # linux/prctl.h


def _obey_mode_bits() -> None:
    """preexec_fn: drop root's CAP_DAC_OVERRIDE/READ_SEARCH from the bounding set, so the
    exec'd child (still uid 0, so it can read the interpreter under /root) obeys mode bits."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH):
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


#: preexec_fn of a child that must not write into a 0555 directory (None: not root, mode
#: bits already apply).
OBEY_MODE_BITS = _obey_mode_bits if os.geteuid() == 0 else None


@pytest.fixture()
def readonly_dir(tmp_path: Path) -> Iterator[Path]:
    """An existing 0555 directory holding an older output; a probe checks that a child
    started with ``OBEY_MODE_BITS`` really cannot create a file in it."""
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "old.txt").write_text("complete\n")
    ro.chmod(0o555)
    try:
        try:
            probe = subprocess.run(["touch", str(ro / ".probe")], preexec_fn=OBEY_MODE_BITS,
                                   capture_output=True)
        except subprocess.SubprocessError as err:  # prctl refused (no CAP_SETPCAP)
            pytest.skip(f"cannot drop root's file-permission override here ({err})")
        if probe.returncode == 0:
            pytest.skip("cannot make a directory a child process cannot write into")
        yield ro
    finally:
        ro.chmod(0o755)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()} if root.exists() else {}


def _assert_error_names(msg: str, path: Path | str) -> None:
    assert msg.strip() and "\n" not in msg.strip(), f"not one line: {msg!r}"
    assert str(path) in msg, f"path {path} not named in {msg!r}"


def _big_figure() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(6, 6))
    ax.imshow(np.random.default_rng(0).random((600, 600)))  # noise: a PNG of ~1 MB
    return fig


#: (name, writer(dest)) for each public writer of uam_pinn.io, each with a payload of
#: hundreds of kB so a small full device fails in the middle of the data.
WRITERS: list[tuple[str, Callable[[Path], None]]] = [
    ("write_text", lambda dest: io.write_text(dest, "x" * 300_000)),
    ("write_json", lambda dest: io.write_json(dest, {"values": list(range(60_000))})),
    ("save_figure", lambda dest: io.save_figure(_big_figure(), dest)),
]
WRITER_IDS = [name for name, _ in WRITERS]


def exercise_writers(directory: Path, sub: str = "") -> dict[str, dict[str, Any]]:
    """Each writer onto ``directory/sub/<name>.out`` (which may hold an older, complete file):
    the error raised (type, message) and the text left at the destination afterwards.
    (Run inside the children below too.)"""
    out: dict[str, dict[str, Any]] = {}
    for name, write in WRITERS:
        dest = directory / sub / f"{name}.out"
        try:
            write(dest)
            err: BaseException | None = None
        except Exception as exc:  # noqa: BLE001 - the type is what is checked
            err = exc
        out[name] = {"dest": str(dest), "error_type": type(err).__name__ if err else None,
                     "is_output_error": isinstance(err, io.OutputError),
                     "message": str(err) if err else None,
                     "left": dest.read_text() if dest.exists() else None}
    return out


def _prefill(directory: Path) -> None:
    for name in WRITER_IDS:
        (directory / f"{name}.out").write_text("old complete\n")


# --------------------------------------------------------------------------- io: permissions
def _writers_in_child(directory: Path, subprocess_env, preexec_fn, sub: str = ""
                      ) -> dict[str, dict[str, Any]]:
    """``exercise_writers(directory, sub)`` in a fresh interpreter started with ``preexec_fn``."""
    code = ("import json, sys; from pathlib import Path; sys.path.insert(0, sys.argv[1]); "
            "from test_output_errors import exercise_writers; "
            "print(json.dumps(exercise_writers(Path(sys.argv[2]), sys.argv[3])))")
    res = subprocess.run([sys.executable, "-c", code, str(TESTS_DIR), str(directory), sub],
                         env=subprocess_env(MPLBACKEND="Agg"), capture_output=True, text=True,
                         timeout=120, preexec_fn=preexec_fn)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("sub", ["", "new/sub"], ids=["in-dir", "new-subdir"])
def test_writers_into_readonly_dir_name_the_path(readonly_dir: Path, subprocess_env,
                                                 sub: str) -> None:
    before = _files(readonly_dir)
    results = _writers_in_child(readonly_dir, subprocess_env, OBEY_MODE_BITS, sub)
    assert sorted(results) == sorted(WRITER_IDS)
    for name, r in results.items():
        assert r["is_output_error"], f"{name}: raised {r['error_type']}: {r['message']}"
        _assert_error_names(r["message"], r["dest"])
        assert "ermission denied" in r["message"], r["message"]
        assert r["left"] is None
    assert _files(readonly_dir) == before  # no temp file, no half file, old file intact


@pytest.mark.parametrize(("name", "write"), WRITERS, ids=WRITER_IDS)
def test_writer_under_a_regular_file_names_path(tmp_path: Path, name: str, write) -> None:
    (tmp_path / "reports").write_text("a file where a folder should be\n")
    dest = tmp_path / "reports" / "metrics" / "x.out"
    with pytest.raises(io.OutputError) as info:
        write(dest)
    _assert_error_names(str(info.value), dest)
    assert (tmp_path / "reports").read_text() == "a file where a folder should be\n"


def test_writer_onto_a_directory_names_path_and_keeps_it(tmp_path: Path) -> None:
    (tmp_path / "metrics.json").mkdir()
    (tmp_path / "metrics.json" / "keep").write_text("k")
    with pytest.raises(io.OutputError) as info:
        io.write_json(tmp_path / "metrics.json", {"a": 1})
    _assert_error_names(str(info.value), tmp_path / "metrics.json")
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["keep", "metrics.json"]


def test_outputs_get_the_mode_a_plain_write_gives(tmp_path: Path) -> None:
    # mkstemp makes 0600 files: an atomic output must still be readable like any other file
    # (DVC cache on a shared machine, a collaborator reading reports/).
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    for name, write in WRITERS:
        dest = tmp_path / f"{name}.out"
        write(dest)
        assert stat.S_IMODE(dest.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode), name


# --------------------------------------------------------------------------- io: disk full
def _mount_tmpfs(path: Path, size: str) -> bool:
    if shutil.which("mount") is None:
        return False
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size},mode=0755", "uam-full",
                          str(path)], capture_output=True, text=True)
    return res.returncode == 0


@pytest.fixture()
def full_tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A 32 KiB tmpfs holding the older outputs (skipped where mounting is not permitted)."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    if not _mount_tmpfs(mnt, "32k"):
        pytest.skip("mounting a tmpfs is not permitted here (the RLIMIT_FSIZE variant runs)")
    try:
        _prefill(mnt)
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _assert_full_disk_results(results: dict[str, dict[str, Any]], reason: str) -> None:
    assert sorted(results) == sorted(WRITER_IDS)
    for name, r in results.items():
        assert r["is_output_error"], f"{name}: raised {r['error_type']}: {r['message']}"
        _assert_error_names(r["message"], r["dest"])
        assert reason in r["message"], f"{name}: {r['message']!r}"
        assert r["left"] == "old complete\n", f"{name}: destination changed to a partial file"


def test_writers_on_a_full_tmpfs(full_tmpfs: Path) -> None:
    _assert_full_disk_results(exercise_writers(full_tmpfs), "No space left on device")
    # the temporary files are gone too
    assert sorted(p.name for p in full_tmpfs.iterdir()) == sorted(f"{n}.out" for n in WRITER_IDS)


def _limit_file_size(limit: int) -> Callable[[], None]:
    def preexec() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of being killed
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.getrlimit(
            resource.RLIMIT_FSIZE)[1]))
    return preexec


def test_writers_past_the_file_size_limit(tmp_path: Path, subprocess_env) -> None:
    _prefill(tmp_path)
    results = _writers_in_child(tmp_path, subprocess_env, _limit_file_size(16_384))
    _assert_full_disk_results(results, "too large")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"{n}.out" for n in WRITER_IDS)


# --------------------------------------------------------------------------- stage end to end
@pytest.fixture()
def micro_params(tmp_path: Path, tiny_params, write_yaml) -> Path:
    return write_yaml(tmp_path / "params.yaml", tiny_params(simulate=MICRO_SIMULATE))


def _simulate(params: Path, out_dir: Path, reports: Path, subprocess_env, repo_root: Path, *,
              prefix: list[str] | None = None, extra_env: dict[str, str] | None = None,
              **kwargs: Any) -> subprocess.CompletedProcess[str]:
    env = subprocess_env(MLFLOW_TRACKING_URI=NO_TRACKING, MPLBACKEND="Agg", **(extra_env or {}))
    return subprocess.run(
        [*(prefix or []), sys.executable, str(repo_root / "stages" / "simulate.py"),
         "--params", str(params), "--out-dir", str(out_dir), "--reports-dir", str(reports)],
        cwd=params.parent, env=env, capture_output=True, text=True, timeout=240, **kwargs)


def _assert_failed_naming(res: subprocess.CompletedProcess[str], path: Path | str) -> str:
    assert res.returncode == 2, f"rc {res.returncode}: {res.stderr[-3000:]}"
    assert "Traceback" not in res.stderr, res.stderr[-3000:]
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, res.stderr[-3000:]
    _assert_error_names(errors[0], path)
    return errors[0]


def test_stage_out_dir_under_a_regular_file(micro_params: Path, subprocess_env,
                                            repo_root: Path) -> None:
    base = micro_params.parent
    (base / "data").write_text("not a folder\n")
    res = _simulate(micro_params, base / "data" / "raw", base / "reports", subprocess_env,
                    repo_root)
    _assert_failed_naming(res, base / "data" / "raw")
    assert (base / "data").read_text() == "not a folder\n"
    assert not (base / "reports").exists()


def test_stage_readonly_out_dir(micro_params: Path, readonly_dir: Path, subprocess_env,
                                repo_root: Path) -> None:
    base = micro_params.parent
    before = _files(readonly_dir)
    res = _simulate(micro_params, readonly_dir, base / "reports", subprocess_env, repo_root,
                    preexec_fn=OBEY_MODE_BITS)
    line = _assert_failed_naming(res, readonly_dir)
    assert "ermission denied" in line, line
    assert _files(readonly_dir) == before and not (base / "reports").exists()


def _tmpfs_namespace_works(probe_dir: Path) -> bool:
    if shutil.which("unshare") is None:
        return False
    res = subprocess.run(["unshare", "-m", "sh", "-c",
                          'mount -t tmpfs -o size=32k uam-full "$0"', str(probe_dir)],
                         capture_output=True)
    return res.returncode == 0


def test_stage_out_dir_on_a_full_disk(micro_params: Path, subprocess_env,
                                      repo_root: Path) -> None:
    """segments.parquet (~130 kB) on a 32 KiB tmpfs in a private mount namespace (so nothing
    is mounted outside the child), or past a 32 KiB RLIMIT_FSIZE where mounting is refused."""
    base = micro_params.parent
    out, listing = base / "raw", base / "left.txt"
    out.mkdir()
    if _tmpfs_namespace_works(out):
        # mount, run the stage, then list what it left on the tmpfs before the namespace ends
        script = ('mount -t tmpfs -o size=32k,mode=0755 uam-full "$0" || exit 97; '
                  '"$@"; rc=$?; find "$0" -mindepth 1 -printf "%y %s %P\\n" > "$LISTING"; '
                  'exit $rc')
        prefix, kwargs, reason = ["unshare", "-m", "sh", "-c", script, str(out)], {}, "space"
    else:
        script = 'find "$0" -mindepth 1 -printf "%y %s %P\\n" > "$LISTING"'
        prefix, kwargs, reason = [], {"preexec_fn": _limit_file_size(32_768)}, "too large"
    res = _simulate(micro_params, out, base / "reports", subprocess_env, repo_root,
                    prefix=prefix, extra_env={"LISTING": str(listing)}, **kwargs)
    if not prefix:
        subprocess.run(["sh", "-c", script, str(out)], env={"LISTING": str(listing)}, check=True)
    line = _assert_failed_naming(res, out / "segments.parquet")
    assert reason in line, line
    assert listing.read_text() == "", f"left on the full disk:\n{listing.read_text()}"
    assert not (base / "reports").exists()
