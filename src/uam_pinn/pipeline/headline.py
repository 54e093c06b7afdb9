"""Headline metrics: the few numbers per stage that `dvc exp show`, `dvc metrics diff` and the
MLflow runs table should show.

Each stage writes its detailed numbers to ``reports/metrics/<stage>.json`` (a DVC output, read
by the report) and, through :func:`write_headline`, at most :data:`MAX_KEYS` of them to
``reports/headline/<stage>.json`` (declared ``metrics:`` in ``dvc.yaml``). The same numbers are
logged to the stage's MLflow run and to its pipeline parent run with ``/``-grouped keys
(``forecast/test/forecaster/median_ft_5s``), which the MLflow UI groups.

A headline is a list of ``(headline key, detailed key)`` pairs, both ``.``-separated paths; a
detailed key that is missing or not a finite number is left out (a smoke run without a 5 s
horizon has no 5 s error), so a headline never invents a value.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from uam_pinn import io

#: Most keys one headline file may hold.
MAX_KEYS = 20
#: Folder (under the reports folder) of the headline files.
HEADLINE_DIR = "headline"

#: (headline key, detailed key path or a function of the detailed metrics)
Picks = list[tuple[str, "str | Callable[[Mapping[str, Any]], Any]"]]


def _min_of(path: str) -> Callable[[Mapping[str, Any]], Any]:
    """The smallest finite entry of the list at ``path`` (e.g. the worst axis' coverage)."""
    def pick(detailed: Mapping[str, Any]) -> Any:
        values = [v for v in (_lookup(detailed, path) or []) if _number(v) is not None]
        return min(values) if values else None
    return pick


def _sum_over_horizons(path: str) -> Callable[[Mapping[str, Any]], Any]:
    """``n_diverged`` summed over the horizons under ``path``."""
    def pick(detailed: Mapping[str, Any]) -> Any:
        horizons = _lookup(detailed, path)
        if not isinstance(horizons, Mapping):
            return None
        return sum(int(h.get("n_diverged") or 0) for h in horizons.values())
    return pick


def _forecast_picks(detailed: Mapping[str, Any]) -> Picks:
    """20 at most with every model scored: our four forecasters at 5 and 15 s, the baselines
    that matter at 5 s, the raw and recalibrated coverage and the diverged count of the two
    forecasters without the plan, their OOD error at 5 s (the PINN's forecast is in
    forecast.json; its rollouts head ``evaluate``'s headline)."""
    picks: Picks = []
    for name in ("forecaster", "forecaster_plan", "direct", "direct_plan"):
        for h in ("5", "15"):
            picks.append((f"test.{name}.median_ft_{h}s",
                          f"splits.test.models.{name}.horizons.{h}.pos_err_median_ft"))
    for name in ("imm", "constant_velocity", "plan_following"):
        picks.append((f"test.{name}.median_ft_5s",
                      f"splits.test.models.{name}.horizons.5.pos_err_median_ft"))
    for name in ("forecaster", "direct"):
        for shown in (name, name + "_recal"):
            picks.append((f"test.{shown}.min_axis_coverage_5s",
                          _min_of(f"splits.test.models.{shown}.horizons.5.coverage")))
        picks.append((f"test.{name}.diverged",
                      _sum_over_horizons(f"splits.test.models.{name}.horizons")))
        picks.append((f"ood.{name}.median_ft_5s",
                      f"splits.ood.models.{name}.horizons.5.pos_err_median_ft"))
    picks.append(("wall_time_s", "wall_time_s"))
    return picks


def _conflict_picks(detailed: Mapping[str, Any]) -> Picks:
    picks: Picks = []
    for name in ("constant_velocity", "imm", "forecaster", "forecaster_plan", "plan_following"):
        for lv in ("h500_v100", "h2000_v250"):
            picks.append((f"{name}.{lv}.brier", f"models.{name}.{lv}.brier"))
    for lv in ("h500_v100", "h2000_v250"):
        picks.append((f"forecaster_plan.{lv}.roc_auc", f"models.forecaster_plan.{lv}.roc_auc"))
        picks.append((f"forecaster_plan.{lv}.max_reliability_gap",
                      f"models.forecaster_plan.{lv}.max_reliability_gap"))
    picks += [("n_pairs", "n_pairs"), ("wall_time_s", "seconds.total")]
    return picks


def _evaluate_picks(detailed: Mapping[str, Any]) -> Picks:
    picks: Picks = []
    for name in ("pinn", "physics_free"):  # Table 1 (reporting.table1) reads these two
        picks.append((f"test.{name}.mse_n", f"test.models.{name}.point.mse_n"))
    for name in ("pinn", "physics_free", "gmr", "standard_nn"):
        picks.append((f"test.{name}.nll_n", f"test.models.{name}.uncertainty.combined.nll_n"))
        picks.append((f"test.{name}.rollout_median_ft_1s",
                      f"test.models.{name}.rollout.position_error_ft_median.1"))
        picks.append((f"test.{name}.rollout_diverged", f"test.models.{name}.rollout.diverged"))
    for name in ("pinn", "physics_free"):
        picks.append((f"test.{name}.coverage_95", f"test.models.{name}.uncertainty.combined.coverage_95"))
        picks.append((f"test.{name}.rms_trans_residual", f"test.models.{name}.physics.rms_trans"))
    picks.append(("test.constant_velocity.rollout_median_ft_1s",
                  "test.models.constant_velocity.rollout.position_error_ft_median.1"))
    return picks


def _ensemble_picks(prefix: str = "") -> Picks:
    keys = ("ITL", "FTL", "FTL_member_std", "final_data", "final_trans", "final_rot", "n_pairs",
            "wall_time_s")
    return [(k, f"{prefix}{k}") for k in keys]


_STATIC: dict[str, Picks] = {
    "simulate": [(k, k) for k in ("n_segments", "n_diverged", "n_diverged_ood",
                                  "eom_residual_abs_max", "wall_time_s")],
    "preprocess": [(k, k) for k in ("rows_train", "rows_val", "rows_test", "rows_ood",
                                    "n_train_segments", "n_val_segments", "n_test_segments",
                                    "n_ood_segments", "segments_dropped", "segments_dropped_ood",
                                    "wall_time_s")],
    "train_pinn": _ensemble_picks(),
    "train_physics_free": _ensemble_picks(),
    "train_standard_nn": _ensemble_picks(),
    "train_gmr": [(k, k) for k in ("mean_log_likelihood", "n_iter", "n_samples", "fit_time_s")],
    "train_forecaster": [(k, k) for k in ("best_val_nll", "val_mse", "best_epoch", "epochs_run",
                                          "final_train_nll", "train_s")],
    "encounters": [(k, k) for k in ("test.n_pairs", "test.n_diverged", "test.los_rate_h500_v100",
                                    "test.los_rate_h2000_v250", "val.n_pairs", "test.seconds")],
    "register": [("ensemble.registered_version", "registered_version"),
                 ("ensemble.champion_version", "champion_version"),
                 ("ensemble.is_champion", "is_champion"),
                 ("ensemble.promoted", "promoted"), ("ensemble.score", "score"),
                 ("forecaster.registered_version", "forecaster.registered_version"),
                 ("forecaster.champion_version", "forecaster.champion_version"),
                 ("forecaster.is_champion", "forecaster.is_champion"),
                 ("forecaster.promoted", "forecaster.promoted"),
                 ("forecaster.score", "forecaster.score")],
    "report": [(k, k) for k in ("claims_holds", "claims_does_not_hold", "claims_not_measured")],
}
_STATIC["train_forecaster_plan"] = _STATIC["train_forecaster"]
_STATIC["train_direct"] = [(f"{m}.{k}", f"{m}.{k}") for m in ("direct", "direct_plan")
                           for k in ("best_val_nll", "val_mse", "best_epoch", "epochs_run",
                                     "final_train_nll", "train_s")]

_DYNAMIC: dict[str, Callable[[Mapping[str, Any]], Picks]] = {
    "forecast": _forecast_picks, "conflict": _conflict_picks, "evaluate": _evaluate_picks,
}

#: Stages with a headline file.
STAGES = tuple(sorted({*_STATIC, *_DYNAMIC}))


def _lookup(detailed: Mapping[str, Any], path: str) -> Any:
    node: Any = detailed
    for part in _split(path, detailed):
        if isinstance(node, Mapping) and part in node:
            node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            return None
    return node


def _split(path: str, detailed: Mapping[str, Any]) -> list[str]:
    """Split a dotted path; a part may itself hold a dot (horizon ``0.5``): the longest key
    that exists wins."""
    parts, out, node = path.split("."), [], detailed
    i = 0
    while i < len(parts):
        for j in range(len(parts), i, -1):
            key = ".".join(parts[i:j])
            if isinstance(node, Mapping) and key in node:
                out.append(key)
                node = node[key]
                i = j
                break
        else:
            out.append(parts[i])
            node = None
            i += 1
    return out


def _number(value: Any) -> float | None:
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, (int, float)) and math.isfinite(value):
        return float(value)
    return None


