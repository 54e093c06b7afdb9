"""Property-based tests (hypothesis) of params validation and of the equations of motion.

Extends tests/unit/test_params.py and tests/unit/test_physics.py without repeating them:

Params (``uam_pinn.pipeline.params``): any value at any key, any extra key at any level, any whole
section, any file content -> a valid ``Params`` or a ``ParamsError`` whose message is one line
naming a real dotted key, never another exception. Whether a leaf value is acceptable on its
own is decided by an independent oracle (pydantic's ``TypeAdapter`` on the field's declared
type and constraints, strict, no NaN/inf); such a refused value must be named by its own dotted
key. A document that parses reaches the stage unchanged.

Physics (``uam_pinn.physics``): sane finite states, forces and mass properties give finite
derivatives in numpy and torch (float64 and float32) that agree; rotation matrices stay
orthonormal with det +1 in torch too; the gyroscopic and Coriolis terms do no work; NED
acceleration is gravity plus specific force; dynamics do not depend on position or heading and
the position rate turns with the heading; Euler kinematics invert up to close to theta = +-90
deg; random positive-definite inertia tensors are accepted and inverted.

Units: ft, slug, lbf, s, rad; state order x y z u v w p q r phi theta psi.
"""

from __future__ import annotations

import functools
import math
import re
import typing
from pathlib import Path
from typing import Annotated, Any, Iterator

import numpy as np
import pytest
import torch
import yaml
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from pydantic import BaseModel, ConfigDict, TypeAdapter, ValidationError
from test_params import _leaves_of  # noqa: E402  (tests/ is on sys.path under pytest)

from uam_pinn.physics.atmosphere import density
from uam_pinn.physics.eom import (
    RigidBody,
    rotational_dynamics,
    state_derivative,
    translational_dynamics,
)
from uam_pinn.physics.frames import (
    body_rates_from_euler_rates,
    body_to_ned,
    dcm_body_to_ned,
    euler_rates,
    ned_to_body,
)
from uam_pinn.pipeline.params import Params, ParamsError, load_params, parse_params

HYP = settings(max_examples=100, deadline=None, database=None,
               suppress_health_check=[HealthCheck.function_scoped_fixture,
                                      HealthCheck.too_slow])


# =========================================================================== params
def _walk(model: type[BaseModel] = Params, prefix: str = "") -> Iterator[tuple[str, Any, Any]]:
    for name, field in model.model_fields.items():
        path = f"{prefix}{name}"
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield path, ann, None
            yield from _walk(ann, path + ".")
        else:
            yield path, ann, field


SECTIONS = [""] + [p for p, a, f in _walk() if f is None]
LEAVES = {p: f for p, a, f in _walk() if f is not None}
SECTION_MODELS = {"": Params, **{p: a for p, a, f in _walk() if f is None}}
ALL_PATHS = set(SECTIONS[1:]) | set(LEAVES)


@functools.lru_cache(maxsize=None)
def leaf_oracle(path: str) -> TypeAdapter:
    """The leaf's declared type and constraints on their own (strict, finite), from the field
    declaration, not from parse_params."""
    field = LEAVES[path]
    ann = Annotated[(field.annotation, *field.metadata)] if field.metadata else field.annotation
    return TypeAdapter(ann, config=ConfigDict(strict=True, allow_inf_nan=False))


def acceptable_alone(path: str, value: Any) -> bool:
    try:
        leaf_oracle(path).validate_python(value)
        return True
    except ValidationError:
        return False


def nested(path: str, value: Any) -> dict[str, Any]:
    raw: dict[str, Any] = {}
    node = raw
    *parents, leaf = path.split(".")
    for part in parents:
        node = node.setdefault(part, {})
    node[leaf] = value
    return raw


