"""Validation of ``params.yaml`` (src/uam_pinn/params.py).

The contract (docs/design.md, params.py docstring): an unknown key, a wrong type or an
out-of-range value stops a stage with a ``ParamsError`` whose message is ONE line naming
the key (its dotted path) and the value.
"""

from __future__ import annotations

import copy
import math
import typing
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from uam_pinn.data.schema import REFERENCES, REGIMES, TURBULENCE_LEVELS
from uam_pinn.pipeline.params import Params, ParamsError, load_params, parse_params

HYP = settings(max_examples=60, deadline=None,
               suppress_health_check=[HealthCheck.function_scoped_fixture])


# --------------------------------------------------------------------------- helpers
def nested(path: str, value: Any, base: dict[str, Any] | None = None) -> dict[str, Any]:
    """``{"a": {"b": value}}`` for ``"a.b"``, merged into a copy of ``base``."""
    raw = copy.deepcopy(base) if base else {}
    node = raw
    *parents, leaf = path.split(".")
    for part in parents:
        node = node.setdefault(part, {})
    node[leaf] = value
    return raw


def error_of(raw: Any) -> str:
    with pytest.raises(ParamsError) as info:
        parse_params(raw, "params.yaml")
    return str(info.value)


def assert_one_line(msg: str) -> None:
    assert msg.strip(), "empty error message"
    assert "\n" not in msg.strip() and "\r" not in msg, f"message is not one line: {msg!r}"


_NO_VALUE = object()


def _shown_forms(value: Any) -> set[str]:
    forms = {str(value), repr(value)}
    if isinstance(value, float):
        forms.add(f"{value:g}")
    if isinstance(value, list):  # a bad element may be reported on its own (key.<index>)
        for item in value:
            forms |= {str(item), repr(item)}
    return forms


def assert_names(msg: str, key: str, value: Any = _NO_VALUE) -> None:
    """One line, naming the dotted key path and (if given) the offending value."""
    assert_one_line(msg)
    assert key in msg, f"key {key!r} not named in {msg!r}"
    if value is not _NO_VALUE:
        assert any(s in msg for s in _shown_forms(value)), f"value {value!r} not shown in {msg!r}"


def leaf_fields(model: type[BaseModel] = Params, prefix: str = "") -> list[tuple[str, Any]]:
    """(dotted path, annotation) of every non-model field, recursively: new sections are
    covered without editing this file."""
    out: list[tuple[str, Any]] = []
    for name, field in model.model_fields.items():
        ann = field.annotation
        path = f"{prefix}{name}"
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out += leaf_fields(ann, path + ".")
        else:
            out.append((path, ann))
    return out


def section_paths(model: type[BaseModel] = Params, prefix: str = "") -> list[str]:
    """Dotted path of every nested section ('' = top level)."""
    out = [prefix.rstrip(".")]
    for name, field in model.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out += section_paths(ann, f"{prefix}{name}.")
    return out


LEAVES = leaf_fields()
INT_LEAVES = [p for p, a in LEAVES if a is int]
FLOAT_LEAVES = [p for p, a in LEAVES if a is float]
BOOL_LEAVES = [p for p, a in LEAVES if a is bool]
#: Lists of names (checked against their allowed values), not of numbers.
NAME_LISTS = {"conflict.models"}
LIST_LEAVES = [p for p, a in LEAVES if typing.get_origin(a) is list and p not in NAME_LISTS]
# Lists whose length is free (a sweep of values): one or three floats are valid there.
FREE_LENGTH_LISTS = {"preprocess.filter.k_sweep", "evaluate.rollout_horizons_s", "forecast.horizons_s",
                     "evaluate.coverage_levels", "forecaster_plan.lookahead_s",
                     "direct.plan_lookahead_s"}
LITERAL_LEAVES = [p for p, a in LEAVES if typing.get_origin(a) is typing.Literal]


