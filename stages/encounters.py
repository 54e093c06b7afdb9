"""DVC stage `encounters`: simulated pairs of aircraft for the conflict-probability scores.

    python stages/encounters.py --params params.yaml --out-dir data/encounters
        --metrics reports/metrics/encounters.json

Writes {encounters,pairs}.parquet (the scored set) and {val_encounters,val_pairs}.parquet (a
separate validation set, another seed stream, on which the conflict stage fits its baselines).
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from uam_pinn import io
from uam_pinn.pipeline import headline, tracking
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import exit_process, run_cli
from uam_pinn.sim.encounters import EncounterConfig, simulate_encounters

STREAMS = {"": 0, "val_": 1}


def configs(params) -> dict[str, EncounterConfig]:
    e = params.encounters
    common = dict(seed=params.base.seed, horizon_s=e.horizon_s, history_s=e.history_s,
                  lead_in_s=e.lead_in_s, dt_s=params.base.dt_s, future_step_s=e.future_step_s,
                  miss_h_ft=e.miss_h_ft, miss_v_ft=e.miss_v_ft, miss_exponent=e.miss_exponent,
                  cpa_time_s=tuple(e.cpa_time_s), wind_speed_kt=tuple(e.wind_speed_kt),
                  manoeuvre_fraction=e.manoeuvre_fraction,
                  regime_fractions=tuple(e.regime_fractions.model_dump().values()),
                  turbulence_fractions=tuple(e.turbulence_fractions.model_dump().values()),
                  separation=tuple((s.h_ft, s.v_ft) for s in e.separation),
                  chunk_pairs=e.chunk_pairs)
    return {"": EncounterConfig(n_pairs=e.n_pairs, stream=0, **common),
            "val_": EncounterConfig(n_pairs=e.n_val_pairs, stream=1, **common)}


def _write_parquet(frame, path: Path) -> None:
    with io.atomic_path(path, suffix=".parquet") as tmp:
        frame.to_parquet(tmp, index=False)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--out-dir", required=True, type=Path)
    ap.add_argument("--metrics", required=True, type=Path)
    args = ap.parse_args(argv)
    params = load_params(args.params)
    cfgs = configs(params)
    with tracking.stage_run("encounters", {"base": params.base, "encounters": params.encounters},
                            required=params.tracking.required) as run:
        metrics = {}
        with ProcessPoolExecutor(params.encounters.workers) as pool:
            for prefix, cfg in cfgs.items():
                t0 = time.perf_counter()
                es = simulate_encounters(cfg, remote=pool.map)
                states, pairs = es.to_frames()
                _write_parquet(states, args.out_dir / f"{prefix}encounters.parquet")
                _write_parquet(pairs, args.out_dir / f"{prefix}pairs.parquet")
                name = prefix.rstrip("_") or "test"
                metrics[name] = {"n_pairs": es.n_pairs,
                                 "n_diverged": int(pairs["diverged"].sum()),
                                 "seconds": time.perf_counter() - t0,
                                 **{f"los_rate_{lv}": float(pairs[f"los_{lv}"].mean())
                                    for lv in es.level_names}}
        io.write_json(args.metrics, metrics)
        # --metrics is reports/metrics/encounters.json: its headline goes to reports/headline
        headline.write_headline(args.metrics.parents[1], "encounters", metrics, run)
        run.log_artifact(args.metrics, "metrics")
    return 0


if __name__ == "__main__":
    exit_process(run_cli(main))
