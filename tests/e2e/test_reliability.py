"""Reproducibility and fault tolerance of the REAL pipeline (issue 8), on the smoke params:

- SIGKILL of every stage at a random moment never leaves an output that looks complete but is
  not, never lets a downstream stage run, and the rerun ends with the clean pipeline's outputs
  (every stage of that copy ran again to completion after its kill, so this is also the check
  that a second run of every stage gives the smoke run's bytes, up to named timing values);
- changing one param makes DVC rerun exactly the stages that depend on it;
- the README's sharing commands (dvc push to a remote, clone, dvc pull).

The reference is the session's ``smoke`` copy (pipeline.py) and its snapshot, taken right after
its ``dvc repro``; the kill test runs in an independent copy with the same code and params
(``make_pipeline_copy``), which the param and sharing tests then reuse once it is clean. That a
second clean run of the recomputed stages gives the same bytes is checked on the fresh clone
(test_fresh_clone.py), a second ``dvc repro`` being a no-op in test_smoke.py.
This module is its own xdist work unit: it reads only the smoke pipeline's snapshot, which the
``smoke`` fixture shares with the worker that runs test_smoke.py.
"""

from __future__ import annotations

import functools
import json
import os
import random
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pandas as pd
import psutil
import pytest
import yaml
from compare import compare_to_snapshot, equal_up_to_timing
from pipeline import (
    _entries,
    _ok,
    _run,
    dvc_status,
    md5_file,
)

# --- dvc.yaml graph --------------------------------------------------------------------------

def _outs(stage: dict[str, Any]) -> list[str]:
    return _entries(stage.get("outs")) + _entries(stage.get("metrics")) + _entries(
        stage.get("plots"))


def _deps_on(dvc_yaml: dict[str, Any]) -> dict[str, set[str]]:
    """``{stage: stages whose outputs it depends on}`` (a dep equal to or inside an output)."""
    stages = dvc_yaml["stages"]
    producer = {o.rstrip("/"): name for name, st in stages.items() for o in _outs(st)}
    graph: dict[str, set[str]] = {}
    for name, st in stages.items():
        ups = set()
        for dep in _entries(st.get("deps")):
            dep = dep.rstrip("/")
            for out, prod in producer.items():
                if dep == out or dep.startswith(out + "/") or out.startswith(dep + "/"):
                    ups.add(prod)
        graph[name] = ups - {name}
    return graph


def _downstream(dvc_yaml: dict[str, Any], roots: set[str]) -> set[str]:
    graph = _deps_on(dvc_yaml)
    found: set[str] = set()
    frontier = set(roots)
    while frontier:
        nxt = {s for s, ups in graph.items() if ups & frontier} - found - roots
        found |= nxt
        frontier = nxt
    return found


def _param_entries(stage: dict[str, Any]) -> list[str]:
    out: list[str] = []
    for p in stage.get("params") or []:
        if isinstance(p, dict):  # {file: [keys]}
            for file, keys in p.items():
                if file == "params.yaml":
                    out += list(keys or [])
        else:
            out.append(p)
    return out


def _declaring(dvc_yaml: dict[str, Any], key: str) -> set[str]:
    """Stages whose ``params`` cover ``key`` (the key itself or a section above it)."""
    return {name for name, st in dvc_yaml["stages"].items()
            if any(key == p or key.startswith(p + ".") for p in _param_entries(st))}


# --- the kill test's copy, reused once clean -------------------------------------------------

@pytest.fixture(scope="module")
def kill_copy(make_pipeline_copy) -> tuple[Path, dict[str, str]]:
    """The copy the SIGKILL test kills and reruns (nothing run yet when it is made)."""
    return make_pipeline_copy("sigkill")


@pytest.fixture(scope="module")
def clean_copy(kill_copy) -> dict[str, Any]:
    """The kill test's copy after a plain ``dvc repro`` with a clean status: the SIGKILL test
    (first in this module) leaves it so, and the repro here then runs only ``sync_tracking``;
    run alone (``-k``), this repro builds the whole pipeline."""
    root, env = kill_copy
    _ok(_run(["dvc", "repro"], root, env, timeout=560))
    assert dvc_status(root, env) == {}, "the kill test's copy is not clean after dvc repro"
    return {"root": root, "env": env}


# --- (a) SIGKILL at random moments -----------------------------------------------------------