#: Characters str.splitlines() breaks on; keys holding them are a known, separate bug (below).
LINE_BREAKS = "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"
one_line_text = st.text(st.characters(blacklist_characters=LINE_BREAKS,
                                      blacklist_categories=("Cs",)), max_size=12)
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(), st.integers(-10, 10**6),
    st.integers(min_value=2**63, max_value=10**400) | st.integers(max_value=-(2**63)),
    st.floats(), st.floats(-1e3, 1e3), st.sampled_from([float("nan"), float("inf"), -0.0]),
    st.text(max_size=12),  # values may hold line breaks: messages show them escaped (repr)
    st.sampled_from(["local", "ray", "auto", "relu", "delta", "nll", "jvp", "cpu", "5", "1e3",
                     "0.5", "true", "yes", "none", "ray://h:10001", "127.0.0.1:6379"]))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(one_line_text, inner, max_size=3), max_leaves=8)


def real_paths_named(msg: str) -> set[str]:
    """Dotted keys of Params the message names (a trailing list index like ``.0`` dropped)."""
    found = set()
    for token in re.findall(r"[A-Za-z_]\w*(?:\.\w+)*", msg):
        token = re.sub(r"(\.\d+)+$", "", token)
        if token in ALL_PATHS:
            found.add(token)
    return found


def parse_or_error(raw: Any) -> Params | str:
    """parse_params(raw) or its ParamsError message; any other exception fails the test."""
    try:
        return parse_params(raw, "params.yaml")
    except ParamsError as err:
        msg = str(err)
        assert msg.strip() and len(msg.splitlines()) == 1, f"not one line: {msg!r}"
        assert msg.startswith("params.yaml: "), msg
        return msg


def test_oracle_agrees_with_defaults_and_refuses_junk() -> None:
    # guards the oracle: every default is acceptable, junk is not (so the property has teeth)
    defaults = Params().model_dump()
    for path in LEAVES:
        node: Any = defaults
        for part in path.split("."):
            node = node[part]
        assert acceptable_alone(path, node), path
        assert not acceptable_alone(path, {"junk": object()}), path
    assert len(LEAVES) > 60 and "simulate.wind.mean_speed_kt" in LEAVES


@HYP
@given(path=st.sampled_from(sorted(LEAVES)), value=values)
def test_any_value_at_any_key(path: str, value: Any) -> None:
    out = parse_or_error(nested(path, value))
    if isinstance(out, Params):
        assert acceptable_alone(path, value), f"{path} = {value!r} accepted against its type"
        node: Any = out
        for part in path.split("."):
            node = getattr(node, part)
        assert node == value and type(node) is type(value) or (
            isinstance(node, float) and isinstance(value, int) and not isinstance(value, bool)
            and node == value), (path, value, node)
    elif not acceptable_alone(path, value):
        assert path in out, f"{path} = {value!r}: message does not name the key: {out}"
    else:  # acceptable alone, refused with the rest (a cross-field rule): names a real key
        assert real_paths_named(out), out


@HYP
@given(section=st.sampled_from(SECTIONS),
       key=one_line_text | st.integers() | st.none() | st.booleans() | st.floats(),
       value=values)
def test_any_extra_key_at_any_level_is_refused(section: str, key: Any, value: Any) -> None:
    assume(key not in SECTION_MODELS[section].model_fields)
    raw = nested(section, {key: value}) if section else {key: value}
    out = parse_or_error(raw)
    assert isinstance(out, str), f"extra key {key!r} in {section or 'top level'} accepted"
    if isinstance(key, str):
        where = f"{section}.{key}" if section else key
        assert f"unknown key {where!r}" in out, out
        for allowed in SECTION_MODELS[section].model_fields:  # what is allowed is listed
            assert allowed in out, (allowed, out)
    else:
        assert section in out and str(key) in out, out


@st.composite
def section_contents(draw: st.DrawFn) -> tuple[str, dict[str, Any]]:
    section = draw(st.sampled_from(SECTIONS[1:]))
    names = list(SECTION_MODELS[section].model_fields)
    keys = draw(st.lists(st.sampled_from(names) | one_line_text, max_size=4, unique=True))
    return section, {k: draw(values) for k in keys}


@HYP
@given(section_contents())
def test_any_section_content(case: tuple[str, dict[str, Any]]) -> None:
    section, content = case
    out = parse_or_error(nested(section, content))
    if isinstance(out, str):  # names a real key (cross-section rules may name another one)
        assert real_paths_named(out) or (
            "unknown key " in out and f"{section}." in out.split("unknown key ", 1)[1]), out


