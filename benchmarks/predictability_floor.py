"""The predictability floor of the test split's forecast origins: how well an oracle that
knows the vehicle, its controller, the flight plan, the mean wind and the past turbulence
exactly can forecast, when only the future turbulence and gusts are unknown.

    python benchmarks/predictability_floor.py                      # ~6 min on 2 cores
    python benchmarks/predictability_floor.py --per-cell 10 --twins 8

For a stratified choice of test segments (``--per-cell`` of each regime x turbulence level,
lowest segment ids first) and the protocol's origins at ``--cuts-s`` seconds into each window, each run is
re-flown by the simulator (its true states must equal the data set's, bit for bit) with
``--twins`` turbulence twins per origin (``sim.twins``): the same past, a fresh future of the
Dryden noise and of the gusts not yet begun. The oracle forecasts the mean of the twins; its
error is |original - twins' mean| x sqrt(K / (K + 1)) (the factor removes the K twins' own
sampling noise from the squared error). The learned forecasters, the IMM (its noise densities
as the forecast stage chose them on validation, ``reports/metrics/forecast.json``) and
constant velocity forecast the same origins from the measured histories, as in the forecast
stage (deterministic mean paths; the medians are of the 3-D position error in ft).

Writes ``extra_predictability.{md,json}`` to ``--out-dir`` (default ``reports/tables``). Not
part of ``dvc repro``; the file says which commit and data it used.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import git_commit, machine, md5  # noqa: E402

from uam_pinn import io
from uam_pinn.evaluation import bootstrap
from uam_pinn.evaluation import forecasts as fcs
from uam_pinn.models import kalman, kinematic
from uam_pinn.models.forecaster import load_forecaster
from uam_pinn.pipeline.forecast_config import forecast_settings
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.sim_config import dataset_config
from uam_pinn.sim.dataset import TRAIN_STREAM, run_specs
from uam_pinn.sim.twins import fly_twins, oracle_error

ROOT = Path(__file__).resolve().parents[1]
MODELS = {"forecaster": "forecaster (no plan)", "forecaster_plan": "forecaster + flight plan"}


def _median(err: np.ndarray) -> list[float | None]:
    out = []
    for col in np.moveaxis(err, -1, 0):
        col = col[np.isfinite(col)]
        out.append(float(np.median(col)) if col.size else None)
    return out


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.3g}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    ap.add_argument("--per-cell", type=int, default=10,
                    help="test segments per regime x turbulence level")
    ap.add_argument("--twins", type=int, default=4, help="turbulence twins per origin (K)")
    ap.add_argument("--cuts-s", default="2,4", help="origins, s into each 20 s window")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "reports" / "tables")
    args = ap.parse_args(argv)
    if args.per_cell < 1 or args.twins < 2:
        ap.error("--per-cell must be >= 1 and --twins >= 2")
    t_start = time.perf_counter()
    params = load_params(args.params)
    settings = forecast_settings(params)
    proto = settings.protocol
    dt, seed = params.base.dt_s, params.base.seed
    cuts_s = [float(x) for x in args.cuts_s.split(",")]
    cut_samples = [int(round(c / dt)) for c in cuts_s]
    hs = list(proto.horizons_s)

    data = ROOT / "data" / "processed"
    test = pd.read_parquet(data / "test.parquet", columns=[*fcs.FORECAST_COLUMNS, "turbulence"])
    labels = test.groupby("segment_id", sort=True)[["regime", "turbulence"]].first()
    chosen = sorted(int(s) for _, cell in labels.groupby(["regime", "turbulence"])
                    for s in cell.index[:args.per_cell])
    frame = test[test["segment_id"].isin(chosen)]

    # The models' forecasts of the protocol's origins at the cuts, from the measured histories.
    models = {name: load_forecaster(ROOT / "models" / name) for name in MODELS}
    origins = fcs.origin_set(frame, proto, fcs.plan_samples_needed(models, proto))
    keep = np.isin(origins.origin_index, cut_samples)
    if not keep.any():
        raise SystemExit(f"--cuts-s {args.cuts_s}: none is a forecast origin of the protocol "
                         f"(every {proto.origin_step_s:g} s once {proto.history_s:g} s of "
                         "history exist)")
    origins = origins.take(np.flatnonzero(keep))
    truth = origins.truth[..., 0:3]
    forecasts = {"constant velocity": kinematic.constant_velocity(
        origins.history, dt, proto.horizons_s, settings.fit_window_s).pos_mean}
    chosen_imm = json.loads((ROOT / "reports/metrics/forecast.json").read_text())[
        "chosen_on_validation"]["imm"]
    imm_cfg = kalman.ImmConfig(rate_hz=settings.imm.rate_hz, q_cv=chosen_imm["q_cv"],
                               q_ca=chosen_imm["q_ca"], q_ct=chosen_imm["q_ct"])
    forecasts["IMM Kalman"] = kalman.imm_forecast(origins.history, dt, proto.horizons_s,
                                                  imm_cfg).pos_mean
    for name, label in MODELS.items():
        m = models[name]
        forecasts[label] = m.rollout(origins.history[:, -m.feature.n_samples:], proto.horizons_s,
                                     sample_aleatoric=False,
                                     flight_plan=origins.plan if m.uses_plan else None
                                     ).mean[..., 0:3]

    # The oracle: the same runs re-flown with turbulence twins at each cut.
    cfg = dataset_config(params.simulate)
    specs = run_specs(cfg, seed, TRAIN_STREAM)
    n_runs = len(chosen) * (1 + len(cut_samples) * args.twins)
    with tqdm(total=n_runs, desc="re-flights", unit="run") as bar:
        flights = fly_twins([specs[s] for s in chosen], cfg, seed, dt, cut_samples, hs,
                            args.twins, progress=bar.update)
    true_cols = [f"{s}_true" for s in ("x", "y", "z")]
    for i, sid in enumerate(chosen):
        rec = frame.loc[frame["segment_id"] == sid, true_cols].to_numpy()
        if not np.array_equal(flights.original[i, :, 0:3], rec):
            raise SystemExit(f"segment {sid}: the re-flown run is not the data set's (simulated "
                             "with other params or code?)")
    row = {sid: i for i, sid in enumerate(chosen)}
    cut_of = {c: j for j, c in enumerate(cut_samples)}
    tw = np.stack([flights.twins[row[s], cut_of[int(o)], :, :, 0:3]
                   for s, o in zip(origins.segment_ids, origins.origin_index)])
    errors = {"oracle (knows plan, vehicle, past turbulence)": oracle_error(truth, tw)}
    for label, pos in forecasts.items():
        errors[label] = np.linalg.norm(pos - truth, axis=-1)
    spread = np.linalg.norm(tw - truth[:, None], axis=-1)  # (N, K, H) twin vs original
    reg = np.asarray(origins.regime).astype(str)
    turb = labels.loc[origins.segment_ids, "turbulence"].to_numpy().astype(str)
    h5 = hs.index(5.0) if 5.0 in hs else len(hs) // 2

    result = {
        "provenance": {"commit": git_commit(dirty=True), "machine": machine(),
                       "test_md5": md5(data / "test.parquet"),
                       "seconds": round(time.perf_counter() - t_start, 1)},
        "settings": {"segments": len(chosen), "per_cell": args.per_cell,
                     "twins": args.twins, "cuts_s": cuts_s, "origins": len(origins),
                     "horizons_s": hs, "twins_diverged": int(flights.twin_diverged.sum())},
        "median_error_ft": {k: _median(v) for k, v in errors.items()},
        "median_twin_distance_ft": _median(spread.reshape(-1, len(hs))),
        "median_error_ft_by_regime_at_5s": {
            r: {k: _median(v[reg == r])[h5] for k, v in errors.items()} for r in sorted(set(reg))},
        "median_error_ft_by_turbulence_at_5s": {
            t: {k: _median(v[turb == t])[h5] for k, v in errors.items()}
            for t in ("none", "light", "moderate", "severe") if (turb == t).any()},
    }
    floor_name = "oracle (knows plan, vehicle, past turbulence)"
    ratios = {k: [bootstrap.paired_ratio_interval(v[:, h], errors[floor_name][:, h],
                                                  origins.segment_ids, n_boot=settings.n_boot,
                                                  seed=seed) for h in range(len(hs))]
              for k, v in errors.items() if k != floor_name}
    result["ratio_to_floor"] = {k: [[iv.estimate, iv.lo, iv.hi] for iv in v]
                                for k, v in ratios.items()}
    lines = [
        "# Predictability floor of the test origins (`benchmarks/predictability_floor.py`)", "",
        f"{result['provenance']['machine']}; commit {result['provenance']['commit']}; "
        f"test.parquet md5 {result['provenance']['test_md5']}; "
        f"{result['provenance']['seconds']:.0f} s", "",
        f"{len(chosen)} test segments ({args.per_cell} per regime x turbulence level), origins at "
        f"{', '.join(f'{c:g}' for c in cuts_s)} s into each window ({len(origins)} origins), "
        f"{args.twins} turbulence twins per origin (same past; fresh Dryden noise and gusts "
        f"after the origin; {result['settings']['twins_diverged']} twins diverged). The oracle "
        "forecasts the twins' mean; its error carries the finite-K factor sqrt(K/(K+1)). "
        "Every re-flown run equals the data set's true states bit for bit. Models: mean paths "
        "from the measured histories, as in the forecast stage; one training seed.", "",
        "Median 3-D position error (ft):", "",
        "| forecast | " + " | ".join(f"{h:g} s" for h in hs) + " |",
        "|---|" + "---|" * len(hs)]
    for k, v in result["median_error_ft"].items():
        lines.append(f"| {k} | " + " | ".join(_fmt(x) for x in v) + " |")
    lines += ["", "Ratio of the median error to the floor's [95 % paired bootstrap interval over "
              "segments]:", "",
              "| forecast | " + " | ".join(f"{h:g} s" for h in hs) + " |",
              "|---|" + "---|" * len(hs)]
    for k, v in ratios.items():
        lines.append(f"| {k} | " + " | ".join(
            f"{iv.estimate:.3g} [{iv.lo:.3g}, {iv.hi:.3g}]" for iv in v) + " |")
    lines += ["", "Median error at 5 s by regime (ft):", "",
              "| regime | " + " | ".join(result["median_error_ft"]) + " |",
              "|---|" + "---|" * len(errors)]
    for r, v in result["median_error_ft_by_regime_at_5s"].items():
        lines.append(f"| {r} | " + " | ".join(_fmt(x) for x in v.values()) + " |")
    lines += ["", "Median error at 5 s by turbulence level (ft; no turbulence: only gusts not yet "
              "begun are unknown):", "",
              "| turbulence | " + " | ".join(result["median_error_ft"]) + " |",
              "|---|" + "---|" * len(errors)]
    for t, v in result["median_error_ft_by_turbulence_at_5s"].items():
        lines.append(f"| {t} | " + " | ".join(_fmt(x) for x in v.values()) + " |")
    lines.append("")
    args.out_dir.mkdir(parents=True, exist_ok=True)
    io.write_json(args.out_dir / "extra_predictability.json", result)
    io.write_text(args.out_dir / "extra_predictability.md", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
