"""Comparing two runs of the pipeline on the same code and params: outputs listed in
dvc.lock must have the same md5, except files holding timing values (wall times, predict times,
rates), which must be equal once those values are removed; under ``data/`` and ``models/`` no
exception at all. Used by the fresh-clone test (its recomputed stages against the smoke run) and
the SIGKILL test (the rerun after the kills against the smoke run); the checks themselves are
shown failing in test_reliability.py (``test_the_checks_catch_partial_files_and_non_timing_changes``).
"""

from __future__ import annotations

import io
import json
import re
from pathlib import Path
from typing import Any, Iterator

import pandas as pd
import yaml
from pipeline import output_md5s

#: Metrics keys that measure the machine, not the result: wall times of stages and fits, predict
#: times and per-second rates. They are the only metrics keys that differ between two clean runs
#: (simulate/preprocess/train_pinn wall_time_s, train_pinn member_samples_per_s, train_gmr
#: fit_time_s and <net>.wall_time_s/member_samples_per_s, evaluate <split>.models.<model>.
#: predict_time_s/predict_us_per_sample).
TIMING_KEYS = frozenset({"wall_time_s", "fit_time_s", "predict_time_s", "predict_us_per_sample",
                         "member_samples_per_s",
                         # forecast / conflict / encounters / train_forecaster wall clocks:
                         # "seconds" holds per-model or per-part timings beneath it
                         "seconds", "tune_seconds", "train_s", "sequences_per_s",
                         # train_direct's training rate per model (direct.samples_per_s)
                         "samples_per_s",
                         # the report's headline claim counts include the "competitive
                         # computation time" claim, decided on predict times (TIMING_ROW);
                         # REPORT.md's claims table still guards every other verdict
                         "claims_holds", "claims_does_not_hold", "claims_not_measured"})
#: Table columns (CSV header / Markdown header cell) holding those timings: Table 3's
#: "predict time (us/sample)", REPORT.md's "wall time (s)" and "predict us/sample".
TIMING_COLUMN = re.compile(r"(\btime \((s|us/sample)\)|\bpredict us/sample)$")
#: Table rows built from timings: REPORT.md's "Competitive computation time" claim (its
#: evidence is the predict times, so its text, and possibly its verdict, follows them).
TIMING_ROW = re.compile(r"^competitive computation time$", re.IGNORECASE)
#: Where outputs must be byte-identical between two clean runs, whatever they hold.
STRICT_PREFIXES = ("data/", "models/")


# --- comparing outputs up to timing values ---------------------------------------------------

