"""Paper Table 1 and Fig. 8a/8b: configurations queued as DVC experiments, then collected.

    python -m uam_pinn.reporting.table1 run [--jobs 1]    # queue the configurations and run the queue
    python -m uam_pinn.reporting.table1 collect           # write reports/tables/table1.{md,csv,json}
                                                # and reports/figures/fig08{a,b}_*.png

The paper's Table 1 lists four initial runs by dataset size, epochs, learning rate, nodes and
number of models, with the initial and final total loss (ITL, FTL). ``CONFIGS`` runs those four
rows as published (``PAPER_TABLE1``) and, as extras, Table 2's optimal configuration and the
learning rate the paper's text names (1e-5). Each configuration is a ``dvc exp run --queue``
with ``-S`` overrides of params.yaml and the target ``evaluate``, so each configuration runs
the stages Table 1 reads (train_pinn, train_physics_free, and
evaluate; the forecast, conflict and later stages keep the baseline's outputs) and
``dvc exp show`` / the MLflow UI line the runs up. ``collect`` reads ``dvc exp show --json`` and the loss curves committed in each
experiment (``git show <rev>:reports/plots/pinn_loss.csv``). The paper's ITL/FTL are printed
beside ours; the scales differ (our loss is a Gaussian NLL on normalised increments plus the
scaled EoM residual, the paper's an MSE-based total on its own normalisation), so compare the
drop from ITL to FTL, not the values.
"""

from __future__ import annotations

import argparse
import io as _io
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pandas as pd

from uam_pinn import io
from uam_pinn.reporting import paper


def _row(n_segments: int, epochs: int, lr: float, nodes: int, members: int) -> dict[str, Any]:
    # the members split into the default 2 shards when they can (5 members: one shard)
    return {"train.n_segments": n_segments, "train.epochs": epochs, "train.lr": lr,
            "model.hidden": [nodes, nodes], "ensemble.members": members,
            "ensemble.shards": 2 if members % 2 == 0 else 1}


#: The paper's Table 1 as published: name -> (dataset size, epochs, LR, nodes, models, ITL, FTL).
PAPER_TABLE1 = paper.TABLE1
#: name -> params.yaml overrides: the paper's four rows, then the extras (Table 2's optimal
#: configuration, whose total loss the paper gives as 1.4851, and the text's lr 1e-5).
CONFIGS: dict[str, dict[str, Any]] = {
    **{name: _row(*row[:5]) for name, row in PAPER_TABLE1.items()},
    "t1-optimal": _row(1000, 100, 0.005, 128, 50),
    "t1-text-lr": _row(1000, 100, 1e-5, 128, 50),
}
#: Added to every configuration: Table 1 reads no rollout, so its experiments' evaluate stage
#: rolls out only a few whole segments (its one-step scores use every test pair as always).
TABLE1_EVALUATE = {"evaluate.rollout_segments": 4}
INITIAL, OPTIMAL = "t1-initial", "t1-optimal"


def _dvc(args: list[str], cwd: Path) -> str:
    res = subprocess.run(["dvc", *args], cwd=cwd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"dvc {' '.join(args)} failed ({res.returncode}): "
                           f"{(res.stderr or res.stdout).strip().splitlines()[-1:]}")
    return res.stdout


def set_args(overrides: dict[str, Any]) -> list[str]:
    """``-S key=value`` arguments (YAML flow syntax for lists)."""
    out = []
    for key, value in overrides.items():
        text = json.dumps(value) if isinstance(value, list) else str(value)
        out += ["-S", f"{key}={text}"]
    return out


#: The stage a Table 1 experiment runs up to: its ITL/FTL (train_pinn.json) and test errors of
#: the PINN and the physics-free ensemble (evaluate.json) are all Table 1 reads.
TARGET = "evaluate"


def queue(root: Path, configs: dict[str, dict[str, Any]], scale: dict[str, Any] | None = None
          ) -> None:
    """Queue one experiment per configuration (``scale`` adds overrides to all, e.g. tiny
    settings for a test), each running the pipeline up to ``TARGET``."""
    for name, overrides in configs.items():
        _dvc(["exp", "run", "--queue", "-n", name, TARGET,
              *set_args({**overrides, **TABLE1_EVALUATE, **(scale or {})})], root)


def run_queue(root: Path, jobs: int, poll_s: float = 5.0, timeout_s: float = 86400.0) -> None:
    """Start ``jobs`` queue workers and wait until nothing is queued or running."""
    _dvc(["queue", "start", "-j", str(jobs)], root)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = _dvc(["queue", "status"], root)
        if not any(w in status for w in (" Queued", " Running")):
            if " Failed" in status:
                raise RuntimeError(f"some Table 1 experiments failed:\n{status}")
            return
        time.sleep(poll_s)
    raise TimeoutError("Table 1 queue did not finish in time")


def _walk(node: Any):
    """Every (name, rev, data) experiment entry in ``dvc exp show --json`` output."""
    if isinstance(node, dict):
        if "rev" in node and isinstance(node.get("data"), dict):
            yield node.get("name") or node["data"].get("name"), node["rev"], node["data"]
        for value in node.values():
            yield from _walk(value)
    elif isinstance(node, list):
        for value in node:
            yield from _walk(value)


def _get(data: dict, kind: str, file: str) -> dict:
    return ((data.get(kind) or {}).get(file) or {}).get("data") or {}