#: Environment variable that replays a kill sequence (the seed is printed by every run).
SEED_ENV = "UAM_KILL_SEED"


def _valid(path: Path) -> str | None:
    """None if the file parses as what its name says it is, else why not."""
    try:
        if path.suffix == ".parquet":
            import pyarrow.parquet as pq

            pq.read_table(path)
        elif path.suffix == ".json":
            json.loads(path.read_text())
        elif path.suffix == ".csv":
            assert len(pd.read_csv(path).columns) > 0
        elif path.suffix == ".png":
            from PIL import Image

            with Image.open(path) as im:
                im.verify()
        elif path.suffix == ".safetensors":
            from safetensors.numpy import load_file

            load_file(str(path))
        elif path.suffix == ".npz":
            import numpy as np

            with np.load(path, allow_pickle=False) as z:
                [z[k] for k in z.files]
        elif path.suffix == ".md":
            assert path.read_text().strip()
    except Exception as err:  # noqa: BLE001 - any failure to parse is the finding
        return f"{type(err).__name__}: {err}"
    return None


def _is_temp(rel: str) -> bool:
    """A temporary file of the atomic writers (uam_pinn.io / sim.dataset): hidden, .tmp or
    inside a hidden .parts. folder; never a name the pipeline's readers open."""
    return any(part.startswith(".") for part in Path(rel).parts)


def _declared_files(root: Path, dvc_yaml: dict[str, Any], stage: str) -> dict[str, Path]:
    """Every existing file of the stage's declared outputs (files inside directory outputs)."""
    found = {}
    for rel in _outs(dvc_yaml["stages"][stage]):
        p = root / rel
        if p.is_dir():
            for f in p.rglob("*"):
                if f.is_file():
                    found[f.relative_to(root).as_posix()] = f
        elif p.is_file():
            found[rel] = p
    return found


def _lock_stages(root: Path) -> dict[str, Any]:
    lock = root / "dvc.lock"
    if not lock.exists():
        return {}
    data = yaml.safe_load(lock.read_text())  # a truncated dvc.lock fails here
    return (data or {}).get("stages") or {}


def _cut_lock(root: Path, env: dict[str, str]) -> str | None:
    """The one-line reason DVC refuses dvc.lock (``dvc status`` fails on it), or None.

    DVC (3.67) rewrites dvc.lock in place (``open(path, "w+")`` in
    ``dvc/utils/serialize/_common.py``), so a SIGKILL during that write leaves a prefix of it.
    Most prefixes still validate (the entry cut short reads as changed); some do not."""
    res = _run(["dvc", "status", "--json"], root, env)
    out = res.stdout + res.stderr
    if res.returncode == 0:
        return None
    assert "dvc.lock" in out, f"dvc status failed, not on dvc.lock:\n{out[-3000:]}"
    return next(line.strip() for line in out.splitlines() if "dvc.lock" in line)


def _repair_lock(root: Path, env: dict[str, str]) -> str:
    """The README's repair (``python -m uam_pinn.pipeline.lockfile``); after it DVC must
    accept dvc.lock. Returns what the repair said."""
    said = _ok(_run([sys.executable, "-m", "uam_pinn.pipeline.lockfile"], root, env)).strip()
    assert "put back the copy" in said, said
    assert _cut_lock(root, env) is None, f"after the repair DVC still refuses dvc.lock: {said}"
    return said


def _lock_matches_workspace(root: Path, stage: str, entry: dict[str, Any]) -> list[str]:
    """Outputs dvc.lock records for a stage are on disk with those hashes (files directly,
    directories through the .dir listing in the DVC cache)."""
    problems = []
    for out in entry.get("outs", []):
        p, md5 = root / out["path"], out.get("md5", "")
        if md5.endswith(".dir"):
            obj = root / ".dvc" / "cache" / "files" / "md5" / md5[:2] / md5[2:]
            listing = {e["relpath"]: e["md5"] for e in json.loads(obj.read_text())}
            have = {f.relative_to(p).as_posix(): md5_file(f) for f in p.rglob("*") if f.is_file()}
            if listing != have:
                problems.append(f"{stage}: {out['path']} on disk != its dvc.lock listing")
        elif not p.is_file() or md5_file(p) != md5:
            problems.append(f"{stage}: {out['path']} on disk != dvc.lock")
    return problems