@HYP
@given(text=st.text(max_size=200) | st.builds(
    lambda d: yaml.safe_dump(d), st.dictionaries(one_line_text | st.sampled_from(SECTIONS[1:4]),
                                                 values, max_size=4)))
def test_any_file_content_gives_params_or_params_error(tmp_path: Path, text: str) -> None:
    path = tmp_path / "params.yaml"
    path.write_text(text, encoding="utf-8")
    try:
        load_params(path)
    except ParamsError as err:
        assert len(str(err).splitlines()) == 1 and str(err).startswith(str(path)), str(err)


@HYP
@given(data=st.binary(max_size=200))
def test_any_bytes_give_params_or_params_error(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "params.yaml"
    path.write_bytes(data)
    try:
        load_params(path)
    except ParamsError as err:
        assert len(str(err).splitlines()) == 1 and str(err).startswith(str(path)), str(err)


@HYP
@given(picks=st.lists(st.sampled_from(sorted(LEAVES)), min_size=1, max_size=6, unique=True),
       data=st.data())
def test_a_file_that_parses_reaches_the_stage_unchanged(tmp_path: Path, picks: list[str],
                                                         data: st.DataObject) -> None:
    """Several keys set to values of their own type within their declared bounds, written as
    YAML: either parsed with every value unchanged (no coercion, no default winning), or
    refused by a cross-field rule naming a real key."""
    raw: dict[str, Any] = {}
    for path in picks:
        value = data.draw(own_type_values(path), label=path)
        node = raw
        *parents, leaf = path.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(raw), encoding="utf-8")
    try:
        parsed = load_params(path)
    except ParamsError as err:  # a cross-field rule: names a real key
        assert real_paths_named(str(err)), str(err)
        return
    dumped = _leaves_of(parsed.model_dump())
    for key, value in _leaves_of(raw).items():
        assert dumped[key] == value and isinstance(dumped[key], bool) == isinstance(value, bool), \
            (key, value, dumped[key])


def _bounds(field: Any) -> tuple[float | None, float | None]:
    lo = hi = None
    for m in field.metadata:
        lo = getattr(m, "ge", None) if getattr(m, "ge", None) is not None else (
            getattr(m, "gt", None) if getattr(m, "gt", None) is not None else lo)
        hi = getattr(m, "le", None) if getattr(m, "le", None) is not None else (
            getattr(m, "lt", None) if getattr(m, "lt", None) is not None else hi)
    return lo, hi


def own_type_values(path: str) -> st.SearchStrategy:
    """Values of a leaf's declared type within its declared bounds (checked by the oracle)."""
    field = LEAVES[path]
    ann, default = field.annotation, field.default
    if typing.get_origin(ann) is typing.Literal:
        strat: st.SearchStrategy = st.sampled_from(typing.get_args(ann))
    elif ann is bool:
        strat = st.booleans()
    elif ann in (int, float):
        lo, hi = _bounds(field)
        lo = 0 if lo is None else lo
        hi = max(2 * default + 2, lo + 2) if hi is None else min(hi, max(10 * default + 10, lo + 2))
        strat = (st.integers(int(math.ceil(lo)), int(hi)) if ann is int
                 else st.floats(float(lo), float(hi)))
    elif path.endswith("ray_address"):
        strat = st.sampled_from([None, "auto", "ray://head:10001", "10.0.0.1:6379"])
    elif default and all(hasattr(x, "model_dump") for x in default):  # a list of sections
        strat = st.floats(0.5, 1.0).map(lambda k, d=default: [
            {key: v * k for key, v in x.model_dump().items()} for x in d])
    elif default and all(isinstance(x, str) for x in default):  # a list of names
        names = typing.get_args(typing.get_args(ann)[0]) or tuple(default)
        strat = st.lists(st.sampled_from(names), min_size=1, max_size=len(names), unique=True)
    else:  # lists: the default, or the default scaled (ranges stay ordered, bounds kept)
        strat = st.floats(0.5, 1.0).map(
            lambda k, d=default: [type(x)(x * k) if not isinstance(x, bool) else x for x in d])
    return strat.filter(lambda v: acceptable_alone(path, v))