def collect_rows(root: Path, names: list[str]) -> tuple[list[dict], dict[str, str]]:
    """Table rows and the git rev of each named experiment (the newest of a name)."""
    # --all-commits: the experiments stay visible after later commits on their baseline branch
    shown = json.loads(_dvc(["exp", "show", "--json", "--all-commits"], root))
    found: dict[str, tuple[str, dict]] = {}
    for name, rev, data in _walk(shown):
        if not _get(data, "metrics", "reports/headline/train_pinn.json"):
            continue  # queued, running or failed: no results yet
        if name in names and (name not in found or (data.get("timestamp") or "") >
                              (found[name][1].get("timestamp") or "")):
            found[name] = (rev, data)
    rows, revs = [], {}
    for name in names:
        if name not in found:
            continue
        rev, data = found[name]
        p = _get(data, "params", "params.yaml")
        # the headline metrics files (what `dvc exp show` carries; pipeline.headline)
        pinn = _get(data, "metrics", "reports/headline/train_pinn.json")
        test = _get(data, "metrics", "reports/headline/evaluate.json").get("test") or {}
        rows.append({
            "name": name, "n_segments": p.get("train", {}).get("n_segments"),
            "n_train_pairs": pinn.get("n_pairs"), "epochs": p.get("train", {}).get("epochs"),
            "lr": p.get("train", {}).get("lr"), "nodes": p.get("model", {}).get("hidden"),
            "members": p.get("ensemble", {}).get("members"),
            "lambda": p.get("physics", {}).get("lam"), "ITL": pinn.get("ITL"), "FTL": pinn.get("FTL"),
            "test_mse_n": (test.get("pinn") or {}).get("mse_n"),
            "physics_free_test_mse_n": (test.get("physics_free") or {}).get("mse_n"),
            "wall_time_s": pinn.get("wall_time_s")})
        revs[name] = rev
    return rows, revs


def loss_history(root: Path, rev: str) -> pd.DataFrame:
    text = subprocess.run(["git", "show", f"{rev}:reports/plots/pinn_loss.csv"], cwd=root,
                          capture_output=True, text=True, check=True).stdout
    return pd.read_csv(_io.StringIO(text))


def write(root: Path, rows: list[dict], revs: dict[str, str], reports: Path) -> None:
    """table1.{md,csv,json} and Fig. 8a (initial) / 8b (optimal) loss curves."""
    from uam_pinn.reporting.figures import fig08_loss

    for row in rows:
        published = PAPER_TABLE1.get(row["name"])
        row["row"] = "paper" if published else "extra"
        row["paper_ITL"] = published[5] if published else None
        row["paper_FTL"] = published[6] if published else (
            paper.PAPER["table2"]["final_total_loss"] if row["name"] == OPTIMAL else None)
    frame = pd.DataFrame(rows)
    io.write_text(reports / "tables" / "table1.csv", frame.to_csv(index=False))
    note = ("Table 1 configurations (DVC experiments, `python -m uam_pinn.reporting.table1 run`): "
            "the paper's four rows as published (`row` = paper) and extras. ITL: member-mean "
            "total loss before training; FTL: after the last epoch; paper_ITL / paper_FTL are "
            "the paper's (Table 1; Table 2's total loss for t1-optimal). The scales differ: our "
            "loss is a Gaussian NLL of normalised increments plus the scaled EoM residual, the "
            "paper's an MSE-based total on its own normalisation, so compare how far each "
            "configuration falls, not the values.")
    io.write_text(reports / "tables" / "table1.md",
                  f"{note}\n\n{frame.to_markdown(index=False, floatfmt='.4g')}\n")
    io.write_json(reports / "tables" / "table1.json", {"rows": rows})
    for tag, name, what in (("a", INITIAL, "initial"), ("b", OPTIMAL, "optimised")):
        if name in revs:
            fig = fig08_loss(loss_history(root, revs[name]),
                              f"Fig. 8{tag}: PINN losses, {what} configuration ({name})")
            io.save_figure(fig, reports / "figures" / f"fig08{tag}_{what}.png")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("command", choices=("run", "queue", "collect"))
    ap.add_argument("--jobs", type=int, default=1, help="experiments run in parallel")
    ap.add_argument("--repo", type=Path, default=Path("."))
    ap.add_argument("--reports-dir", type=Path, default=Path("reports"))
    ap.add_argument("--scale", type=json.loads, default=None,
                    help='JSON overrides added to every configuration (e.g. tiny test sizes)')
    ap.add_argument("--configs", default=",".join(CONFIGS),
                    help=f"comma-separated subset of {', '.join(CONFIGS)} (default: all)")
    args = ap.parse_args(argv)
    chosen = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [c for c in chosen if c not in CONFIGS]
    if unknown or not chosen:
        print(f"error: --configs {args.configs!r}: unknown configuration(s) "
              f"{', '.join(unknown) or '(none given)'}; allowed: {', '.join(CONFIGS)}",
              file=sys.stderr)
        return 2
    configs = {c: CONFIGS[c] for c in CONFIGS if c in chosen}
    try:
        if args.command in ("run", "queue"):
            queue(args.repo, configs, args.scale)
        if args.command == "run":
            run_queue(args.repo, args.jobs)
        if args.command in ("run", "collect"):
            rows, revs = collect_rows(args.repo, list(configs))
            if not rows:
                raise RuntimeError("no Table 1 experiments found (run `python -m "
                                   "uam_pinn.reporting.table1 run` first)")
            write(args.repo, rows, revs, args.repo / args.reports_dir)
            print(f"wrote {args.reports_dir / 'tables' / 'table1.md'} ({len(rows)} configurations)")
    except (RuntimeError, TimeoutError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