def headline(stage: str, detailed: Mapping[str, Any]) -> dict[str, float]:
    """The flat ``{"a.b": number}`` headline of ``stage`` from its detailed metrics.

    Raises:
        ValueError: ``stage`` has no headline definition.
    """
    if stage in _STATIC:
        picks = _STATIC[stage]
    elif stage in _DYNAMIC:
        picks = _DYNAMIC[stage](detailed)
    else:
        raise ValueError(f"headline: no headline for stage {stage!r}; known: {', '.join(STAGES)}")
    out: dict[str, float] = {}
    for key, source in picks:
        value = _number(source(detailed) if callable(source) else _lookup(detailed, source))
        if value is not None:
            out[key] = value
    if len(out) > MAX_KEYS:  # a definition error, not a data error
        raise AssertionError(f"headline of {stage} has {len(out)} keys > {MAX_KEYS}")
    return out


def nest(flat: Mapping[str, float]) -> dict[str, Any]:
    """``{"a.b": 1}`` -> ``{"a": {"b": 1}}`` (how the headline file stores it)."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def mlflow_keys(stage: str, flat: Mapping[str, float]) -> dict[str, float]:
    """MLflow keys under the stage's name, ``forecast/test.imm.median_ft_5s``; ``StageRun``
    groups the dots into ``/`` (``forecast/test/imm/median_ft_5s``)."""
    return {f"{stage}/{k}": v for k, v in flat.items()}


def headline_path(reports_dir: Path, stage: str) -> Path:
    return Path(reports_dir) / HEADLINE_DIR / f"{stage}.json"


def write_headline(reports_dir: Path, stage: str, detailed: Mapping[str, Any],
                   run: Any = None) -> dict[str, float]:
    """Write ``reports_dir/headline/<stage>.json`` (atomically) and log it to ``run`` (a
    ``StageRun`` or ``NullRun``: its own run and its pipeline parent run). Returns the flat
    headline."""
    flat = headline(stage, detailed)
    io.write_json(headline_path(reports_dir, stage), nest(flat))
    if run is not None:
        run.log_headline(mlflow_keys(stage, flat))
    return flat
