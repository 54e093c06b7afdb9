"""Forecast latency: a trained forecaster (multi-step or direct), one history per call, in
process and behind two real servers (loopback HTTP).

    python benchmarks/bench_forecast.py [--model models/forecaster [models/forecaster_plan]
                                        [models/direct]] [--tiny] [--out FILE]

One forecast = one measured history (the model's window, ``feature.n_samples`` at 200 Hz: 401
samples for the default 1.8 s history and its 0.2 s line fit; from
data/processed/test.parquet, an origin every 2 s of the first test segments, cycled) at the
protocol's 6 horizons (params.yaml ``forecast.horizons_s``), every member and sampled path
(``forecast`` defaults); a plan model also gets the flight plan (``ref_*``) of the forecast
window. After a warm-up: p50 / p99 / max of sequential calls (ms), target p99 <= 5 ms; then,
for a model without plan input, the same histories as single-history requests on one
keep-alive connection, end to end, target p99 <= 20 ms, to two servers: the registered pyfunc
model ``uam-pinn-forecaster`` (logged into a throw-away SQLite MLflow DB, served by ``mlflow
models serve --env-manager local``) and ``uam-pinn serve`` of the folder (our own server,
``uam_pinn.serving.server``). The pyfunc takes no flight plan, so a plan model is served by
``uam-pinn serve`` only (its plan in the request's ``"plan"`` table). A direct forecaster's folder (``benchmarks/direct_forecast.py --save-dir``) is
timed the same way.

``--tiny``: an untrained forecaster of the default architecture on synthetic histories (or the
``--model`` folders given), few calls (CI); writes to a temporary file unless ``--out`` is given.
Otherwise the section ``forecast`` of reports/benchmarks.md is replaced.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, scoring_server, uam_pinn_server, update_section  # noqa: E402

from uam_pinn.data.schema import PLAN, STATES
from uam_pinn.models import forecaster as fcm
from uam_pinn.models.forecaster_loading import load_forecaster_folder
from uam_pinn.physics.constants import G_FTPS2
from uam_pinn.serving import forecasts
from uam_pinn.serving import registry as serving

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MODELS = (ROOT / "models/forecaster", ROOT / "models/forecaster_plan")
DEFAULT_DATA = ROOT / "data/processed/test.parquet"
#: Used when params.yaml's ``forecast.horizons_s`` is not 6 horizons (s).
FALLBACK_HORIZONS_S = (0.5, 1.0, 2.0, 5.0, 10.0, 15.0)
#: Seconds between the history origins drawn from each test segment (the protocol's).
ORIGIN_STEP_S = 2.0
#: Most distinct histories (cycled through by the calls).
POOL = 200
TARGET_LOCAL_MS, TARGET_SERVED_MS = 5.0, 20.0
#: The servers timed: ``served(server=key)`` -> the label in the table.
SERVERS = {"mlflow": "`mlflow models serve`", "uam-pinn": "`uam-pinn serve`"}
SAMPLES_PER_MEMBER = inspect.signature(fcm.Forecaster.forecast).parameters[
    "samples_per_member"].default


def protocol_horizons() -> list[float]:
    """params.yaml ``forecast.horizons_s`` (s) if it holds 6 horizons, else the fallback."""
    hz = yaml.safe_load((ROOT / "params.yaml").read_text()).get("forecast", {}).get("horizons_s")
    return [float(h) for h in hz] if hz and len(hz) == 6 else list(FALLBACK_HORIZONS_S)


def split_histories(path: Path, model: fcm.Forecaster, horizons_s: list[float]) -> list[tuple]:
    """Up to ``POOL`` (history (T, 12), plan (P, 7) or None) from the first segments of a
    split: T = the model's window at 200 Hz ending at an origin every ``ORIGIN_STEP_S``; a plan
    model's plan from the origin on, as far as the model reads it (a multi-step model: the
    longest horizon plus its longest lookahead; a direct model: its longest lookahead from the
    origin), held flat past the segment's end (as ``evaluation.forecasts.origin_set``)."""
    f, dt = model.feature, model.feature.dt_s
    n_plan = 0
    if model.uses_plan:
        n_plan = int(f.plan_offsets.max()) + 1
        if isinstance(model, fcm.Forecaster):  # each step reads the plan ahead of itself
            n_plan += round(max(horizons_s) / dt)
    cols = ["segment_id", *STATES, *(PLAN if model.uses_plan else ())]
    parquet, out = pq.ParquetFile(path), []
    for g in range(parquet.num_row_groups):
        frame = parquet.read_row_group(g, columns=cols).to_pandas()
        for _, seg in frame.groupby("segment_id", sort=True):
            meas = seg[list(STATES)].to_numpy(np.float64)
            ref = seg[list(PLAN)].to_numpy(np.float64) if n_plan else None
            for o in range(f.n_samples - 1, len(seg), round(ORIGIN_STEP_S / dt)):
                plan = ref[np.minimum(o + np.arange(n_plan), len(seg) - 1)] if n_plan else None
                out.append((meas[o - f.n_samples + 1:o + 1], plan))
                if len(out) == POOL:
                    return out
    if not out:
        raise ValueError(f"{path}: no segment holds {f.n_samples} samples")
    return out


