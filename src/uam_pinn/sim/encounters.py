"""Simulated encounters: pairs of aircraft whose plans bring them near each other.

Public entry points: :class:`EncounterConfig`, :func:`simulate_encounters` -> :class:`EncounterSet`
(``to_frames`` / ``from_frames`` for Parquet).

Each pair (ownship = aircraft 0, intruder = aircraft 1) is flown by the closed-loop simulator
(``simulate.integrate_chunk``; all aircraft of a chunk of pairs in one vectorised chunk). A run
lasts ``lead_in_s + history_s + horizon_s``: the lead-in lets the controller settle from the
approximate trim, the history (measured states at the full rate) is what a forecaster sees, the
forecast time t_f = 0 is its last sample, and the horizon is what is scored.

Plans (ground-referenced NED velocity and heading on the simulation grid; speeds as in
``sim.reference``): hover 0-15 kt with slow climbs/descents, transition accelerating through
the 40-95 kt blend, cruise 105-130 kt. With probability ``manoeuvre_fraction`` an aircraft turns
(up to the 20 deg-bank rate, hover up to 6 deg/s) or changes its vertical speed, starting at a
random time between the history's start and 80 % of the horizon: the event a forecaster cannot
see coming. Geometry: at a planned time t_c (``cpa_time_s`` after t_f) the intruder's planned
position is the ownship's plus ``miss_h`` perpendicular to the planned relative velocity and
``miss_v`` up or down; without manoeuvres t_c is the planned closest approach. ``miss_h`` and
``miss_v`` are ``range * u ** miss_exponent`` (u uniform): with the default exponent 2 about
40 % of the pairs are planned inside each 500 ft / 100 ft minimum, so the outcomes span clear
conflicts to clear misses. Each aircraft has its own mean wind (horizontal, random direction),
Dryden turbulence level and sensor noise; no glitches by default (a surveillance tracker drops
outliers).

Each aircraft's flight plan (the reference its controller tracks: position, NED velocity,
heading; ``data.schema.PLAN``) is stored beside its states, so a plan model can be scored.

Outcomes come from the TRUE states at the full rate over [t_f, t_f + horizon_s]: minimum
horizontal and vertical separation, the realised closest approach (time and horizontal miss),
and per separation minimum (h_ft, v_ft) whether and when both separations were first below it
at the same time.

Units: ft, ft/s, s, rad; NED (altitude = -z). Every random draw of a pair comes from generators
seeded by (seed, stream, pair index), so a pair's data do not depend on chunking.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np
import pandas as pd

from uam_pinn.data.schema import PLAN, REGIMES, STATES, TRUE_STATES, TURBULENCE_LEVELS
from uam_pinn.physics.constants import G_FTPS2 as G
from uam_pinn.physics.constants import KT_TO_FPS
from uam_pinn.sim.config import GlitchConfig, SensorNoiseConfig
from uam_pinn.sim.reference import RunPlan
from uam_pinn.sim.sensors import measure
from uam_pinn.sim.simulate import LOGGED, RunEnvironment, integrate_chunk, prepare_chunk
from uam_pinn.sim.turbulence import STATE_DIM, TURBULENCE_W20_KT
from uam_pinn.sim.vehicle import LiftCruiseVehicle

#: Seed streams (the second element of every generator seed).
STREAM_PLAN, STREAM_ENV, STREAM_SENSOR = 0xE1, 0xE2, 0xE3


@dataclass(frozen=True, kw_only=True)
class EncounterConfig:
    """One encounter set (units in the module docstring).

    Attributes:
        n_pairs: pairs of aircraft.
        seed: base seed (``base.seed``); ``stream`` separates e.g. validation from test sets.
        stream: seed label of this set.
        horizon_s, history_s, lead_in_s: the run's parts (s).
        dt_s: integration and history sample step (s).
        future_step_s: sample step of the stored horizon states (s); outcomes use every step.
        miss_h_ft, miss_v_ft: largest planned horizontal / vertical miss (ft).
        miss_exponent: miss = largest * u ** exponent (u uniform on [0, 1]).
        cpa_time_s: [low, high] planned conflict time after t_f (s).
        regime_fractions: probability of each regime (``data.schema.REGIMES`` order).
        turbulence_fractions: probability of each Dryden level (``TURBULENCE_LEVELS`` order).
        wind_speed_kt: [low, high] mean wind speed (kt), random direction.
        manoeuvre_fraction: probability that an aircraft manoeuvres.
        altitude_ft: [low, high] ownship altitude at t_c (ft).
        separation: (h_ft, v_ft) minima; loss of separation = both below at once.
        noise: sensor noise of the measured states.
        glitch_rate: glitches per sample in the measured states.
        chunk_pairs: pairs per simulated chunk (memory ~ 0.7 MB per pair per simulated second).
    """

    n_pairs: int = 500
    seed: int = 0
    stream: int = 0
    horizon_s: float = 15.0
    history_s: float = 2.0
    lead_in_s: float = 8.0
    dt_s: float = 0.005
    future_step_s: float = 0.05
    miss_h_ft: float = 3000.0
    miss_v_ft: float = 500.0
    miss_exponent: float = 2.0
    cpa_time_s: tuple[float, float] = (4.0, 12.0)
    regime_fractions: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)
    turbulence_fractions: tuple[float, float, float, float] = (0.25, 0.25, 0.25, 0.25)
    wind_speed_kt: tuple[float, float] = (0.0, 15.0)
    manoeuvre_fraction: float = 0.5
    altitude_ft: tuple[float, float] = (700.0, 1500.0)
    separation: tuple[tuple[float, float], ...] = ((500.0, 100.0), (2000.0, 250.0))
    noise: SensorNoiseConfig = field(default_factory=SensorNoiseConfig)
    glitch_rate: float = 0.0
    chunk_pairs: int = 100

    def __post_init__(self) -> None:
        steps = [self.horizon_s, self.history_s, self.lead_in_s, self.future_step_s]
        if any(not np.isclose(s / self.dt_s, round(s / self.dt_s)) for s in steps):
            raise ValueError("horizon, history, lead-in and future step must be whole steps")
        if self.n_pairs < 1 or self.history_s <= 0 or self.horizon_s <= 0:
            raise ValueError(f"invalid encounter config: {self}")
        if not self.separation:
            raise ValueError("at least one separation minimum is needed")


@dataclass
class EncounterSet:
    """Simulated encounters: states and outcomes of P pairs (aircraft axis: 0 own, 1 intruder).

    Attributes:
        t_history: (Th,) s relative to the forecast time (-history_s .. 0), step dt_s.
        history, history_true: (P, 2, Th, 12) measured / true states.
        t_future: (Tf,) s after the forecast time (future_step_s .. horizon_s).
        future, future_true: (P, 2, Tf, 12) measured / true states.
        history_plan, future_plan: (P, 2, Th, 7) / (P, 2, Tf, 7) the flight plan each aircraft
            flies (``data.schema.PLAN``: the reference position, NED velocity and heading its
            controller tracks) at the same times; None for files written before the plan was
            recorded.
        pairs: one row per pair: labels (regimes, turbulence, winds, planned geometry),
            ``diverged`` and the outcomes (``min_h_sep_ft``, ``min_v_sep_ft``, ``t_cpa_s``,
            ``miss_h_ft`` and, per minimum, ``los_<name>`` / ``t_los_<name>_s``, NaN if none).
        separation: the (h_ft, v_ft) minima of the ``los_*`` columns, in ``level_names`` order.
        dt_s: history sample step (s).
    """

    t_history: np.ndarray
    history: np.ndarray
    history_true: np.ndarray
    t_future: np.ndarray
    future: np.ndarray
    future_true: np.ndarray
    pairs: pd.DataFrame
    separation: tuple[tuple[float, float], ...]
    dt_s: float
    history_plan: np.ndarray | None = None
    future_plan: np.ndarray | None = None

    @property
    def n_pairs(self) -> int:
        return int(self.history.shape[0])

    @property
    def level_names(self) -> list[str]:
        return [level_name(h, v) for h, v in self.separation]

    def outcome(self, h_ft: float, v_ft: float) -> np.ndarray:
        """(P,) bool: realised loss of separation at minimum (h_ft, v_ft)."""
        return self.pairs[f"los_{level_name(h_ft, v_ft)}"].to_numpy(bool)

    def plan_from_origin(self) -> np.ndarray:
        """(P, 2, 1 + Tf * k, 7) each aircraft's plan from the forecast time on at the history's
        step ``dt_s`` (a plan model's ``flight_plan``): sample 0 at t = 0, each stored future
        sample (every ``future_step_s`` = k samples) held over the k samples up to it."""
        if self.history_plan is None or self.future_plan is None:
            raise ValueError("these encounters predate the recorded flight plan (no ref_* "
                             "columns); rerun the encounters stage")
        k = int(round((self.t_future[1] - self.t_future[0]) / self.dt_s)) if len(
            self.t_future) > 1 else int(round(self.t_future[0] / self.dt_s))
        held = np.repeat(self.future_plan, k, axis=2)
        return np.concatenate([self.history_plan[:, :, -1:], held], axis=2)

    def to_frames(self) -> tuple[pd.DataFrame, pd.DataFrame]:
        """(states, pairs): states one row per pair, aircraft and sample (``t`` s from the
        forecast time; measured ``STATES`` and ``TRUE_STATES``)."""
        t = np.concatenate([self.t_history, self.t_future])
        meas = np.concatenate([self.history, self.future], axis=2)
        true = np.concatenate([self.history_true, self.future_true], axis=2)
        p, a, n = meas.shape[:3]
        data = {"pair_id": np.repeat(np.arange(p), a * n).astype(np.int32),
                "aircraft": np.tile(np.repeat(np.arange(a), n), p).astype(np.int8),
                "t": np.tile(t, p * a)}
        data.update({s: meas[..., i].ravel() for i, s in enumerate(STATES)})
        data.update({s: true[..., i].ravel() for i, s in enumerate(TRUE_STATES)})
        if self.history_plan is not None and self.future_plan is not None:
            plan = np.concatenate([self.history_plan, self.future_plan], axis=2)
            data.update({s: plan[..., i].ravel() for i, s in enumerate(PLAN)})
        pairs = self.pairs.copy()
        pairs.attrs = {}
        return pd.DataFrame(data), pairs

    @classmethod
    def from_frames(cls, states: pd.DataFrame, pairs: pd.DataFrame) -> EncounterSet:
        """Inverse of ``to_frames`` (rows sorted by pair, aircraft, t; ValueError otherwise)."""
        need = ["pair_id", "aircraft", "t", *STATES, *TRUE_STATES]
        missing = [c for c in need if c not in states.columns]
        if missing:
            raise ValueError(f"encounter states lack columns {missing}")
        p = int(states["pair_id"].max()) + 1
        t = np.unique(states["t"].to_numpy())
        if len(states) != p * 2 * len(t) or len(pairs) != p:
            raise ValueError("encounter states are not one full grid per pair and aircraft")
        order = np.lexsort((states["t"].to_numpy(), states["aircraft"].to_numpy(),
                            states["pair_id"].to_numpy()))
        s = states.iloc[order]
        meas = s[list(STATES)].to_numpy(np.float64).reshape(p, 2, len(t), 12)
        true = s[list(TRUE_STATES)].to_numpy(np.float64).reshape(p, 2, len(t), 12)
        plan = (s[list(PLAN)].to_numpy(np.float64).reshape(p, 2, len(t), len(PLAN))
                if all(c in states.columns for c in PLAN) else None)
        th = t <= 1e-9
        levels = tuple(parse_level(c[4:]) for c in pairs.columns if c.startswith("los_"))
        dt = float(np.median(np.diff(t[th]))) if th.sum() > 1 else float("nan")
        return cls(t[th], meas[:, :, th], true[:, :, th], t[~th], meas[:, :, ~th],
                   true[:, :, ~th], pairs.reset_index(drop=True), levels, dt,
                   None if plan is None else plan[:, :, th],
                   None if plan is None else plan[:, :, ~th])


def level_name(h_ft: float, v_ft: float) -> str:
    """Column suffix of a separation minimum, e.g. ``h500_v100``."""
    return f"h{h_ft:g}_v{v_ft:g}"


def parse_level(name: str) -> tuple[float, float]:
    h, v = name.split("_")
    return float(h[1:]), float(v[1:])


# --- plans ----------------------------------------------------------------------------------

def _profile(rng: np.random.Generator, regime: str, t: np.ndarray, t_f: float,
             cfg: EncounterConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Speed (ft/s), heading (rad) and NED vertical speed (ft/s) on the grid ``t``."""
    psi0 = rng.uniform(-np.pi, np.pi)
    if regime == "hover":
        speed = np.full_like(t, rng.uniform(0.0, 15.0) * KT_TO_FPS)
        vz = np.full_like(t, rng.uniform(-5.0, 5.0) * (rng.random() < 0.5))
        rate_max = np.deg2rad(6.0)
    elif regime == "transition":
        v_f = rng.uniform(40.0, 85.0) * KT_TO_FPS
        accel = rng.uniform(0.03, 0.08) * G
        speed = np.clip(v_f + accel * (t - t_f), 0.0, 100.0 * KT_TO_FPS)
        vz = np.full_like(t, -rng.uniform(0.0, 10.0))
        rate_max = G * np.tan(np.deg2rad(10.0)) / max(v_f, 1.0)
    elif regime == "cruise":
        v0 = rng.uniform(105.0, 130.0) * KT_TO_FPS
        speed = np.full_like(t, v0)
        vz = np.full_like(t, rng.uniform(-10.0, 10.0) * (rng.random() < 0.5))
        rate_max = G * np.tan(np.deg2rad(20.0)) / v0
    else:
        raise KeyError(regime)
    psi = np.full_like(t, psi0)
    manoeuvre = bool(rng.random() < cfg.manoeuvre_fraction)
    kind, t_m = rng.random(), rng.uniform(t_f - cfg.history_s, t_f + 0.8 * cfg.horizon_s)
    dur, ramp = rng.uniform(3.0, 10.0), 1.0
    # smooth on/off ramps (1 s) so the reference has no step in rate
    shape = np.clip((t - t_m) / ramp, 0, 1) - np.clip((t - t_m - dur) / ramp, 0, 1)
    if manoeuvre and kind < 0.6:
        rate = rng.uniform(0.3, 1.0) * rate_max * rng.choice([-1.0, 1.0])
        psi = psi0 + np.concatenate([[0.0], np.cumsum(0.5 * (shape[1:] + shape[:-1])
                                                      * np.diff(t))]) * rate
    elif manoeuvre:
        dvz = rng.uniform(5.0, 15.0) * rng.choice([-1.0, 1.0])
        vz = vz + dvz * np.clip((t - t_m) / ramp, 0, 1)
    return speed, psi, vz, manoeuvre


def _positions(vel: np.ndarray, dt: float) -> np.ndarray:
    return np.concatenate([np.zeros((1, 3)),
                           np.cumsum(0.5 * (vel[1:] + vel[:-1]) * dt, axis=0)])


def _pair_plans(cfg: EncounterConfig, pair: int, t: np.ndarray) -> tuple[list[RunPlan], dict]:
    rng = np.random.default_rng([cfg.seed, STREAM_PLAN, cfg.stream, pair])
    t_f = cfg.lead_in_s + cfg.history_s
    k_f = int(round(t_f / cfg.dt_s))
    regimes = rng.choice(REGIMES, size=2, p=np.asarray(cfg.regime_fractions) /
                         np.sum(cfg.regime_fractions))
    vels, psis, moves = [], [], []
    for regime in regimes:
        speed, psi, vz, move = _profile(rng, str(regime), t, t_f, cfg)
        vels.append(np.stack([speed * np.cos(psi), speed * np.sin(psi), vz], axis=1))
        psis.append(psi)
        moves.append(move)
    t_c = t_f + rng.uniform(*cfg.cpa_time_s)
    k_c = int(round(t_c / cfg.dt_s))
    miss_h = cfg.miss_h_ft * rng.random() ** cfg.miss_exponent
    miss_v = cfg.miss_v_ft * rng.random() ** cfg.miss_exponent * rng.choice([-1.0, 1.0])
    alt = rng.uniform(*cfg.altitude_ft)
    pos = [_positions(v, cfg.dt_s) for v in vels]
    d = vels[1][k_c, :2] - vels[0][k_c, :2]
    if np.hypot(*d) < 1.0:  # (nearly) no relative motion: any direction
        ang = rng.uniform(-np.pi, np.pi)
        n = np.array([np.cos(ang), np.sin(ang)])
    else:
        n = np.array([-d[1], d[0]]) / np.hypot(*d) * rng.choice([-1.0, 1.0])
    own_c = np.array([0.0, 0.0, -alt])
    target = own_c + np.array([miss_h * n[0], miss_h * n[1], -miss_v])
    pos0 = [own_c - pos[0][k_c], target - pos[1][k_c]]
    plans = [RunPlan(str(r), "encounter", v, p, p0, cfg.lead_in_s)
             for r, v, p, p0 in zip(regimes, vels, psis, pos0)]
    rel = (pos0[0] + pos[0] - pos0[1] - pos[1])[k_f:]
    h = np.hypot(rel[:, 0], rel[:, 1])
    labels = {"regime_0": str(regimes[0]), "regime_1": str(regimes[1]),
              "manoeuvre_0": moves[0], "manoeuvre_1": moves[1],
              "design_miss_h_ft": miss_h, "design_miss_v_ft": abs(miss_v),
              "design_t_c_s": t_c - t_f,
              "planned_min_h_sep_ft": float(h.min()),
              "planned_v_sep_at_cpa_ft": float(abs(rel[np.argmin(h), 2])),
              "planned_t_cpa_s": float(np.argmin(h) * cfg.dt_s)}
    return plans, labels


def _environment(cfg: EncounterConfig, pair: int, aircraft: int, n_t: int
                 ) -> tuple[RunEnvironment, dict]:
    rng = np.random.default_rng([cfg.seed, STREAM_ENV, cfg.stream, pair, aircraft])
    level = str(rng.choice(TURBULENCE_LEVELS, p=np.asarray(cfg.turbulence_fractions) /
                           np.sum(cfg.turbulence_fractions)))
    speed = rng.uniform(*cfg.wind_speed_kt) * KT_TO_FPS
    ang = rng.uniform(-np.pi, np.pi)
    wind = np.array([speed * np.cos(ang), speed * np.sin(ang), 0.0])
    env = RunEnvironment(TURBULENCE_W20_KT[level] * KT_TO_FPS, wind, np.zeros(0), np.zeros(0),
                         np.zeros((0, 3)), rng.standard_normal((n_t, 3)),
                         rng.standard_normal(STATE_DIM))
    return env, {f"turbulence_{aircraft}": level, f"wind_n_{aircraft}": wind[0],
                 f"wind_e_{aircraft}": wind[1]}


# --- outcomes -------------------------------------------------------------------------------

def outcomes(own: np.ndarray, intruder: np.ndarray, dt: float,
             separation: Iterable[tuple[float, float]]) -> dict[str, np.ndarray]:
    """Realised outcome of P pairs from true NED positions (P, T, 3) sampled every ``dt``
    from the forecast time (index 0): minimum horizontal and vertical separations, the
    closest horizontal approach (time s, miss ft), and per minimum whether and when (first
    sample, s; NaN if never) both separations were below it at once."""
    rel = own - intruder
    h = np.hypot(rel[..., 0], rel[..., 1])
    v = np.abs(rel[..., 2])
    k = np.argmin(h, axis=1)
    out = {"min_h_sep_ft": h.min(axis=1), "min_v_sep_ft": v.min(axis=1),
           "t_cpa_s": k * dt, "miss_h_ft": h[np.arange(len(h)), k],
           "v_sep_at_cpa_ft": v[np.arange(len(h)), k]}
    for h_min, v_min in separation:
        inside = (h < h_min) & (v < v_min)
        name = level_name(h_min, v_min)
        out[f"los_{name}"] = inside.any(axis=1)
        out[f"t_los_{name}_s"] = np.where(inside.any(axis=1), np.argmax(inside, axis=1) * dt,
                                          np.nan)
    return out


# --- simulation -----------------------------------------------------------------------------

def _grid(cfg: EncounterConfig) -> tuple[int, int, int, int]:
    """(run steps, window samples, history samples, future sample stride)."""
    n_steps = int(round((cfg.lead_in_s + cfg.history_s + cfg.horizon_s) / cfg.dt_s))
    window = int(round((cfg.history_s + cfg.horizon_s) / cfg.dt_s)) + 1
    n_hist = int(round(cfg.history_s / cfg.dt_s)) + 1
    return n_steps, window, n_hist, int(round(cfg.future_step_s / cfg.dt_s))


def simulate_pairs(cfg: EncounterConfig, pairs: list[int]) -> dict:
    """Fly the given pairs (one vectorised chunk of 2 runs per pair); plain-data result."""
    vehicle = LiftCruiseVehicle()
    n_steps, window, n_hist, stride = _grid(cfg)
    t = np.arange(n_steps + 1) * cfg.dt_s
    plans, envs, rows = [], [], []
    for pair in pairs:
        pp, labels = _pair_plans(cfg, pair, t)
        plans += pp
        for a in (0, 1):
            env, lab = _environment(cfg, pair, a, n_steps + 1)
            envs.append(env)
            labels.update(lab)
        rows.append({"pair_id": pair, **labels})
    inputs = prepare_chunk(vehicle, plans, envs, cfg.dt_s)
    del plans, envs
    with np.errstate(all="ignore"):
        result = integrate_chunk(vehicle, inputs, cfg.dt_s, n_steps, window)
    truth = np.ascontiguousarray(result.samples[..., :12])  # (2P, window, 12) from lead-in
    # the plan each aircraft flies, as the integrator records it (the dataset's ref_* columns)
    ref = np.ascontiguousarray(result.samples[..., len(LOGGED) - len(PLAN):])
    diverged = result.diverged.reshape(len(pairs), 2).any(axis=1)
    del result
    meas = np.empty_like(truth)
    glitches = GlitchConfig(rate=cfg.glitch_rate)
    for i, pair in enumerate(np.repeat(pairs, 2)):
        rng = np.random.default_rng([cfg.seed, STREAM_SENSOR, cfg.stream, int(pair), i % 2])
        meas[i], _, _ = measure(rng, truth[i], cfg.noise, glitches)
    p = len(pairs)
    truth = truth.reshape(p, 2, window, 12)
    meas = meas.reshape(p, 2, window, 12)
    ref = ref.reshape(p, 2, window, len(PLAN))
    fut = np.arange(n_hist - 1 + stride, window, stride)
    pos = truth[:, :, n_hist - 1:, 0:3]
    outs = outcomes(pos[:, 0], pos[:, 1], cfg.dt_s, cfg.separation)
    for j, row in enumerate(rows):
        row["diverged"] = bool(diverged[j])
        row.update({k: v[j].item() for k, v in outs.items()})
    return {"history": meas[:, :, :n_hist].copy(), "history_true": truth[:, :, :n_hist].copy(),
            "future": meas[:, :, fut].copy(), "future_true": truth[:, :, fut].copy(),
            "history_plan": ref[:, :, :n_hist].copy(), "future_plan": ref[:, :, fut].copy(),
            "rows": rows}


def simulate_encounters(cfg: EncounterConfig,
                        remote: Callable[[Callable, list], Iterable] | None = None
                        ) -> EncounterSet:
    """Simulate ``cfg.n_pairs`` encounters in chunks of ``cfg.chunk_pairs`` pairs.

    Args:
        cfg: the encounter set.
        remote: optional map(fn, list of arguments) -> results in order (e.g. a process
            pool's ``map`` over ``simulate_pairs``' (cfg, pairs) calls, passed as one tuple
            each); default: in this process.

    Returns:
        The encounters (states and outcomes; see :class:`EncounterSet`).
    """
    ids = list(range(cfg.n_pairs))
    jobs = [(cfg, ids[a:a + cfg.chunk_pairs]) for a in range(0, len(ids), cfg.chunk_pairs)]
    results = list(remote(_job, jobs)) if remote is not None else [_job(j) for j in jobs]
    _, _, n_hist, stride = _grid(cfg)
    cat = {k: np.concatenate([r[k] for r in results]) for k in
           ("history", "history_true", "future", "future_true", "history_plan", "future_plan")}
    pairs = pd.DataFrame([row for r in results for row in r["rows"]])
    t_hist = (np.arange(n_hist) - (n_hist - 1)) * cfg.dt_s
    t_fut = np.arange(1, cat["future"].shape[2] + 1) * stride * cfg.dt_s
    return EncounterSet(t_hist, cat["history"], cat["history_true"], t_fut, cat["future"],
                        cat["future_true"], pairs, tuple(tuple(s) for s in cfg.separation),
                        cfg.dt_s, cat["history_plan"], cat["future_plan"])


def _job(args: tuple[EncounterConfig, list[int]]) -> dict:
    return simulate_pairs(*args)