def _drop_timing(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _drop_timing(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [_drop_timing(v) for v in obj]
    return obj


def _flat(obj: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _flat(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _flat(v, f"{prefix}[{i}]")
    else:
        yield prefix, obj


def json_diff(a: Any, b: Any) -> list[str]:
    fa, fb = dict(_flat(a)), dict(_flat(b))
    missing = "<missing>"
    return sorted(k for k in fa.keys() | fb.keys() if fa.get(k, missing) != fb.get(k, missing))


def _md_without_timing(text: str) -> list[str]:
    """Markdown lines with the timing columns and rows of its tables removed (cells stripped,
    so column widths that follow the timing values do not matter)."""
    lines, header = [], None
    for line in text.splitlines():
        if not line.lstrip().startswith("|"):
            header = None
            lines.append(line)
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if header is None:
            header = cells
        if cells and TIMING_ROW.match(cells[0]):
            continue
        keep = [c for h, c in zip(header, cells) if not TIMING_COLUMN.search(h)]
        lines.append("|".join("---" if set(c) <= set("-:") and c else c for c in keep))
    return lines


def _without_timing(rel: str, text: str) -> Any:
    if rel.endswith(".json"):
        return _drop_timing(json.loads(text))
    if rel.endswith(".csv"):
        df = pd.read_csv(io.StringIO(text))
        return df.drop(columns=[c for c in df.columns if TIMING_COLUMN.search(str(c))]
                       ).to_csv(index=False)
    if rel.endswith(".md"):
        return _md_without_timing(text)
    raise AssertionError(f"{rel}: no timing-free comparison for this kind of file")


def _has_timing(rel: str, text: str) -> bool:
    """Whether the file holds a timing value at all (only then may it differ)."""
    if rel.endswith(".json"):
        return any(part.split("[")[0] in TIMING_KEYS
                   for k, _ in _flat(json.loads(text)) for part in k.split("."))
    first_line = text.splitlines()[0] if text else ""
    cells = [c.strip() for line in text.splitlines() if line.lstrip().startswith("|")
             for c in line.strip().strip("|").split("|")]
    heads = [c.strip() for c in first_line.split(",")] if rel.endswith(".csv") else cells
    return any(TIMING_COLUMN.search(h) for h in heads) or any(TIMING_ROW.match(c) for c in cells)


def equal_up_to_timing(rel: str, ref_text: str | None, path: Path) -> str | None:
    """None if ``path`` equals the reference text once timing values are removed, else why."""
    if ref_text is None or not rel.endswith((".json", ".csv", ".md")):
        return "differs (not a file with timing values)"
    text = path.read_text()
    if not _has_timing(rel, ref_text):
        return "differs and holds no timing value"
    if rel.endswith(".json"):
        keys = json_diff(json.loads(ref_text), json.loads(text))
        bad = [k for k in keys if not any(part.split("[")[0] in TIMING_KEYS
                                          for part in k.split("."))]
        return f"non-timing keys differ: {bad}" if bad else None
    if _without_timing(rel, ref_text) != _without_timing(rel, text):
        return "differs beyond its timing columns/rows"
    return None


def compare_to_snapshot(snapshot: dict[str, Any], root: Path, strict: tuple[str, ...]
                         ) -> tuple[list[str], dict[str, str]]:
    """(problems, {output: 'timing only'}) comparing the copy's dvc.lock outputs with the
    snapshot's: identical md5, or (outside ``strict`` prefixes) equal up to timing values."""
    mine = output_md5s(root)
    problems, timing_only = [], {}
    if set(mine) != set(snapshot["md5"]):
        problems.append(f"output files differ: only in snapshot "
                        f"{sorted(set(snapshot['md5']) - set(mine))}, only here "
                        f"{sorted(set(mine) - set(snapshot['md5']))}")
    for rel in sorted(set(mine) & set(snapshot["md5"])):
        if mine[rel] == snapshot["md5"][rel]:
            continue
        if mine[rel] is None or snapshot["md5"][rel] is None:
            problems.append(f"{rel}: missing in one run")
        elif rel.startswith(strict):
            why = equal_up_to_timing(rel, snapshot["text"].get(rel), root / rel)
            problems.append(f"{rel}: md5 {mine[rel]} != {snapshot['md5'][rel]} "
                            f"({why or 'equal up to timing values'})")
        elif (why := equal_up_to_timing(rel, snapshot["text"].get(rel), root / rel)):
            problems.append(f"{rel}: {why}")
        else:
            timing_only[rel] = "timing only"
    return problems, timing_only


def lock_problems(ref_text: str, root: Path, differing: set[str]) -> list[str]:
    """dvc.lock of the copy vs the reference: same stages, cmds, params, and dep/out hashes
    except for paths that are (or contain) outputs known to differ by timing values only."""
    ref = yaml.safe_load(ref_text)["stages"]
    mine = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    problems = []
    if set(ref) != set(mine):
        return [f"dvc.lock stages {sorted(mine)} != {sorted(ref)}"]
    for name in ref:
        a, b = ref[name], mine[name]
        if a.get("cmd") != b.get("cmd") or a.get("params") != b.get("params"):
            problems.append(f"dvc.lock {name}: cmd or params differ")
        for kind in ("deps", "outs"):
            ha = {e["path"]: e.get("md5") for e in a.get(kind, [])}
            hb = {e["path"]: e.get("md5") for e in b.get(kind, [])}
            for path in ha.keys() | hb.keys():
                if ha.get(path) != hb.get(path) and not any(
                        d == path or d.startswith(path.rstrip("/") + "/") for d in differing):
                    problems.append(f"dvc.lock {name} {kind} {path}: "
                                    f"{hb.get(path)} != {ha.get(path)}")
    return problems