# --- bugs the properties above found (fixed in params.py) ---------------------------------
@pytest.mark.parametrize("key", ["a\nb", "n_segments\r", "x\u2028y"])
def test_unknown_key_with_a_line_break_is_one_line(key: str) -> None:
    out = parse_or_error({"simulate": {key: 1}})
    assert isinstance(out, str)


def test_yaml_complex_key_gives_params_error(tmp_path: Path) -> None:
    path = tmp_path / "params.yaml"
    path.write_text("? [1, 2]\n: 3\n")
    with pytest.raises(ParamsError):
        load_params(path)


# =========================================================================== physics
G = 32.174
sane_angle = st.floats(-4 * math.pi, 4 * math.pi)
any_finite = st.floats(allow_nan=False, allow_infinity=False)
theta_sane = st.floats(-math.radians(89.0), math.radians(89.0))


@st.composite
def rigid_bodies(draw: st.DrawFn) -> RigidBody:
    """Mass 1..1e4 slug, principal moments 10..1e6 slug ft^2, |Ixz| < 0.9 sqrt(Ixx Izz)."""
    mass = draw(st.floats(1.0, 1e4))
    ixx, iyy, izz = (draw(st.floats(10.0, 1e6)) for _ in range(3))
    ixz = draw(st.floats(-0.9, 0.9)) * math.sqrt(ixx * izz)
    return RigidBody.from_principal(mass, ixx, iyy, izz, ixz)


#: Half-widths of the sampled ranges: position +-1e5 ft, velocity +-500 ft/s, rates +-10 rad/s,
#: roll and heading +-4 pi, pitch +-89 deg; forces +-1e5 lbf, moments +-1e6 ft lbf.
_HALF = np.array([1e5] * 3 + [500.0] * 3 + [10.0] * 3
                 + [4 * math.pi, math.radians(89.0), 4 * math.pi] + [1e5] * 3 + [1e6] * 3)


def states_and_loads(n: int = 4) -> st.SearchStrategy[tuple[np.ndarray, np.ndarray]]:
    """n states in (and beyond) GUAM's ranges with their forces and moments."""
    unit = hnp.arrays(np.float64, (n, 18), elements=st.floats(-1.0, 1.0))
    return unit.map(lambda u: ((u * _HALF)[:, :12].copy(), (u * _HALF)[:, 12:].copy()))


def dcm(phi: Any, theta: Any, psi: Any) -> Any:
    c = dcm_body_to_ned(phi, theta, psi)
    if isinstance(phi, torch.Tensor):
        return torch.stack([torch.stack(row, -1) for row in c], -2)
    return np.array(c, dtype=float)


def assert_within(err: np.ndarray, tol: np.ndarray | float) -> None:
    err, tol = np.broadcast_arrays(np.asarray(err, float), np.asarray(tol, float))
    bad = ~(err <= tol)
    assert not bad.any(), (f"{int(bad.sum())} entries beyond tolerance, e.g. {err[bad][:3]} > "
                           f"{tol[bad][:3]}")


def _abs_rowsum(m: tuple[tuple[float, ...], ...]) -> float:
    return float(np.abs(np.array(m)).sum(axis=1).max())


def rounding_bound(s: np.ndarray, fm: np.ndarray, body: RigidBody) -> np.ndarray:
    """(n, 12) bound on the size of the terms summed in each derivative (round-off scale)."""
    v, w = np.abs(s[:, 3:6]).sum(1), np.abs(s[:, 6:9]).sum(1)
    sec = 1.0 / np.cos(s[:, 10])
    pos = 3 * v
    vel = 2 * v * w + body.g + np.abs(fm[:, :3]).sum(1) / body.mass
    rate = _abs_rowsum(body.inertia_inv) * (np.abs(fm[:, 3:]).sum(1)
                                            + 2 * w * _abs_rowsum(body.inertia) * w)
    att = w * (1 + 2 * sec)
    return np.repeat(np.stack([pos, vel, rate, att], 1), 3, axis=1)