# --------------------------------------------------------------------------- happy paths
def test_leaf_discovery_sees_the_simulate_fields() -> None:
    # Guards the generated sweeps below: if discovery broke they would test nothing.
    assert {"base.seed", "simulate.n_segments", "simulate.wind.gusts_max"} <= set(INT_LEAVES)
    assert {"base.dt_s", "simulate.run_duration_s", "simulate.regime_fractions.hover"} <= set(
        FLOAT_LEAVES)
    assert "simulate.sensor_noise.enabled" in BOOL_LEAVES
    assert "simulate.wind.mean_speed_kt" in LIST_LEAVES


def test_defaults_parse_and_are_sane() -> None:
    p = parse_params({})
    assert p == parse_params(None) == Params()
    assert p.base.dt_s == pytest.approx(0.005)  # 200 Hz as GUAM (docs/design.md)
    sim = p.simulate
    assert sim.n_segments >= 1 and sim.n_ood_segments >= 0
    assert 0 < sim.segment_duration_s <= sim.run_duration_s - 1.0
    for fr in (sim.regime_fractions, sim.turbulence_fractions, sim.reference_fractions):
        assert math.isclose(sum(fr.model_dump().values()), 1.0, abs_tol=1e-6)
    assert tuple(sim.regime_fractions.model_dump()) == REGIMES
    assert tuple(sim.turbulence_fractions.model_dump()) == TURBULENCE_LEVELS
    assert tuple(sim.reference_fractions.model_dump()) == REFERENCES
    assert sim.ood.mean_speed_kt[0] > sim.wind.mean_speed_kt[1]


def test_params_are_frozen() -> None:
    p = parse_params({})
    with pytest.raises(Exception):
        p.simulate.n_segments = 5  # type: ignore[misc]


