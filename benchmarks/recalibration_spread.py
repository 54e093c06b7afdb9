"""How precisely the test split can show the forecasters' 95 % coverage: the recalibrated bands'
per-axis coverage with intervals, and the spread that recalibration itself has.

    python benchmarks/recalibration_spread.py       # ~2 min on 2 cores

The target of the forecaster issue is 95 % coverage per NED axis within [0.93, 0.97] at every
horizon. The test split holds few forecasts at the long horizons (a horizon is scored only where
the segment holds its truth: 15 s only from origins in a segment's first seconds), so a coverage
there is a proportion of a few hundred forecasts, correlated within a segment. This script puts
numbers on that, for the pipeline's two forecasters (``models/forecaster``,
``models/forecaster_plan``), recomputing exactly what the ``forecast`` stage computes (its
origins, seeds, validation-fitted variance factors; the script checks that its test coverages
equal ``reports/metrics/forecast.json``'s):

1. *Test coverage with intervals*: per horizon and axis, the recalibrated coverage and a 95 %
   interval from resampling test segments (``N_BOOT`` resamples), and the number of forecasts.
2. *A perfectly calibrated forecaster on the same origins*: each forecast covered independently
   with probability 0.95, the probability that a cell lands in [0.93, 0.97] (binomial, the
   cell's number of forecasts) and that all cells of a model do; correlation within segments
   only lowers these.
3. *Validation cross-fit*: ``N_SPLITS`` random halvings of the validation segments; the variance
   factors fitted on one half (``evaluation.recalibration.VarianceScale``, as the stage), the
   coverage scored on the other (``evaluation.forecast_metrics.score``, the protocol's rule:
   a diverged forecast is not covered): per cell the 2.5-97.5 % range over the halvings, and
   the share of halvings in which every cell lies in [0.93, 0.97].

Writes ``extra_recalibration_spread.{md,json}`` to ``--out-dir`` (default ``reports/tables``).
Not part of ``dvc repro``; the file says which commit and data it used.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
from scipy.stats import binom

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import provenance  # noqa: E402

from uam_pinn import io
from uam_pinn.evaluation import forecasts as fcs
from uam_pinn.evaluation.forecast_metrics import score
from uam_pinn.evaluation.recalibration import VarianceScale
from uam_pinn.models import kinematic
from uam_pinn.models.forecaster import load_forecaster
from uam_pinn.pipeline.forecast_config import forecast_settings
from uam_pinn.pipeline.params import load_params

ROOT = Path(__file__).resolve().parents[1]
MODELS = {"forecaster": "forecaster (no plan)", "forecaster_plan": "forecaster + flight plan"}
AXES = ("N", "E", "D")
TARGET = (0.93, 0.97)
N_BOOT = 1000
N_SPLITS = 100


def take(fc: kinematic.Forecast, idx: np.ndarray) -> kinematic.Forecast:
    """The forecasts of the origins ``idx``."""
    return kinematic.Forecast(**{f.name: None if getattr(fc, f.name) is None
                                 else getattr(fc, f.name)[idx]
                                 for f in dataclasses.fields(fc)})


@dataclasses.dataclass(frozen=True)
class Scored:
    """What coverage needs of one split's forecasts: per origin and horizon whether each axis
    is covered (the protocol's rule), which horizons are valid, and the origins' segments."""

    covered_axes: np.ndarray  # (N, H, 3) bool
    valid: np.ndarray         # (N, H) bool
    segment_ids: np.ndarray   # (N,)

    @property
    def coverage(self) -> np.ndarray:
        """(H, 3) covered share of the valid forecasts."""
        return self.covered_axes.sum(0) / self.valid.sum(0)[:, None]


def scored(fc: kinematic.Forecast, origins: fcs.OriginSet, cv_err: np.ndarray, envelope,
           level: float) -> Scored:
    s = score(fc, origins.truth[..., 0:3], None, None, cv_err, envelope, origins.segment_ids,
              origins.accel, level)
    return Scored(s.covered_axes & s.valid[..., None], s.valid, s.segment_ids)


def segment_bootstrap(sc: Scored, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """(n_boot, H, 3) coverage of ``n_boot`` resamples of the segments (with replacement):
    each resample weighs a segment's forecasts by how often it was drawn."""
    segs, inv = np.unique(sc.segment_ids, return_inverse=True)
    n_seg = len(segs)
    hit = np.zeros((n_seg, *sc.covered_axes.shape[1:]))
    np.add.at(hit, inv, sc.covered_axes)
    val = np.zeros((n_seg, sc.valid.shape[1]))
    np.add.at(val, inv, sc.valid)
    counts = rng.multinomial(n_seg, np.full(n_seg, 1.0 / n_seg), size=n_boot).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        covered = np.einsum("bs,shk->bhk", counts, hit)
        return covered / np.einsum("bs,sh->bh", counts, val)[..., None]


def calibrated_chance(n: np.ndarray, level: float = 0.95, lo: float = TARGET[0],
                      hi: float = TARGET[1]) -> np.ndarray:
    """Probability that the covered share of ``n`` independent forecasts, each covered with
    probability ``level``, lies in [lo, hi] (binomial; per entry of ``n``)."""
    n = np.asarray(n, dtype=np.int64)
    k_lo = np.ceil(lo * n - 1e-9).astype(np.int64)
    k_hi = np.floor(hi * n + 1e-9).astype(np.int64)
    return binom.cdf(k_hi, n, level) - binom.cdf(k_lo - 1, n, level)


def cross_fit(val_fc: kinematic.Forecast, val: fcs.OriginSet, cv_err: np.ndarray, envelope,
              level: float, n_splits: int, rng: np.random.Generator) -> np.ndarray:
    """(2 n_splits, H, 3) held-out coverage: for each random halving of the validation
    segments, the variance factors fitted on one half and scored on the other, both ways."""
    segs = np.unique(val.segment_ids)
    out = []
    for _ in range(n_splits):
        half = rng.permutation(segs)[: len(segs) // 2]
        a = np.isin(val.segment_ids, half)
        for fit, held in ((a, ~a), (~a, a)):
            fi, hi = np.flatnonzero(fit), np.flatnonzero(held)
            scale = VarianceScale.fit(take(val_fc, fi), val.truth[fi, :, 0:3], level)
            out.append(scored(scale.apply(take(val_fc, hi)), val.take(hi), cv_err[hi],
                              envelope, level).coverage)
    return np.stack(out)


def _cv_error(origins: fcs.OriginSet, settings) -> np.ndarray:
    p = settings.protocol
    cv = kinematic.constant_velocity(origins.history, p.dt_s, p.horizons_s, settings.fit_window_s)
    return np.linalg.norm(cv.pos_mean - origins.truth[..., 0:3], axis=-1)


def model_result(i: int, name: str, model, origins: dict, cv_err: dict, envelope, settings,
                 committed: dict | None) -> dict:
    """One forecaster: its stage forecasts (the stage's seeds), test coverage with intervals,
    the calibrated chance and the validation cross-fit."""
    p, level = settings.protocol, settings.level
    val_fc = fcs.forecaster_forecast(name, model, origins["val"], p,
                                     np.random.default_rng([settings.seed, 0xCA, i]))
    scale = VarianceScale.fit(val_fc, origins["val"].truth[..., 0:3], level)
    test_fc = fcs.forecaster_forecast(name, model, origins["test"], p,
                                      np.random.default_rng([settings.seed, 0xFC, i, 0]))
    test = scored(scale.apply(test_fc), origins["test"], cv_err["test"], envelope, level)
    boot = segment_bootstrap(test, N_BOOT, np.random.default_rng([settings.seed, 0xB0, i]))
    n_h = test.valid.sum(0)
    chance = calibrated_chance(n_h, level)
    cf = cross_fit(val_fc, origins["val"], cv_err["val"], envelope, level, N_SPLITS,
                   np.random.default_rng([settings.seed, 0xCF, i]))
    inside = (cf >= TARGET[0]) & (cf <= TARGET[1])
    out = {
        "n_test_forecasts": n_h.tolist(),
        "n_val_forecasts": np.isfinite(origins["val"].truth[..., 0]).sum(0).tolist(),
        "n_test_segments": int(len(np.unique(test.segment_ids))),
        "n_val_segments": int(len(np.unique(origins["val"].segment_ids))),
        "variance_factor_NED": scale.factor.tolist(),
        "test_coverage": test.coverage.tolist(),
        "test_coverage_lo": np.nanpercentile(boot, 2.5, axis=0).tolist(),
        "test_coverage_hi": np.nanpercentile(boot, 97.5, axis=0).tolist(),
        "calibrated_chance_per_cell": chance.tolist(),
        "calibrated_chance_all_cells": float(np.prod(chance ** 3)),  # 3 axes a horizon
        "crossfit_lo": np.percentile(cf, 2.5, axis=0).tolist(),
        "crossfit_hi": np.percentile(cf, 97.5, axis=0).tolist(),
        "crossfit_share_all_inside": float(np.mean(inside.all(axis=(1, 2)))),
        "crossfit_share_cells_outside": float(1.0 - inside.mean()),
        "test_cells_outside": int(np.sum((test.coverage < TARGET[0]) |
                                         (test.coverage > TARGET[1]))),
    }
    if committed is not None:  # the stage's own numbers: recomputed, they must agree
        out["matches_forecast_json"] = bool(np.allclose(test.coverage, committed, atol=1e-12))
    return out


def _committed(path: Path, name: str, horizons: tuple[float, ...]) -> list | None:
    if not path.is_file():
        return None
    hz = json.loads(path.read_text())["splits"]["test"]["models"].get(name + fcs.RECAL)
    if hz is None:
        return None
    return [hz["horizons"][f"{h:g}"]["coverage"] for h in horizons]


def _c(x: float) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.3f}"


def markdown(result: dict) -> str:
    prov, hz = result["provenance"], result["horizons_s"]
    lines = ["# How precisely the test split shows 95 % coverage", "",
             "The forecast stage's recalibrated bands (variance factors per horizon and NED axis "
             "fitted on validation) scored on test, with what the split's size allows. Built by "
             f"`python benchmarks/recalibration_spread.py` ({prov['when']}, {prov['machine']}; "
             f"commit {prov['commit']}; data md5 "
             + ", ".join(f"{k} {v}" for k, v in prov["data_md5"].items())
             + f"; {prov['seconds']:.0f} s). Target: every cell in "
             f"[{TARGET[0]}, {TARGET[1]}].", ""]
    for name, r in result["models"].items():
        match = r.get("matches_forecast_json")
        lines += [f"## {MODELS[name]}", "",
                  f"{r['n_test_segments']} test segments, {r['n_val_segments']} validation "
                  "segments. Test coverage N / E / D with a 95 % interval from resampling test "
                  f"segments ({N_BOOT}); n: test forecasts at the horizon; 'calibrated': the "
                  "chance that a perfectly calibrated forecaster's cell lands in the target "
                  "with that n (binomial, independent forecasts); 'cross-fit': 2.5-97.5 % "
                  f"range of held-out validation coverage over {N_SPLITS} halvings of the "
                  "validation segments, both ways (factors fitted on one half, scored on the "
                  "other).", "",
                  "| horizon (s) | n | test N | test E | test D | calibrated, per cell | "
                  "cross-fit N | cross-fit E | cross-fit D |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for j, h in enumerate(hz):
            cells = [f"{_c(r['test_coverage'][j][k])} [{_c(r['test_coverage_lo'][j][k])}, "
                     f"{_c(r['test_coverage_hi'][j][k])}]" for k in range(3)]
            cf = [f"{_c(r['crossfit_lo'][j][k])}-{_c(r['crossfit_hi'][j][k])}"
                  for k in range(3)]
            lines.append(f"| {h:g} | {r['n_test_forecasts'][j]} | " + " | ".join(cells)
                         + f" | {r['calibrated_chance_per_cell'][j]:.2f} | "
                         + " | ".join(cf) + " |")
        lines += ["",
                  f"- Test cells outside the target: {r['test_cells_outside']} of {3 * len(hz)}"
                  + ("" if match is None else
                     f" (these coverages {'equal' if match else 'DIFFER FROM'} the forecast "
                     "stage's, `reports/metrics/forecast.json`)") + ".",
                  "- A perfectly calibrated forecaster would have every cell in the target with "
                  f"probability {r['calibrated_chance_all_cells']:.2f} (independent forecasts "
                  "and cells; correlation within segments makes it lower).",
                  f"- Cross-fit on validation: every cell in the target in "
                  f"{r['crossfit_share_all_inside']:.0%} of the halvings; "
                  f"{r['crossfit_share_cells_outside']:.0%} of the cells outside.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    ap.add_argument("--data-dir", type=Path, default=ROOT / "data" / "processed")
    ap.add_argument("--models-dir", type=Path, default=ROOT / "models")
    ap.add_argument("--forecast-json", type=Path,
                    default=ROOT / "reports" / "metrics" / "forecast.json")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "reports" / "tables")
    args = ap.parse_args(argv)
    for s in ("train", "val", "test"):
        if not (args.data_dir / f"{s}.parquet").is_file():
            ap.error(f"{args.data_dir / f'{s}.parquet'} does not exist: run `dvc repro` first")
    t0 = time.perf_counter()
    settings = forecast_settings(load_params(args.params))
    models = {name: load_forecaster(args.models_dir / name) for name in MODELS}
    p = settings.protocol
    n_plan = fcs.plan_samples_needed(models, p)
    origins = {}
    for split in ("val", "test"):
        df = pd.read_parquet(args.data_dir / f"{split}.parquet",
                             columns=list(fcs.FORECAST_COLUMNS))
        origins[split] = fcs.origin_set(df, p, n_plan)
    envelope = fcs.envelope_from(pq.read_table(args.data_dir / "train.parquet",
                                               columns=["u_true", "v_true", "w_true"]
                                               ).to_pandas())
    cv_err = {s: _cv_error(o, settings) for s, o in origins.items()}
    result = {"horizons_s": list(p.horizons_s), "target": list(TARGET), "models": {}}
    for i, name in enumerate(MODELS):
        result["models"][name] = model_result(
            i, name, models[name], origins, cv_err, envelope, settings,
            _committed(args.forecast_json, name, p.horizons_s))
    result["provenance"] = provenance(args.data_dir, ("val", "test"), t0)
    io.write_json(args.out_dir / "extra_recalibration_spread.json", result)
    io.write_text(args.out_dir / "extra_recalibration_spread.md", markdown(result))
    print(f"wrote {args.out_dir / 'extra_recalibration_spread.md'} "
          f"({result['provenance']['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