def turning_histories(n: int, n_samples: int, dt_s: float, seed: int = 0) -> np.ndarray:
    """(n, T, 12) noisy level turns at random speed (30-120 ft/s), rate and heading (tiny)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_samples) * dt_s
    out = []
    for _ in range(n):
        v, om, psi0 = rng.uniform(30, 120), rng.uniform(0.02, 0.2), rng.uniform(-3, 3)
        psi, phi = psi0 + om * t, math.atan(v * om / G_FTPS2)
        x, y = v / om * (np.sin(psi) - np.sin(psi0)), -v / om * (np.cos(psi) - np.cos(psi0))
        s = np.stack([x, y, -300 + 2 * t, v + 0 * t, 0.3 + 0 * t, 2 + 0 * t, 0 * t, 0 * t,
                      om * math.cos(phi) + 0 * t, phi + 0 * t, 0.02 + 0 * t, psi], 1)
        out.append(s + rng.standard_normal(s.shape) * np.repeat([0.1, 0.05, 0.002, 0.001], 3))
    return np.stack(out)


def tiny_forecaster(directory: Path) -> Path:
    """An untrained forecaster of the default architecture (10 members, 128 x 128, kinematic
    prior), normalisation fitted on synthetic turns: the same arithmetic as a trained one."""
    feature = fcm.FeatureConfig(kinematic_prior=True)
    net = fcm.NetworkConfig()
    hist = turning_histories(64, feature.n_samples, feature.dt_s, seed=1)
    buf = torch.from_numpy(fcm.subsample(hist, feature))
    inc = fcm.local_increment(buf[:, -2, :], buf[:, -1, :]).numpy()
    norm = fcm.FeatureNorm.fit(fcm.features(hist, feature), inc)
    return fcm.save_forecaster(directory, fcm.Forecaster(feature, net, fcm.build_head(feature, net),
                                                         norm, {"tiny": True}))


def _timed(call, items: list, warmup: int) -> np.ndarray:
    """Call ``call`` on ``items[:warmup]`` (untimed), then on each item; latencies in ms."""
    for item in items[:warmup]:
        call(item)
    out = []
    for item in items:
        t0 = time.perf_counter()
        call(item)
        out.append(time.perf_counter() - t0)
    return 1e3 * np.array(out)


def _stats(ms: np.ndarray) -> dict:
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max())}


def in_process(model: fcm.Forecaster, pool: list, horizons_s: list[float], n: int,
               warmup: int) -> dict:
    """p50 / p99 / max (ms) of ``n`` sequential ``model.forecast`` calls, one history each."""
    items = [pool[i % len(pool)] for i in range(n)]
    return _stats(_timed(lambda hp: model.forecast(hp[0], horizons_s, flight_plan=hp[1]),
                         items, warmup))


def network_floor(model: fcm.Forecaster, pool: list, n: int, warmup: int) -> dict:
    """p50 (us) of the ensemble network alone on one learned step's input (all members, the
    mean path and the sampled paths of one history), float64 as in a rollout: the part of a step no code
    outside the matrix products can remove. Times the step's real input: the features of the
    first history's buffer, repeated for the paths."""
    head = model._inference_head()
    buf = fcm.subsample(pool[0][0][None], model.feature)  # (1, K, 12)
    pts = None
    if model.uses_plan:
        pts = fcm.plan_points(pool[0][1][None], model.feature, 1)[:, 0]
    feats = (fcm.step_inputs(buf, pts) - model._norm_np[0]) / model._norm_np[1]
    x = torch.from_numpy(np.repeat(feats[None], model.n_members, 0).repeat(
        1 + SAMPLES_PER_MEMBER, 1))  # (M, 1 + S, F): each member's mean path and its samples

    def call(_: int) -> None:
        with torch.no_grad():
            head(x)
    ms = _timed(call, list(range(n)), warmup)
    weights = sum(w.numel() for w in head.body.weights) * 8
    return {"p50_us": 1e3 * float(np.percentile(ms, 50)), "mib": weights / 2 ** 20}