def _stage_of(proc: psutil.Process, stages: list[str], root: Path) -> str | None:
    """The stage whose command a descendant of ``proc`` runs, if any: its argv after the
    interpreter equals the stage's ``cmd`` in dvc.yaml (two stages may share a script, e.g.
    train_forecaster and train_forecaster_plan, told apart by their options)."""
    argv = _stage_argv(root)
    try:
        children = proc.children(recursive=True)
    except psutil.NoSuchProcess:
        return None
    for child in children:
        try:
            cmd = child.cmdline()
        except (psutil.NoSuchProcess, psutil.ZombieProcess, psutil.AccessDenied):
            continue
        for s in stages:
            if cmd[1:] == argv[s]:
                return s
    return None


@functools.lru_cache(maxsize=8)
def _stage_argv(root: Path) -> dict[str, list[str]]:
    """Each stage's command without its interpreter, as dvc.yaml gives it."""
    stages = yaml.safe_load((root / "dvc.yaml").read_text())["stages"]
    return {name: shlex.split(st["cmd"])[1:] for name, st in stages.items()}


def _group_alive(pgid: int) -> list[str]:
    alive = []
    for p in psutil.process_iter(["pid", "cmdline", "status"]):
        try:
            if os.getpgid(p.pid) == pgid and p.info["status"] != psutil.STATUS_ZOMBIE:
                alive.append(f"{p.pid}: {' '.join(p.info['cmdline'] or [])[:120]}")
        except (ProcessLookupError, psutil.NoSuchProcess):
            continue
    return alive


#: Seconds between two looks at the process tree of the DVC run being killed.
POLL_S = 0.1


def _kill_during(root: Path, env: dict[str, str], cmd: list[str], stages: list[str],
                 targets: set[str], rng: random.Random, budget_s: dict[str, float],
                 log: Path) -> dict[str, Any]:
    """Start ``cmd`` in its own session; once a stage in ``targets`` runs, wait a random part
    of its expected duration and SIGKILL the whole process group. Returns what was killed."""
    with open(log, "a") as fh:
        fh.write(f"\n$ {' '.join(cmd)}\n")
        fh.flush()
        proc = subprocess.Popen(cmd, cwd=root, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True)
    dvc = psutil.Process(proc.pid)
    seen: list[str] = []
    target, deadline, started = None, None, None
    t_end = time.monotonic() + 400
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            ran = None if started is None else time.monotonic() - started
            return {"exited": proc.returncode, "seen": seen, "target": target, "ran_s": ran}
        running = _stage_of(dvc, stages, root)
        if running and (not seen or seen[-1] != running):
            seen.append(running)
        if target is None and running in targets:
            target, started = running, time.monotonic()
            deadline = started + rng.uniform(0.0, 0.8) * budget_s.get(running, 1.0)
        if deadline is not None and time.monotonic() >= deadline:
            at = _stage_of(dvc, stages, root)  # what really runs at the kill moment
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
            return {"target": target, "killed": at, "after_s": time.monotonic() - started,
                    "planned_s": deadline - started, "seen": seen, "pgid": proc.pid}
        # Each look at the process tree reads all of /proc (~4 ms on the 2-core VM; every 20 ms
        # it took a sixth of a core from the stages): 0.1 s is enough to see every stage (each
        # lives seconds: its imports alone) and to start its kill clock within 0.1 s; the kill
        # itself waits for its moment exactly.
        wait = POLL_S if deadline is None else min(POLL_S, max(0.0, deadline - time.monotonic()))
        time.sleep(wait)
    os.killpg(proc.pid, signal.SIGKILL)
    raise AssertionError(f"{' '.join(cmd)}: no stage of {sorted(targets)} within 400 s "
                         f"(seen {seen})\n{log.read_text()[-4000:]}")