def _leaves_of(raw: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in raw.items():
        if isinstance(v, dict):
            out.update(_leaves_of(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_committed_params_yaml_parses_faithfully(repo_root: Path) -> None:
    path = repo_root / "params.yaml"
    p = load_params(path)
    raw = yaml.safe_load(path.read_text())
    dumped = _leaves_of(p.model_dump())
    # Every value written in the file reaches the stage unchanged (no silent coercion or
    # default winning over the file).
    for key, value in _leaves_of(raw).items():
        assert key in dumped, key
        assert dumped[key] == value, key
        assert isinstance(dumped[key], bool) == isinstance(value, bool), key
    # Stage-relevant values are sane.
    assert p.base.dt_s == pytest.approx(0.005)
    sim = p.simulate
    assert sim.segment_duration_s == pytest.approx(20.0)  # the paper's 20 s windows
    assert sim.n_segments >= 100 and sim.n_ood_segments >= 1
    assert sim.segment_duration_s <= sim.run_duration_s - 1.0
    assert sim.ood.mean_speed_kt[0] > sim.wind.mean_speed_kt[1]
    assert 1 <= sim.workers <= 64 and 1 <= sim.chunk_size


def test_dvc_yaml_params_sections_exist(repo_root: Path) -> None:
    raw = yaml.safe_load((repo_root / "params.yaml").read_text())
    stages = yaml.safe_load((repo_root / "dvc.yaml").read_text())["stages"]
    for name, stage in stages.items():
        for entry in stage.get("params", []):
            section = entry if isinstance(entry, str) else next(iter(entry))
            assert section.split(".")[0] in raw, f"stage {name}: params '{section}' missing"
            assert section.split(".")[0] in Params.model_fields, section


def test_load_params_roundtrip(tmp_path: Path, tiny_params, write_yaml) -> None:
    raw = tiny_params()
    p = load_params(write_yaml(tmp_path / "p.yaml", raw))
    assert p.simulate.n_segments == 6 and p.simulate.run_duration_s == 12.0
    assert p.base.seed == raw["base"]["seed"]


def test_empty_file_gives_defaults(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text("# nothing\n")
    assert load_params(path) == Params()


# --------------------------------------------------------------------------- wrong types
WRONG_TYPES: list[tuple[str, Any]] = (
    [(p, v) for p in INT_LEAVES for v in ("5", 5.0, 2.5, True, [5], None)]
    + [(p, v) for p in FLOAT_LEAVES for v in ("0.5", True, [0.5], None)]
    + [(p, v) for p in BOOL_LEAVES for v in ("yes", "true", 1, 0.0, None)]
    + [(p, v) for p in LIST_LEAVES for v in ("0, 15", 5.0, ["a", "b"], [True, False], None)]
    + [(p, v) for p in LIST_LEAVES if p not in FREE_LENGTH_LISTS
       for v in ([1.0], [1.0, 2.0, 3.0])]
    + [(p, v) for p in LITERAL_LEAVES for v in ("no-such-option", 5, None)]
)


@pytest.mark.parametrize(("key", "value"), WRONG_TYPES, ids=lambda x: repr(x)[:30])
def test_wrong_type_raises_naming_key_and_value(key: str, value: Any) -> None:
    msg = error_of(nested(key, value))
    assert_names(msg, key, value)


@pytest.mark.parametrize("key", INT_LEAVES + FLOAT_LEAVES)
def test_mapping_for_a_scalar_names_key(key: str) -> None:
    # A user who indents the next key under this one gets a dict here.
    assert_names(error_of(nested(key, {"oops": 1})), key)


def test_mapping_for_a_scalar_shows_the_value() -> None:
    assert_names(error_of(nested("simulate.n_segments", {"oops": 1})), "simulate.n_segments",
                 {"oops": 1})


@pytest.mark.parametrize("value", ["5", 5.0, True])
def test_wrong_type_in_yaml_file(tmp_path: Path, value: Any, write_yaml) -> None:
    path = write_yaml(tmp_path / "p.yaml", {"simulate": {"n_segments": value}})
    with pytest.raises(ParamsError) as info:
        load_params(path)
    assert_names(str(info.value), "simulate.n_segments", value)
    assert str(path) in str(info.value)


def test_yaml_1e3_is_not_silently_an_int(tmp_path: Path) -> None:
    # PyYAML reads `1e3` as a string; strict mode must refuse it rather than cast.
    path = tmp_path / "p.yaml"
    path.write_text("simulate:\n  n_segments: 1e3\n")
    with pytest.raises(ParamsError) as info:
        load_params(path)
    assert_names(str(info.value), "simulate.n_segments", "1e3")


# --------------------------------------------------------------------------- negative counts
COUNTS = ["base.seed", "simulate.n_segments", "simulate.n_ood_segments", "simulate.chunk_size",
          "simulate.workers", "simulate.wind.gusts_max"]


@pytest.mark.parametrize("key", COUNTS)
@pytest.mark.parametrize("value", [-1, -1000])
def test_negative_count_raises(key: str, value: int) -> None:
    assert_names(error_of(nested(key, value)), key, value)


@pytest.mark.parametrize(("key", "value"), [
    ("simulate.n_segments", 0), ("simulate.chunk_size", 0), ("simulate.workers", 0),
    ("base.seed", 2**32), ("base.dt_s", 0.0), ("base.dt_s", -0.005),
    ("base.dt_s", 5e-324), ("base.dt_s", 5e-5),
    ("simulate.run_duration_s", 0.0), ("simulate.run_duration_s", -5.0),
    ("simulate.segment_duration_s", 0.0), ("simulate.segment_duration_s", -1.0),
    ("simulate.glitches.rate", -0.1), ("simulate.glitches.magnitude_sigma", 0.0),
    ("simulate.sensor_noise.position_ft", -0.1), ("simulate.ood.turbulence_scale", 1.0),
    ("simulate.ood.turbulence_scale", 0.5), ("simulate.regime_fractions.hover", -0.1),
])
def test_out_of_range_raises(key: str, value: Any) -> None:
    assert_names(error_of(nested(key, value)), key, value)


def test_zero_ood_segments_is_refused() -> None:
    # dvc.yaml declares data/raw/ood.parquet as an output, so the stage must write it.
    assert_names(error_of(nested("simulate.n_ood_segments", 0)), "simulate.n_ood_segments", 0)


# --------------------------------------------------------------------------- NaN / inf
NONFINITE = [float("nan"), float("inf"), float("-inf")]


@pytest.mark.parametrize("key", FLOAT_LEAVES)
@pytest.mark.parametrize("value", NONFINITE, ids=["nan", "inf", "-inf"])
def test_nonfinite_float_raises(key: str, value: float) -> None:
    assert_names(error_of(nested(key, value)), key, value)


@pytest.mark.parametrize("key", LIST_LEAVES)
@pytest.mark.parametrize("index", [0, 1])
@pytest.mark.parametrize("value", NONFINITE, ids=["nan", "inf", "-inf"])
def test_nonfinite_in_range_raises(key: str, index: int, value: float) -> None:
    default = Params().model_dump()
    for part in key.split("."):
        default = default[part]
    bad = list(default)
    bad[index] = value
    assert_names(error_of(nested(key, bad)), key, value)


@pytest.mark.parametrize("text", [".nan", ".inf", "-.inf", ".NaN"])
def test_nonfinite_from_yaml_file(tmp_path: Path, text: str) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(f"simulate:\n  run_duration_s: {text}\n")
    with pytest.raises(ParamsError) as info:
        load_params(path)
    assert_names(str(info.value), "simulate.run_duration_s")
    assert any(s in str(info.value).lower() for s in ("nan", "inf"))


# --------------------------------------------------------------------------- unknown keys
@pytest.mark.parametrize("section", section_paths(), ids=lambda s: s or "<top>")
def test_unknown_key_at_every_level(section: str) -> None:
    key = f"{section}.bogus_key" if section else "bogus_key"
    msg = error_of(nested(key, 1))
    assert_names(msg, key)


@pytest.mark.parametrize(("section", "typo", "meant"), [
    ("", "simualte", "simulate"),
    ("simulate", "n_segmnts", "n_segments"),
    ("simulate.wind", "mean_speed", "mean_speed_kt"),
    ("simulate.ood", "turbulence", "turbulence_scale"),
])
def test_unknown_key_lists_the_allowed_keys(section: str, typo: str, meant: str) -> None:
    key = f"{section}.{typo}" if section else typo
    msg = error_of(nested(key, 1))
    assert_names(msg, key)
    assert meant in msg


@pytest.mark.parametrize(("section", "names", "typo", "meant"), [
    ("simulate.regime_fractions", REGIMES, "hoover", "hover"),
    ("simulate.regime_fractions", REGIMES, "cruse", "cruise"),
    ("simulate.turbulence_fractions", TURBULENCE_LEVELS, "extreme", "severe"),
    ("simulate.turbulence_fractions", TURBULENCE_LEVELS, "strong", "moderate"),
    ("simulate.reference_fractions", REFERENCES, "spline", "bezier"),
])
def test_unknown_category_name_in_fractions(section: str, names: tuple[str, ...], typo: str,
                                             meant: str) -> None:
    # The typo replaces a real name, so the fractions still sum to 1.
    fractions = {n: 1.0 / len(names) for n in names}
    fractions[typo] = fractions.pop(meant)
    msg = error_of(nested(section, fractions))
    assert_names(msg, f"{section}.{typo}")
    for n in names:
        assert n in msg, f"allowed name {n!r} not listed in {msg!r}"


# --------------------------------------------------------------------------- fractions
@pytest.mark.parametrize(("section", "names"), [
    ("simulate.regime_fractions", REGIMES),
    ("simulate.turbulence_fractions", TURBULENCE_LEVELS),
    ("simulate.reference_fractions", REFERENCES),
])
@pytest.mark.parametrize("scale", [0.0, 0.5, 1.1, 2.0])
def test_fractions_not_summing_to_one(section: str, names: tuple[str, ...], scale: float) -> None:
    fractions = {n: scale / len(names) for n in names}
    msg = error_of(nested(section, fractions))
    assert_names(msg, section)
    assert f"{scale:g}" in msg, f"the sum {scale:g} is not shown in {msg!r}"


@pytest.mark.parametrize(("section", "names"), [
    ("simulate.regime_fractions", REGIMES),
    ("simulate.turbulence_fractions", TURBULENCE_LEVELS),
    ("simulate.reference_fractions", REFERENCES),
])
def test_one_category_only_is_allowed(section: str, names: tuple[str, ...]) -> None:
    fractions = {n: 0.0 for n in names}
    fractions[names[-1]] = 1.0
    parsed = parse_params(nested(section, fractions))
    node: Any = parsed
    for part in section.split("."):
        node = getattr(node, part)
    assert node.model_dump() == fractions


# --------------------------------------------------------------------------- cross-field
CROSS_FIELD = [
    # (raw overrides, dotted key, value that must be shown)
    pytest.param(nested("simulate.segment_duration_s", 30.0,
                        nested("simulate.run_duration_s", 20.0)),
                 "simulate.segment_duration_s", 30.0, id="segment-longer-than-run"),
    pytest.param(nested("simulate.segment_duration_s", 20.0,
                        nested("simulate.run_duration_s", 20.0)),
                 "simulate.segment_duration_s", 20.0, id="segment-equal-to-run"),
    pytest.param(nested("simulate.ood.mean_speed_kt", [10.0, 30.0]),
                 "simulate.ood.mean_speed_kt", 10.0, id="ood-wind-overlaps-training"),
    pytest.param(nested("simulate.ood.mean_speed_kt", [15.0, 30.0]),
                 "simulate.ood.mean_speed_kt", 15.0, id="ood-wind-equal-to-training-max"),
    pytest.param(nested("simulate.ood.gust_amplitude_fps", [5.0, 20.0]),
                 "simulate.ood.gust_amplitude_fps", 5.0, id="ood-gusts-below-training"),
    pytest.param(nested("simulate.wind.mean_speed_kt", [15.0, 0.0],
                        nested("simulate.ood.mean_speed_kt", [20.0, 30.0])),
                 "simulate.wind.mean_speed_kt", 15.0, id="reversed-wind-speed"),
    pytest.param(nested("simulate.wind.gust_amplitude_fps", [10.0, 0.0]),
                 "simulate.wind.gust_amplitude_fps", 10.0, id="reversed-gust-amplitude"),
    pytest.param(nested("simulate.wind.gust_duration_s", [5.0, 1.0]),
                 "simulate.wind.gust_duration_s", 5.0, id="reversed-gust-duration"),
    pytest.param(nested("simulate.ood.mean_speed_kt", [30.0, 20.0]),
                 "simulate.ood.mean_speed_kt", 30.0, id="reversed-ood-wind"),
    pytest.param(nested("simulate.ood.gust_amplitude_fps", [20.0, 10.0]),
                 "simulate.ood.gust_amplitude_fps", 20.0, id="reversed-ood-gusts"),
    # the forecasters read forecaster.history_s + history_fit_s of each origin's history
    pytest.param(nested("forecaster.history_fit_s", 0.2, nested("forecast.history_s", 1.1)),
                 "forecast.history_s", 1.1, id="forecast-history-shorter-than-the-fit"),
    pytest.param(nested("forecaster.history_s", 1.8, nested("forecaster.history_fit_s", 0.4)),
                 "forecast.history_s", 2.0, id="forecaster-window-longer-than-forecast"),
    pytest.param(nested("forecaster.history_fit_s", 0.2, nested("encounters.history_s", 1.0)),
                 "encounters.history_s", 1.0, id="encounter-history-shorter-than-the-fit"),
]


@pytest.mark.parametrize(("raw", "key", "value"), CROSS_FIELD)
def test_cross_field_error_is_one_line_naming_leaf_key_and_value(raw, key, value) -> None:
    msg = error_of(raw)
    leaf = key.rsplit(".", 1)[-1]
    assert_names(msg, leaf, value)
    assert key.split(".")[0] in msg


@pytest.mark.parametrize(("raw", "key", "value"), CROSS_FIELD)
def test_cross_field_error_names_dotted_key(raw, key, value) -> None:
    assert_names(error_of(raw), key, value)


def test_cross_field_boundaries_that_are_valid() -> None:
    ok = parse_params(_merge(
        nested("simulate.run_duration_s", 21.0), nested("simulate.segment_duration_s", 20.0),
        nested("simulate.ood.mean_speed_kt", [15.5, 30.0]),
        nested("simulate.ood.gust_amplitude_fps", [10.0, 20.0]),
        nested("forecaster.history_fit_s", 0.2), nested("forecast.history_s", 1.2),
        nested("encounters.history_s", 1.2)))
    assert ok.simulate.segment_duration_s == 20.0
    assert ok.forecast.history_s == 1.2
    assert ok.simulate.ood.mean_speed_kt == [15.5, 30.0]


@pytest.mark.parametrize(("run", "seg", "dt"), [(4.004, 3.004, 0.001), (8.898, 7898 * 0.001, 0.001)])
def test_a_window_of_exactly_run_minus_one_second_passes_despite_binary_rounding(
        run: float, seg: float, dt: float) -> None:
    # 4.004 - 1.0 is 3.0039999999999996 in binary, below the literal 3.004; 7898 steps of
    # 0.001 s are 7.898000000000001, above 8.898 - 1.0 (found by the hypothesis test below).
    assert run - 1.0 < seg  # the case the check must tolerate
    ok = parse_params(_merge(nested("base.dt_s", dt), nested("simulate.run_duration_s", run),
                             nested("simulate.segment_duration_s", seg)))
    assert ok.simulate.segment_duration_s == seg
    bad = error_of(_merge(nested("base.dt_s", dt), nested("simulate.run_duration_s", run),
                          nested("simulate.segment_duration_s", round(seg + dt, 9))))
    assert_names(bad, "simulate.segment_duration_s", round(seg + dt, 9))


def _merge(*raws: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}

    def merge(dst: dict[str, Any], src: dict[str, Any]) -> None:
        for k, v in src.items():
            if isinstance(v, dict):
                merge(dst.setdefault(k, {}), v)
            else:
                dst[k] = v

    for r in raws:
        merge(out, r)
    return out


# --------------------------------------------------------------------------- files
def test_invalid_yaml_gives_params_error(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text("simulate:\n  n_segments: [1\n  workers: 2\n")
    with pytest.raises(ParamsError) as info:
        load_params(path)
    assert_one_line(str(info.value))
    assert str(path) in str(info.value)


def test_tab_indented_yaml_gives_params_error(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text("simulate:\n\tn_segments: 5\n")
    with pytest.raises(ParamsError) as info:
        load_params(path)
    assert_one_line(str(info.value))


def test_missing_file_gives_params_error(tmp_path: Path) -> None:
    path = tmp_path / "nope" / "params.yaml"
    with pytest.raises(ParamsError) as info:
        load_params(path)
    assert_one_line(str(info.value))
    assert str(path) in str(info.value)


@pytest.mark.parametrize("text", ["[1, 2]\n", "just a string\n", "42\n"])
def test_top_level_not_a_mapping(tmp_path: Path, text: str) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(text)
    with pytest.raises(ParamsError) as info:
        load_params(path)
    assert_one_line(str(info.value))


@pytest.mark.parametrize("value", ["x", 5, [1, 2], None])
def test_section_not_a_mapping(value: Any) -> None:
    assert_names(error_of({"simulate": value}), "simulate", value)


def test_directory_instead_of_file_gives_params_error(tmp_path: Path) -> None:
    with pytest.raises(ParamsError):
        load_params(tmp_path)


def test_non_utf8_file_gives_params_error(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_bytes(b"simulate:\n  n_segments: \xff\xfe\n")
    with pytest.raises(ParamsError) as info:
        load_params(path)
    assert str(path) in str(info.value)


# --------------------------------------------------------------------------- properties
@st.composite
def valid_counts_and_durations(draw: st.DrawFn) -> dict[str, Any]:
    # Windows of at least 2 s keep >= 40 samples, so constraints of later stages on the
    # window length in samples (horizon, filter windows) are met.
    # Durations are whole numbers of steps (a rule of Params) and runs at most 600 s.
    dt = draw(st.sampled_from([0.001, 0.002, 0.005, 0.01, 0.02, 0.05]))
    run_steps = draw(st.integers(min_value=int(round(3.0 / dt)), max_value=int(round(600.0 / dt))))
    seg_steps = draw(st.integers(min_value=int(round(2.0 / dt)),
                                 max_value=run_steps - int(round(1.0 / dt))))
    run, seg = run_steps * dt, seg_steps * dt
    return {
        "base": {"seed": draw(st.integers(0, 2**32 - 1)), "dt_s": dt},
        "simulate": {
            "n_segments": draw(st.integers(1, 100_000)),
            "n_ood_segments": draw(st.integers(1, 100_000)),
            "run_duration_s": run,
            "segment_duration_s": seg,
            "chunk_size": draw(st.integers(1, 5000)),
            "workers": draw(st.integers(1, 64)),
            "wind": {"gusts_max": draw(st.integers(0, 10))},
        },
    }


@HYP
@given(raw=valid_counts_and_durations())
def test_any_valid_counts_and_durations_parse(raw: dict[str, Any]) -> None:
    p = parse_params(raw)
    assert _leaves_of(raw).items() <= _leaves_of(p.model_dump()).items()


@HYP
@given(key=st.sampled_from(COUNTS), value=st.integers(max_value=-1))
def test_any_negative_count_fails(key: str, value: int) -> None:
    assert_names(error_of(nested(key, value)), key, value)


@HYP
@given(key=st.sampled_from(INT_LEAVES),
       value=st.floats(allow_nan=False, allow_infinity=False).filter(lambda x: x != int(x)))
def test_any_fractional_float_for_an_int_fails(key: str, value: float) -> None:
    assert_names(error_of(nested(key, value)), key)


@HYP
@given(section=st.sampled_from([("simulate.regime_fractions", REGIMES),
                                ("simulate.turbulence_fractions", TURBULENCE_LEVELS),
                                ("simulate.reference_fractions", REFERENCES)]),
       data=st.data())
def test_any_normalised_fractions_parse(section: tuple[str, tuple[str, ...]],
                                        data: st.DataObject) -> None:
    key, names = section
    weights = data.draw(st.lists(st.floats(0.0, 100.0), min_size=len(names),
                                 max_size=len(names)).filter(lambda w: sum(w) > 1e-3))
    total = sum(weights)
    fractions = dict(zip(names, (w / total for w in weights)))
    parse_params(nested(key, fractions))
    scale = data.draw(st.floats(0.0, 3.0).filter(lambda s: abs(s - 1.0) > 1e-4))
    msg = error_of(nested(key, {k: v * scale for k, v in fractions.items()}))
    assert_names(msg, key)


def test_unknown_model_name_in_a_name_list_raises() -> None:
    assert_names(error_of(nested("conflict.models", ["pinn", "no_such_model"])),
                 "conflict.models", "no_such_model")


@pytest.mark.parametrize("forecaster_on, plan_on", [(False, True), (True, False), (True, True)])
def test_noise_injection_is_set_per_model_with_shared_sigmas(forecaster_on: bool, plan_on: bool) -> None:
    """``forecaster.noise.enabled`` switches the forecaster's noise injection and
    ``forecaster_plan.noise_injection`` the plan model's; both use forecaster.noise's sigmas."""
    from uam_pinn.pipeline.forecaster_config import forecaster_config

    p = parse_params({"forecaster": {"noise": {"enabled": forecaster_on, "position_ft": 0.3}},
                      "forecaster_plan": {"noise_injection": plan_on}})
    own, plan = forecaster_config(p), forecaster_config(p, plan=True)
    assert (own.noise_injection, plan.noise_injection) == (forecaster_on, plan_on)
    assert own.noise == plan.noise and own.noise.position_ft == 0.3
    assert own.feature.plan_lookahead_s == () and plan.feature.plan_lookahead_s


def test_committed_params_switch_noise_injection_off_for_the_forecaster_only(repo_root: Path) -> None:
    """The validation choice of docs/design.md: the forecaster trains without noise injection,
    the plan model with it."""
    p = parse_params(yaml.safe_load((repo_root / "params.yaml").read_text()))
    assert p.forecaster.noise.enabled is False and p.forecaster_plan.noise_injection is True