def served(model_dir: Path, pool: list, horizons_s: list[float], n: int, warmup: int,
           server: str = "mlflow") -> dict:
    """p50 / p99 / max (ms) of ``n`` sequential single-history requests, end to end, on one
    keep-alive connection: ``server="mlflow"``: ``models:/uam-pinn-forecaster@champion`` behind
    ``mlflow models serve`` (the folder logged and registered in a throw-away SQLite DB);
    ``server="uam-pinn"``: the folder behind ``uam-pinn serve``. The same JSON bodies (with
    the flight plan as ``"plan"`` for a plan model: ``uam-pinn serve`` only)."""
    def body(hist: np.ndarray, plan: np.ndarray | None) -> str:
        obj = {"dataframe_split": {"columns": list(STATES), "data": hist.tolist()},
               "params": {"horizons_s": horizons_s}}
        if plan is not None:  # a plan model (uam-pinn serve only)
            obj["plan"] = {"dataframe_split": {"columns": list(PLAN), "data": plan.tolist()}}
        return json.dumps(obj)

    bodies = [body(*pool[i % len(pool)]) for i in range(n)]
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "serve.log"
        if server == "uam-pinn":
            up = uam_pinn_server(model_dir, log)
        else:
            uri = f"sqlite:///{tmp}/mlflow.db"
            os.environ["MLFLOW_TRACKING_URI"] = uri
            from mlflow.tracking import MlflowClient

            from uam_pinn.pipeline import tracking

            exp = tracking.ensure_experiment(uri=uri)
            run = MlflowClient(uri).create_run(exp, run_name="bench_forecast").info.run_id
            example = pd.DataFrame(pool[0][0], columns=list(STATES))
            model_uri = forecasts.log_forecaster(run, uri, model_dir, example)
            serving.register_and_promote(model_uri, uri, 0.0, run, kind=serving.FORECASTER)
            up = scoring_server(f"models:/{serving.FORECASTER.name}@{serving.CHAMPION}", uri, log)
        with up as (url, session):
            headers = {"Content-Type": "application/json"}
            answer = session.post(f"{url}/invocations", data=bodies[0], headers=headers)
            answer.raise_for_status()
            if len(answer.json()["predictions"]) != len(horizons_s):
                raise RuntimeError(f"expected {len(horizons_s)} answer rows: {answer.text[:500]}")

            def post(b: str) -> None:
                session.post(f"{url}/invocations", data=b, headers=headers).raise_for_status()

            return _stats(_timed(post, bodies, warmup))


def _verdict(what: str, p99: float, target: float) -> str:
    return (f"{what}: p99 {p99:.2f} ms, target p99 <= {target:g} ms "
            f"{'met' if p99 <= target else 'MISSED'}.")