@pytest.mark.slow
@pytest.mark.timeout(900)  # kills + final runs took 409 s on the 2-core VM (stop 31), 370 and 426 s
# in two CI runs (2026-12-25); killing 6 of the 16 stages took 324 s: ~5-10 s a kill, the copy's
# own pipeline run is the rest, so every stage stays killed
def test_sigkill_of_every_stage_at_a_random_moment_leaves_nothing_half_written(
        kill_copy, smoke) -> None:
    """In one clean copy, ``dvc repro`` is SIGKILLed (whole process group) once while each stage
    of dvc.yaml runs, at a random moment (seeded; the seed and the kill moments are printed,
    replay with UAM_KILL_SEED=<seed>), and restarted each time. After every kill: no process
    of the group survives; dvc.lock parses and every stage it records has exactly those
    outputs on disk; every existing file of the killed stage's outputs (other than hidden temp
    files of the atomic writers) is a valid, complete file, equal to the clean run's (up to
    timing values); a model folder with a config.json holds all its files; no stage downstream
    of the killed one ran or changed. The restart needs no manual step (no stale DVC lock).
    A final ``dvc repro`` without kill gives the clean pipeline's outputs and a clean status.

    The kill moment is uniform in [0, 0.8 x the stage's expected seconds] after its process
    appears (expected: its MLflow run time in the smoke pipeline + 0.5 s of start-up). A stage
    that ends before its kill moment is forced to rerun with ``dvc repro -f -s <stage>`` and
    killed then, its expected seconds cut to the run that got away (the kill copy's dvc.lock
    keeps its complete entry; dvc status must flag it).
    DVC leaves the killed process's entries in .dvc/tmp/rwlock; the next run drops those it
    meets ("had been killed. Auto removed it from the lock file"), so no manual step is needed.
    The one exception is DVC's own: a kill while DVC rewrites dvc.lock in place (between two
    stages) leaves a prefix of it. Where DVC still accepts it, only its last entry may be cut
    short, and DVC must see that stage as changed; where DVC refuses it, the README's repair
    (``python -m uam_pinn.pipeline.lockfile``) must make it one DVC accepts. That repair is also
    shown once at the end on a deliberately cut lock: the next run reruns no stage. A kill after
    a stage's end but before DVC recorded it leaves that run's complete outputs (valid, equal to
    the clean run's up to timing values) beside the previous run's dvc.lock entry, and DVC must
    see the stage as changed (found with seed 1709630911: a forced ``conflict`` run ended just
    before its kill moment).
    """
    _ok(smoke["repro"])
    snap = smoke["snapshot"]
    seed = int(os.environ.get(SEED_ENV) or random.SystemRandom().randrange(2 ** 32))
    rng = random.Random(seed)
    print(f"kill sequence seed {seed} (replay: {SEED_ENV}={seed})")
    root, env = kill_copy
    dvc_yaml = yaml.safe_load((root / "dvc.yaml").read_text())
    stages = list(dvc_yaml["stages"])
    # Expected seconds from the stage process's start: its MLflow run in the smoke pipeline plus
    # half a second of interpreter start-up and imports.
    budget = {s: snap["stage_seconds"].get(s, 1.0) + 0.5 for s in stages}
    log = root.parent / "kills.log"
    killed: dict[str, dict[str, Any]] = {}
    tmp_seen: set[str] = set()
    stale_locks: list[str] = []
    # Stages killed earlier: stale until a run completes them (a forced ``-s`` run of another
    # stage leaves them so).
    stale: set[str] = set()
    cut_locks: list[str] = []  # kills that cut dvc.lock so that DVC refuses it
    cut_entries: list[str] = []  # kills that cut the last entry of dvc.lock short
    unrecorded: list[str] = []  # kills after a stage's end, before DVC recorded it
    t0 = time.monotonic()

    for attempt in range(3 * len(stages)):
        todo = set(stages) - set(killed)
        if not todo:
            break
        lock_before = _lock_stages(root)
        done = [s for s in stages if s in lock_before]
        # A stage already complete can only be killed again by forcing it to rerun, alone;
        # first a plain run completes any stage killed earlier (the forced one may read its
        # outputs).
        forced = sorted(todo & set(done))
        cmd = ["dvc", "repro", "-f", "-s", forced[0]] if forced and not stale else ["dvc", "repro"]
        before = {s: {rel: md5_file(p) for rel, p in _declared_files(root, dvc_yaml, s).items()}
                  for s in stages}
        res = _kill_during(root, env, cmd, stages, todo, rng, budget, log)
        if "exited" in res:
            assert res["exited"] == 0, (
                f"seed {seed}: {' '.join(cmd)} failed ({res})\n{log.read_text()[-4000:]}")
            # The target ended before its kill moment: it ran faster than in the smoke pipeline
            # (warm caches). The next attempt forces it again, its expected time cut to this run's.
            if res["target"] is not None and res["ran_s"]:
                budget[res["target"]] = min(budget[res["target"]], res["ran_s"])
            if cmd == ["dvc", "repro"]:
                stale.clear()  # a complete plain run leaves no stage stale
            print(f"seed {seed} attempt {attempt}: {' '.join(cmd)} ended before the kill "
                  f"({res}); retrying")
            continue
        at = res["killed"]
        print(f"seed {seed} kill {attempt}: {' '.join(cmd)}: target {res['target']}, "
              f"{res['planned_s']:.2f} s planned, killed after {res['after_s']:.2f} s while "
              f"{at or 'no stage (DVC between stages)'} ran; stages seen {res['seen']}")
        where = f"seed {seed}, kill {attempt} ({at or 'between stages'})"

        alive = []
        for _ in range(50):
            alive = _group_alive(res["pgid"])
            if not alive:
                break
            time.sleep(0.1)
        assert not alive, f"{where}: processes survive the SIGKILL of the group: {alive}"
        cut = None if at is not None else _cut_lock(root, env)
        if cut is not None:
            # DVC was killed while it rewrote dvc.lock in place: the README's repair puts back
            # the copy the last stage saved at its start.
            said = _repair_lock(root, env)
            cut_locks.append(f"kill {attempt}: {cut}")
            print(f"{where}: DVC refuses the dvc.lock it was writing ({cut}); {said}")
        lock_after = _lock_stages(root)
        if at is not None and lock_after.get(at) != lock_before.get(at):
            at = None  # it ended and DVC recorded it in the last milliseconds: not killed
        status = dvc_status(root, env)
        # Killed between stages, DVC may have been cut while it rewrote dvc.lock in place: the
        # file is then a prefix of the one it was writing, so only its last entry can be cut
        # short, and DVC must see that one as changed (the next run restores it).
        last = list(lock_after)[-1] if at is None and lock_after else None
        for s, entry in lock_after.items():
            if s == at:  # dvc.lock keeps its last complete run (if any): DVC must see it stale
                assert s in status, f"{where}: dvc status does not flag the killed stage {s}"
                continue
            if s in stale and s in status:  # killed earlier, not rerun since: still stale
                continue
            problems = _lock_matches_workspace(root, s, entry)
            if problems and s == last and s in status:
                cut_entries.append(f"kill {attempt}: {s}")
                continue
            if (problems and at is None and s in res["seen"] and s in status
                    and entry == lock_before.get(s)):
                # It ran to its end in this attempt and DVC was killed before it recorded the
                # run: the outputs are the new run's, complete, and dvc.lock still holds the
                # previous run, so DVC sees the stage changed and the next run repeats it.
                for rel, p in _declared_files(root, dvc_yaml, s).items():
                    assert not _is_temp(rel), f"{where}: {s} ended but left {rel}"
                    assert (why := _valid(p)) is None, f"{where}: {rel} is not valid: {why}"
                    if md5_file(p) != snap["md5"].get(rel):
                        why = equal_up_to_timing(rel, snap["text"].get(rel), p)
                        assert why is None, f"{where}: {rel} of the unrecorded run {why}"
                unrecorded.append(f"kill {attempt}: {s}")
                stale.add(s)
                continue
            stale.discard(s)  # (rerun since, so it must match dvc.lock like any other stage)
            assert not problems, f"{where}: {problems}"
        rwlock = root / ".dvc" / "tmp" / "rwlock"
        if rwlock.is_file() and json.loads(rwlock.read_text() or "{}") not in ({}, {
                "read": {}, "write": {}}):
            stale_locks.append(f"kill {attempt}: {rwlock.read_text()[:300]}")
        for st in stages:  # temp files left inside any output
            tmp_seen |= {rel for rel in _declared_files(root, dvc_yaml, st) if _is_temp(rel)}
        killed_stage = at
        if killed_stage is not None:
            stale.add(killed_stage)
            killed[killed_stage] = res
            files = _declared_files(root, dvc_yaml, killed_stage)
            for rel, p in files.items():
                if _is_temp(rel):
                    continue
                why = _valid(p)
                assert why is None, f"{where}: {rel} is not a valid file after the kill: {why}"
                assert rel in snap["md5"], f"{where}: {rel} is not an output of the clean run"
                if md5_file(p) != snap["md5"][rel]:
                    why = equal_up_to_timing(rel, snap["text"].get(rel), p)
                    assert why is None, f"{where}: {rel} looks complete but {why}"
            # A model folder is complete once its config.json (written last) is there.
            for rel in files:
                if rel.endswith("/config.json"):
                    folder = rel[: -len("config.json")]
                    want = {r for r in snap["md5"] if r.startswith(folder)}
                    have = {r for r in files if r.startswith(folder) and not _is_temp(r)}
                    assert want <= have, f"{where}: {rel} written but {sorted(want - have)} missing"
            for s in _downstream(dvc_yaml, {killed_stage}):
                assert s not in res["seen"], f"{where}: downstream stage {s} ran"
                assert lock_after.get(s) == lock_before.get(s), f"{where}: dvc.lock of {s} changed"
                now = {rel: md5_file(p) for rel, p in _declared_files(root, dvc_yaml, s).items()}
                assert now == before[s], f"{where}: outputs of downstream stage {s} changed"
    assert set(killed) == set(stages), f"seed {seed}: never killed {set(stages) - set(killed)}"
    kill_s = time.monotonic() - t0

    final = _run(["dvc", "repro"], root, env)
    _ok(final)
    # The README's repair of a dvc.lock that DVC refuses, shown on every run (a kill lands in
    # DVC's write only by chance): the complete lock cut inside the last output entry of its
    # last stage, as a SIGKILL during DVC's write leaves it. The repair puts back the copy the
    # last stage saved at its start, and the next run reruns nothing but what that stage
    # recorded (here: the always-changed last stage).
    lock = root / "dvc.lock"
    text = lock.read_text()
    lock.write_text(text[: text.rindex("\n    - path: ") + len("\n    - pa")])
    assert _cut_lock(root, env) is not None, "a dvc.lock cut inside an output entry: DVC refused it before"
    _repair_lock(root, env)
    after_repair = _run(["dvc", "repro"], root, env)
    _ok(after_repair)
    ran = [s for s in stages if not dvc_yaml["stages"][s].get("always_changed")
           and f"Stage '{s}' didn't change, skipping" not in after_repair.stdout]
    assert not ran, f"after the repair of a cut dvc.lock these stages ran again: {ran}"
    assert "Unable to acquire lock" not in final.stdout + final.stderr + log.read_text()
    problems, timing_only = compare_to_snapshot(snap, root, ())
    # The model registry is state outside the repository: a register stage killed after it
    # registered a version leaves that version behind, so the rerun registers the next one
    # (and does not promote it over an equal score). register.json must then differ only in
    # those registry fields (of the ensemble and of the forecaster); everything else it records
    # (the scores, the metrics) must match.
    registry = {"registered_version", "promoted", "previous_champion", "champion_score",
                "reason", "champion_version", "is_champion"}

    def _scores(decision: dict) -> dict:  # the ensemble's and the forecaster's
        return {k: (_scores(v) if isinstance(v, dict) else v)
                for k, v in decision.items() if k not in registry}

    # register.json and its headline (reports/headline/register.json, the same fields nested)
    for reg in ("reports/metrics/register.json", "reports/headline/register.json"):
        if f"{reg}: differs and holds no timing value" in problems:
            ref, got = json.loads(snap["text"][reg]), json.loads((root / reg).read_text())
            if _scores(ref) == _scores(got):
                problems.remove(f"{reg}: differs and holds no timing value")
    # REPORT.md names the registered versions (its "Registered models" section): the same
    # registry state, so only that section may differ besides the timing columns.
    report = "reports/REPORT.md"
    flagged = [p for p in problems if p.startswith(f"{report}: ")]
    if flagged:
        def _no_registry(text: str) -> str:
            head, sep, rest = text.partition("## Registered models")
            return head + (rest[rest.find("\n## "):] if sep else "")

        stripped = root.parent / f"{root.name}_REPORT_no_registry.md"
        stripped.write_text(_no_registry((root / report).read_text()))
        if equal_up_to_timing(report, _no_registry(snap["text"][report]), stripped) is None:
            problems.remove(flagged[0])
    assert not problems, (f"seed {seed}: after the kills, outputs differ from the clean run:\n"
                          + "\n".join(problems))
    assert dvc_status(root, env) == {}
    leftovers = sorted(p.relative_to(root).as_posix() for d in ("data", "models", "reports")
                       for p in (root / d).rglob("*") if ".tmp" in p.name or ".parts." in p.name)
    print(f"kills took {kill_s:.0f} s, final repro {time.monotonic() - t0 - kill_s:.0f} s; "
          f"equal up to timing only: {sorted(timing_only)}; temp files seen in outputs: "
          f"{sorted(tmp_seen)}; temp files left in data/models/reports: {leftovers}; "
          f"rwlock after kills: {stale_locks}; dvc.lock cut by a kill, refused by DVC: "
          f"{cut_locks}, last entry cut short: {cut_entries}; a stage's end not recorded: "
          f"{unrecorded}")