@HYP
@given(states_and_loads(), rigid_bodies())
def test_state_derivative_finite_and_backends_agree(case, body: RigidBody) -> None:
    s, fm = case
    d = state_derivative(s, fm, body)
    assert d.shape == (4, 12) and np.isfinite(d).all()
    bound = rounding_bound(s, fm, body)
    d64 = state_derivative(torch.from_numpy(s), torch.from_numpy(fm), body)
    assert d64.dtype == torch.float64
    assert_within(np.abs(d64.numpy() - d), 1e-13 * bound + 1e-300)
    # float32 against float64 on the same (rounded) inputs: within float32 round-off
    s32, fm32 = torch.from_numpy(s).float(), torch.from_numpy(fm).float()
    d32 = state_derivative(s32, fm32, body)
    assert d32.dtype == torch.float32 and torch.isfinite(d32).all()
    ref = state_derivative(s32.double().numpy(), fm32.double().numpy(), body)
    assert_within(np.abs(d32.double().numpy() - ref), 1e-5 * bound + 1e-30)  # + subnormals


@HYP
@given(any_finite, any_finite, any_finite)
def test_torch_dcm_orthonormal_and_equal_to_numpy(phi: float, theta: float, psi: float) -> None:
    fits32 = all(abs(a) < float(torch.finfo(torch.float32).max) for a in (phi, theta, psi))
    for dtype, tol in ((torch.float64, 1e-12), (torch.float32, 1e-5))[:2 if fits32 else 1]:
        c = dcm(*(torch.tensor(a, dtype=dtype) for a in (phi, theta, psi)))
        assert torch.isfinite(c).all()
        eye = c @ c.T
        assert torch.allclose(eye, torch.eye(3, dtype=dtype), atol=tol), eye
        assert abs(float(torch.linalg.det(c.double())) - 1.0) < 10 * tol
    np.testing.assert_allclose(dcm(*(torch.tensor(a, dtype=torch.float64)
                                     for a in (phi, theta, psi))).numpy(), dcm(phi, theta, psi),
                               rtol=0, atol=1e-12)