def _rel(path: Path) -> str:
    """``path`` relative to the repository if inside it."""
    path = path.resolve()
    return str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", type=Path, nargs="+", default=None,
                    help="forecaster folder(s) (default models/forecaster models/forecaster_plan;"
                    " --tiny: an untrained one)")
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="split the histories are "
                    "drawn from (not read for --tiny's untrained model: synthetic turns)")
    ap.add_argument("--tiny", action="store_true")
    ap.add_argument("--out", type=Path, help="default reports/benchmarks.md (--tiny: a temp file)")
    args = ap.parse_args(argv)
    out = args.out or (Path(tempfile.mkdtemp()) / "benchmarks.md" if args.tiny
                       else ROOT / "reports/benchmarks.md")
    n, warmup = (10, 3) if args.tiny else (300, 20)
    hz = protocol_horizons()
    t_start = time.perf_counter()
    rows, verdicts, n_pool = [], [], 0
    with tempfile.TemporaryDirectory() as tmp:
        tiny_model = args.tiny and args.model is None
        folders = [tiny_forecaster(Path(tmp) / "tiny")] if tiny_model else (
            args.model or list(DEFAULT_MODELS))
        for folder in folders:
            if not (folder / "config.json").is_file():
                print(f"error: {folder}: no trained forecaster (run dvc repro first)",
                      file=sys.stderr)
                return 2
            model = load_forecaster_folder(folder)
            multi_step = isinstance(model, fcm.Forecaster)
            if tiny_model:
                pool = [(h, None) for h in turning_histories(POOL, model.feature.n_samples,
                                                              model.feature.dt_s, seed=9)]
            elif not args.data.is_file():
                print(f"error: {args.data}: no test split (dvc pull or dvc repro)",
                      file=sys.stderr)
                return 2
            else:
                pool = split_histories(args.data, model, hz)
            n_pool = max(n_pool, len(pool))
            name = "untrained forecaster" if tiny_model else f"`{_rel(folder)}`"
            local = in_process(model, pool, hz, n, warmup)
            plan = (f" + its flight plan ({pool[0][1].shape[0]} samples)" if model.uses_plan
                    else "")
            rows.append(
                f"| {name}{plan}, in process, p50 / p99 / max over {n} (target p99 <= "
                f"{TARGET_LOCAL_MS:g} ms) | {local['p50']:.2f} / {local['p99']:.2f} / "
                f"{local['max']:.2f} ms |")
            if multi_step:
                steps = math.ceil(max(hz) / model.feature.step_s - 1e-9)
                paths = model.n_members * (1 + SAMPLES_PER_MEMBER)  # + each member's mean path
                floor = network_floor(model, pool, 10 * n, warmup)
                rows += [
                    f"| {name}: work per forecast | history of {model.feature.n_samples} "
                    f"samples ({model.feature.history_s:g} s history + "
                    f"{model.feature.history_fit_s:g} s line fit), then {steps} sequential "
                    f"learned steps of {model.feature.step_s:g} s to {max(hz):g} s, each over "
                    f"{model.n_members} members x (1 mean path + {SAMPLES_PER_MEMBER} samples) "
                    f"= {paths} paths (p50 / steps = {1e3 * local['p50'] / steps:.0f} us) |",
                    f"| {name}: the network alone on one step's {paths} paths (float64 weights "
                    f"{floor['mib']:.1f} MiB), p50; x {steps} steps = the least a forecast can "
                    f"take on this machine with this network | {floor['p50_us']:.0f} us; "
                    f"{steps * floor['p50_us'] / 1e3:.1f} ms |"]
            else:
                rows.append(
                    f"| {name}: work per forecast (direct forecaster) | history of "
                    f"{model.feature.n_samples} samples, then one network call of "
                    f"{model.n_members} members for all {len(model.config.horizons_s)} trained "
                    "horizons |")
            verdicts.append(_verdict(f"{name} in process", local["p99"], TARGET_LOCAL_MS))
            if model.uses_plan:
                rows.append(f"| {name}, served by `mlflow models serve` | not measured: the "
                            "registered pyfunc `uam-pinn-forecaster` takes no flight plan |")
            for server, label in SERVERS.items():
                if model.uses_plan and server == "mlflow":
                    continue
                remote = served(folder, pool, hz, n, warmup, server=server)
                rows += [
                    f"| {name}, served by {label}, one history per request, p50 / p99 / max "
                    f"over {n} (target p99 <= {TARGET_SERVED_MS:g} ms) | {remote['p50']:.2f} / "
                    f"{remote['p99']:.2f} / {remote['max']:.2f} ms |",
                    f"| {name}: ratio of served p50 ({label}) to in-process p50 | "
                    f"{remote['p50'] / local['p50']:.1f}x |"]
                verdicts.append(_verdict(f"{name} served by {label}", remote["p99"],
                                         TARGET_SERVED_MS))
    source = ("synthetic level turns" if tiny_model else
              f"{n_pool} origins (every {ORIGIN_STEP_S:g} s) of the first segments "
              f"of `{_rel(args.data)}`, cycled")
    lines = [
        "## Forecast latency (`benchmarks/bench_forecast.py`)", "",
        f"{machine()}, torch {torch.__version__}, {torch.get_num_threads()} threads"
        + (" (tiny run)" if args.tiny else ""), "",
        f"One forecast: one measured history at 200 Hz ({source}), horizons "
        f"{', '.join(f'{h:g}' for h in hz)} s; sequential calls after {warmup} warm-up calls; "
        "served: `mlflow models serve --env-manager local` of the registered pyfunc, and "
        "`uam-pinn serve` of the folder (our own server: orjson, no table in between), "
        "loopback HTTP, one keep-alive connection, the same JSON `dataframe_split` + "
        "`params.horizons_s` bodies.", "",
        "| measurement | value |", "|---|---|", *rows, "", " ".join(verdicts)]
    update_section(out, "forecast", "\n".join(lines))
    print("\n".join(lines))
    print(f"wrote {out} ({time.perf_counter() - t_start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