# --- (b) one param, exactly its stages -------------------------------------------------------

def _set_key(params: dict[str, Any], key: str, value: Any) -> Any:
    *path, last = key.split(".")
    node = params
    for part in path:
        node = node[part]
    assert last in node, f"{key} not in params.yaml"
    old, node[last] = node[last], value
    return old


@pytest.mark.slow
@pytest.mark.timeout(580)
@pytest.mark.parametrize("key, change", [
    ("baselines.gmr.max_iter", lambda v: max(1, v // 10)),
    ("evaluate.stride", lambda v: 2 * v),  # last: leaves the copy at the changed value
])
def test_changing_one_param_reruns_exactly_the_stages_that_depend_on_it(
        clean_copy, key: str, change) -> None:
    """After a clean repro, changing ``key`` makes ``dvc status`` report exactly the stages
    whose ``params`` in dvc.yaml cover it (computed from dvc.yaml, not listed here); DVC lists
    only those, as the downstream stages change once their upstream outputs do.

    evaluate.stride: a real ``dvc repro`` then runs exactly those stages plus every stage
    downstream of them (evaluate, register, report), skips all others, and leaves a clean
    status at the new value. baselines.gmr.max_iter (a real rerun would cost train_gmr
    and evaluate too): ``dvc repro --dry`` plans exactly the declaring stage, and restoring the
    value restores a clean status."""
    root, env = clean_copy["root"], clean_copy["env"]
    dvc_yaml = yaml.safe_load((root / "dvc.yaml").read_text())
    declaring = _declaring(dvc_yaml, key)
    assert declaring, f"no stage declares {key}"
    expected = declaring | _downstream(dvc_yaml, declaring)
    text = (root / "params.yaml").read_text()
    params = yaml.safe_load(text)
    old = _set_key(params, key, None)
    _set_key(params, key, change(old))
    assert change(old) != old
    assert dvc_status(root, env) == {}, "not clean before"
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    try:
        status = dvc_status(root, env)
        assert set(status) == declaring, f"{key}: dvc status {status}, expected {declaring}"
        for stage, changes in status.items():
            assert any("params.yaml" in c.get("changed deps", {}) for c in changes), (
                stage, changes)
        if key == "evaluate.stride":
            # The one real repro of this test (the cheap case: nothing upstream of evaluate).
            out = _ok(_run(["dvc", "repro"], root, env))
            ran = set(re.findall(r"Running stage '([^']+)'", out))
            assert ran == expected, f"{key}: ran {sorted(ran)}, expected {sorted(expected)}\n{out}"
            skipped = set(re.findall(r"Stage '([^']+)' didn't change", out))
            assert skipped == set(dvc_yaml["stages"]) - expected, out
        else:
            out = _ok(_run(["dvc", "repro", "--dry"], root, env))
            always = {n for n, st in dvc_yaml["stages"].items() if st.get("always_changed")}
            ran = set(re.findall(r"Running stage '([^']+)'", out)) - always
            assert ran == declaring, (
                f"{key}: dry run plans {sorted(ran)}, expected {sorted(declaring)}")
    finally:
        if key != "evaluate.stride":
            (root / "params.yaml").write_text(text)
    # dry run: restoring the value restores a clean status; real repro: clean at the new value
    assert dvc_status(root, env) == {}


# --- (c) sharing results through a DVC remote ------------------------------------------------

@pytest.mark.slow
@pytest.mark.timeout(580)
def test_push_to_a_shared_remote_and_pull_into_a_fresh_clone(clean_copy,
                                                             tmp_path: Path) -> None:
    """The README's sharing commands: a directory remote, `dvc push` of a clean smoke
    pipeline's outputs (the kill test's copy, after the param tests above left it clean at
    their changed value), a fresh `git clone` and `dvc pull` there, after which `dvc status` is
    clean without recomputing anything (no stage runs: the lock's outputs are in place)."""
    root, env = clean_copy["root"], clean_copy["env"]
    assert dvc_status(root, env) == {}, "the copy is not clean"
    store = tmp_path / "dvc-store"
    git = ["git", "-c", "commit.gpgsign=false"]
    _ok(_run(["dvc", "remote", "add", "-d", "shared", str(store)], root, env))
    _ok(_run(git + ["checkout", "-q", "-b", "shared-results"], root, env))
    # as in the repository: params, dvc.lock and the small report files (cache: false) in git
    _ok(_run(git + ["add", "params.yaml", "dvc.lock", ".dvc/config", "reports"], root, env))
    _ok(_run(git + ["commit", "-q", "-m", "results"], root, env))
    _ok(_run(["dvc", "push"], root, env))
    assert any(store.rglob("*")), "nothing pushed"
    clone = tmp_path / "clone"
    _ok(_run(["git", "clone", "-q", str(root), str(clone)], tmp_path, env))
    assert not (clone / "data" / "processed" / "train.parquet").exists()
    _ok(_run(["dvc", "pull"], clone, env))
    assert (clone / "data" / "processed" / "train.parquet").is_file()
    assert dvc_status(clone, env) == {}
    assert md5_file(clone / "data" / "raw" / "segments.parquet") == md5_file(
        root / "data" / "raw" / "segments.parquet")


def test_the_checks_catch_partial_files_and_non_timing_changes(tmp_path: Path) -> None:
    """The comparisons above can fail: a truncated Parquet/JSON/PNG/safetensors file is not
    valid, and a changed non-timing value is not 'equal up to timing' (JSON, CSV, Markdown),
    while a changed timing value is."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq
    from PIL import Image
    from safetensors.numpy import save_file

    files = {"a.parquet": lambda p: pq.write_table(pa.table({"x": np.arange(1000.0)}), p),
             "a.json": lambda p: p.write_text(json.dumps({"x": list(range(100))})),
             "a.png": lambda p: Image.new("RGB", (64, 64), "red").save(p),
             "a.safetensors": lambda p: save_file({"w": np.ones((50, 50), np.float32)}, str(p))}
    for name, write in files.items():
        p = tmp_path / name
        write(p)
        assert _valid(p) is None, name
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
        assert _valid(p) is not None, f"truncated {name} passes as valid"

    ref = {"a": 1.0, "wall_time_s": 2.0, "m": {"predict_us_per_sample": 3.0, "mse_n": 0.5}}
    path = tmp_path / "m.json"
    path.write_text(json.dumps({**ref, "wall_time_s": 9.0}))
    assert equal_up_to_timing("r/m.json", json.dumps(ref), path) is None
    path.write_text(json.dumps({**ref, "m": {"predict_us_per_sample": 3.0, "mse_n": 0.6}}))
    assert "m.mse_n" in equal_up_to_timing("r/m.json", json.dumps(ref), path)

    csv = "model,MSE (n),predict time (us/sample)\npinn,0.1,7.8\n"
    path = tmp_path / "t.csv"
    path.write_text(csv.replace("7.8", "9.1"))
    assert equal_up_to_timing("r/t.csv", csv, path) is None
    path.write_text(csv.replace("0.1", "0.2"))
    assert equal_up_to_timing("r/t.csv", csv, path) is not None

    md = ("# R\n\n| model | MSE (n) | wall time (s) |\n|---|---|---|\n| pinn | 0.1 | 4.3 |\n\n"
          "| claim | evidence | verdict |\n|---|---|---|\n"
          "| Competitive computation time | PINN 7.8 | holds |\n| PINN beats NN | 0.1 | holds |\n")
    path = tmp_path / "R.md"
    path.write_text(md.replace("| 4.3 |", "|   12.25 |").replace("PINN 7.8 | holds",
                                                                "PINN 99 | fails"))
    assert equal_up_to_timing("r/R.md", md, path) is None
    for change in (("| 0.1 | 4.3", "| 0.2 | 4.3"), ("NN | 0.1 | holds", "NN | 0.1 | fails"),
                   ("# R", "# S")):
        path.write_text(md.replace(*change))
        assert equal_up_to_timing("r/R.md", md, path) is not None, change
    table2 = "| claim | verdict |\n|---|---|\n| x | holds |\n"
    path.write_text(table2.replace("holds", "fails"))
    assert equal_up_to_timing("r/table2.md", table2, path) is not None