@HYP
@given(st.lists(st.tuples(sane_angle, sane_angle, sane_angle), min_size=1, max_size=5))
def test_batched_dcm_is_orthonormal_per_row_and_rotations_keep_length(angles) -> None:
    a = np.array(angles)
    c = dcm(a[:, 0], a[:, 1], a[:, 2])  # (3, 3, n) nested lists -> array
    c = np.moveaxis(c, -1, 0)
    np.testing.assert_allclose(c @ np.swapaxes(c, 1, 2), np.broadcast_to(np.eye(3), c.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(c), 1.0, atol=1e-12)
    v = np.random.default_rng(len(angles)).normal(size=(len(a), 3)) * 100
    vt = torch.from_numpy(v)
    at = torch.from_numpy(a)
    rot = body_to_ned(vt, at[:, 0], at[:, 1], at[:, 2])
    np.testing.assert_allclose(rot.norm(dim=-1).numpy(), np.linalg.norm(v, axis=-1), rtol=1e-12)
    np.testing.assert_allclose(ned_to_body(rot, at[:, 0], at[:, 1], at[:, 2]).numpy(), v,
                               atol=1e-10)


@HYP
@given(states_and_loads(), rigid_bodies())
def test_gyroscopic_and_coriolis_terms_do_no_work(case, body: RigidBody) -> None:
    """omega . I omega_dot = omega . M (d/dt of rotational energy is the moment's power) and
    v . v_dot = v . (g_body + F/m) (omega x v is perpendicular to v)."""
    s, fm = case
    w = s[:, 6:9]
    inertia = np.array(body.inertia)
    w_dot = rotational_dynamics(s, fm[:, 3:], body)
    power = np.einsum("ni,ni->n", w, w_dot @ inertia.T)
    expect = np.einsum("ni,ni->n", w, fm[:, 3:])
    # I (I^-1 x) = x up to cond(I) round-off; x = M - omega x I omega
    wn = np.abs(w).sum(1)
    x = np.abs(fm[:, 3:]).sum(1) + wn * np.abs(w @ inertia.T).sum(1)
    assert_within(np.abs(power - expect),
                                 1e-14 * np.linalg.cond(inertia) * wn * x + 1e-12)
    v = s[:, 3:6]
    v_dot = translational_dynamics(s, fm[:, :3], body)
    g_body = ned_to_body(np.broadcast_to([0.0, 0.0, body.g], v.shape), s[:, 9], s[:, 10], s[:, 11])
    lhs = np.einsum("ni,ni->n", v, v_dot)
    rhs = np.einsum("ni,ni->n", v, g_body + fm[:, :3] / body.mass)
    cor = np.abs(v).sum(1) * np.abs(w).sum(1) * np.abs(v).sum(1)
    assert_within(np.abs(lhs - rhs), 1e-13 * (cor + np.abs(v).sum(1) * (
        body.g + np.abs(fm[:, :3]).sum(1) / body.mass)) + 1e-12)


@HYP
@given(states_and_loads(), rigid_bodies())
def test_ned_acceleration_is_gravity_plus_specific_force(case, body: RigidBody) -> None:
    """d/dt (C v) = C (v_dot + omega x v) = [0, 0, g] + C F / m for every state."""
    s, fm = case
    v_dot = translational_dynamics(s, fm[:, :3], body)
    for i in range(len(s)):
        c = dcm(*s[i, 9:])
        acc = c @ (v_dot[i] + np.cross(s[i, 6:9], s[i, 3:6]))
        want = np.array([0.0, 0.0, body.g]) + c @ fm[i, :3] / body.mass
        scale = np.abs(s[i, 6:9]).sum() * np.abs(s[i, 3:6]).sum() + np.abs(want).sum()
        np.testing.assert_allclose(acc, want, rtol=0, atol=1e-12 * scale + 1e-12)


def _rz(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


@HYP
@given(states_and_loads(), rigid_bodies(), st.floats(-10.0, 10.0),
       st.tuples(*(st.floats(-1e5, 1e5),) * 3))
def test_dynamics_ignore_position_and_heading(case, body: RigidBody, dpsi: float,
                                             shift: tuple[float, float, float]) -> None:
    """Flat earth, no wind in the EoM: moving the vehicle or turning its heading by dpsi changes
    no acceleration or Euler rate, and turns the NED velocity by Rz(dpsi)."""
    s, fm = case
    d = state_derivative(s, fm, body)
    moved = s.copy()
    moved[:, :3] += shift
    moved[:, 11] += dpsi
    d2 = state_derivative(moved, fm, body)
    np.testing.assert_allclose(d2[:, 3:], d[:, 3:], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(d2[:, :3], d[:, :3] @ _rz(dpsi).T, rtol=0,
                               atol=1e-10 * (1 + np.abs(s[:, 3:6]).sum()))


@HYP
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5), sane_angle,
       st.floats(-math.radians(89.9), math.radians(89.9)))
def test_euler_kinematics_invertible_near_the_singularity_in_both_backends(p, q, r, phi,
                                                                           theta) -> None:
    """Body rates -> Euler rates -> body rates is the identity for |theta| < 90 deg; the error
    grows like 1/cos(theta) (condition of the map), and torch gives numpy's numbers."""
    e = euler_rates(p, q, r, phi, theta)
    assert all(math.isfinite(x) for x in e)
    back = body_rates_from_euler_rates(*e, phi, theta)
    cond = 1.0 / math.cos(theta)
    np.testing.assert_allclose(back, (p, q, r), rtol=0, atol=1e-13 * cond * (1 + abs(p) + abs(q)
                                                                             + abs(r)) * 10)
    t = [torch.tensor(x, dtype=torch.float64) for x in (p, q, r, phi, theta)]
    et = euler_rates(*t)
    np.testing.assert_allclose([float(x) for x in et], e, rtol=1e-12, atol=1e-12 * cond)
    bt = body_rates_from_euler_rates(*et, t[3], t[4])
    np.testing.assert_allclose([float(x) for x in bt], back, rtol=1e-12, atol=1e-11 * cond)


@HYP
@given(st.lists(st.floats(-1e3, 1e3), min_size=6, max_size=6), states_and_loads(n=1),
       rigid_bodies())
def test_angular_acceleration_is_affine_in_the_moment(m1, case, body: RigidBody) -> None:
    """omega_dot(M + dM) - omega_dot(M) = I^-1 dM, whatever the rates."""
    s, fm = case
    dm = np.array(m1[:3])[None]
    diff = rotational_dynamics(s, fm[:, 3:] + dm, body) - rotational_dynamics(s, fm[:, 3:], body)
    want = dm @ np.array(body.inertia_inv).T
    w = s[0, 6:9]
    gyro = np.abs(np.cross(w, np.array(body.inertia) @ w)).sum()
    scale = _abs_rowsum(body.inertia_inv) * (np.abs(fm[:, 3:]).sum() + np.abs(dm).sum() + gyro)
    np.testing.assert_allclose(diff, want, rtol=0, atol=1e-14 * scale + 1e-300)


@HYP
@given(st.floats(1.0, 1e4), st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9),
       st.lists(st.floats(10.0, 1e6), min_size=3, max_size=3))
@example(1.0, [6.103515625e-05, 1.0, 0.0, 1.0, 0.0, 0.0, 0.5, 0.0, 1.0], [204823.0, 10.0, 10.0])
def test_any_positive_definite_inertia_is_accepted_and_inverted(mass, entries, scales) -> None:
    """I = Q diag(l) Q^T with random orthogonal Q: accepted, and inertia_inv is its inverse,
    Q diag(1/l) Q^T, to the accuracy the conditioning allows (relative error <= 100 x cond x
    eps; the residual inertia_inv @ I - 1 can reach cond^2 x eps, so it is no test of an
    ill-conditioned inverse: hypothesis found cond 2e4 giving 7e-9)."""
    a = np.array(entries).reshape(3, 3)
    assume(abs(np.linalg.det(a)) > 1e-3)
    q, _ = np.linalg.qr(a)
    inertia = q @ np.diag(scales) @ q.T
    inertia = (inertia + inertia.T) / 2
    body = RigidBody(mass, tuple(map(tuple, inertia)))
    exact = q @ np.diag(1.0 / np.array(scales)) @ q.T
    cond = max(scales) / min(scales)
    np.testing.assert_allclose(np.array(body.inertia_inv), exact, rtol=0,
                               atol=100 * cond * np.finfo(float).eps * np.abs(exact).max())
    # a torque-free spin about a principal axis is steady (eigenvectors of I)
    for k in range(3):
        s = np.zeros(12)
        s[6:9] = q[:, k] * 0.5
        np.testing.assert_allclose(rotational_dynamics(s, np.zeros(3), body), 0.0,
                                   atol=1e-9 * max(scales) / min(scales))


@HYP
@given(any_finite)
def test_density_finite_positive_and_monotone_for_any_altitude(h: float) -> None:
    rho = float(density(h))
    assert math.isfinite(rho) and 0 < rho <= 0.0023769 * (1 + 1e-12)
    assert float(density(torch.tensor(h, dtype=torch.float64))) == pytest.approx(rho, rel=1e-14)
    assert float(density(h + max(1.0, abs(h) * 1e-3))) <= rho


@HYP
@given(st.integers(1, 20_000), st.integers(1, 5000), st.integers(1, 64))
def test_chunk_bounds_cover_the_runs_in_whole_rounds_of_balanced_chunks(
        n_runs: int, chunk_size: int, workers: int) -> None:
    """sim.dataset.chunk_bounds: contiguous cover of 0..n, no chunk above chunk_size, sizes
    within one run, as few chunks as allowed, and whole rounds of the workers when possible."""
    from uam_pinn.sim.dataset import chunk_bounds

    bounds = chunk_bounds(n_runs, chunk_size, workers)
    starts, stops = [a for a, _ in bounds], [b for _, b in bounds]
    assert starts[0] == 0 and stops[-1] == n_runs and starts[1:] == stops[:-1]
    sizes = [b - a for a, b in bounds]
    assert min(sizes) >= 1 and max(sizes) - min(sizes) <= 1
    assert max(sizes) <= chunk_size
    least = max(math.ceil(n_runs / chunk_size), workers)  # respects chunk_size, fills workers
    rounded = math.ceil(least / workers) * workers  # the next whole round, no more
    if rounded <= n_runs:
        assert len(bounds) == rounded
    else:  # fewer runs than that: one run per chunk
        assert len(bounds) == n_runs
