"""Column names, units and the state order used everywhere in the project.

State order (docs/design.md): NED position (ft), body velocity (ft/s), body rates (rad/s),
Euler angles 3-2-1 (rad, psi unwrapped).
"""

from __future__ import annotations

STATES: tuple[str, ...] = ("x", "y", "z", "u", "v", "w", "p", "q", "r", "phi", "theta", "psi")
STATE_DOTS: tuple[str, ...] = tuple(f"{s}_dot" for s in STATES)
#: Noise-free states (``measured = truth + sensor noise + glitches``, ``sim.sensors``): every
#: forecast and uncertainty score is computed against these.
TRUE_STATES: tuple[str, ...] = tuple(f"{s}_true" for s in STATES)
#: The flight plan the controller tracks at each sample: reference NED position (ft), NED
#: velocity (ft/s) and heading (rad, unwrapped).
PLAN: tuple[str, ...] = ("ref_x", "ref_y", "ref_z", "ref_vn", "ref_ve", "ref_vd", "ref_psi")
FORCES: tuple[str, ...] = ("X", "Y", "Z")
MOMENTS: tuple[str, ...] = ("L", "M", "N")
FORCES_MOMENTS: tuple[str, ...] = FORCES + MOMENTS
AIR_DATA: tuple[str, ...] = ("airspeed", "alpha", "beta")
WIND: tuple[str, ...] = ("wind_n", "wind_e", "wind_d")
TURBULENCE: tuple[str, ...] = ("turb_u", "turb_v", "turb_w")
LABELS: tuple[str, ...] = ("segment_id", "t", "regime", "turbulence", "reference")
GLITCH: tuple[str, ...] = ("injected_glitch", "glitch_state")

REGIMES: tuple[str, ...] = ("hover", "transition", "cruise")
TURBULENCE_LEVELS: tuple[str, ...] = ("none", "light", "moderate", "severe")
#: Label of the out-of-distribution turbulence level (stronger than anything in training).
OOD_TURBULENCE_LEVEL = "extreme"
REFERENCES: tuple[str, ...] = ("ramp", "sinusoid", "bezier")

#: Every column of ``segments.parquet`` / ``ood.parquet`` in file order.
SEGMENT_COLUMNS: tuple[str, ...] = (
    LABELS + STATES + TRUE_STATES + STATE_DOTS + FORCES_MOMENTS + AIR_DATA + WIND + TURBULENCE
    + PLAN + GLITCH
)

#: How the project writes its Parquet files: zstd, and dictionary encoding only for the
#: few-valued label columns (on a float column Parquet tries a dictionary, finds none and
#: falls back, which halves write speed and quarters read speed).
PARQUET_WRITE_OPTIONS: dict = {"compression": "zstd",
                               "use_dictionary": ["segment_id", "regime", "turbulence",
                                                  "reference"]}

UNITS: dict[str, str] = {
    "segment_id": "-", "t": "s", "regime": "-", "turbulence": "-", "reference": "-",
    "x": "ft", "y": "ft", "z": "ft", "u": "ft/s", "v": "ft/s", "w": "ft/s",
    "p": "rad/s", "q": "rad/s", "r": "rad/s", "phi": "rad", "theta": "rad", "psi": "rad",
    "x_dot": "ft/s", "y_dot": "ft/s", "z_dot": "ft/s",
    "u_dot": "ft/s^2", "v_dot": "ft/s^2", "w_dot": "ft/s^2",
    "p_dot": "rad/s^2", "q_dot": "rad/s^2", "r_dot": "rad/s^2",
    "phi_dot": "rad/s", "theta_dot": "rad/s", "psi_dot": "rad/s",
    "X": "lbf", "Y": "lbf", "Z": "lbf", "L": "ft*lbf", "M": "ft*lbf", "N": "ft*lbf",
    "airspeed": "ft/s", "alpha": "rad", "beta": "rad",
    "wind_n": "ft/s", "wind_e": "ft/s", "wind_d": "ft/s",
    "turb_u": "ft/s", "turb_v": "ft/s", "turb_w": "ft/s",
    "injected_glitch": "-", "glitch_state": "index into STATES, -1 = none",
    "ref_x": "ft", "ref_y": "ft", "ref_z": "ft", "ref_vn": "ft/s", "ref_ve": "ft/s",
    "ref_vd": "ft/s", "ref_psi": "rad",
}
UNITS.update({f"{s}_true": UNITS[s] for s in STATES})

DESCRIPTIONS: dict[str, str] = {
    "wind_n": "mean wind + discrete gusts, NED (velocity of the air mass)",
    "turb_u": "Dryden turbulence velocity, body axes",
    "x": "measured state (truth + sensor noise + glitches); likewise for every state",
    "x_true": "noise-free state; likewise for every <state>_true",
    "ref_x": "flight plan the controller tracks (reference position, velocity, heading)",
    "injected_glitch": "True where an outlier was injected into one recorded state",
    "glitch_state": "which state was glitched (index into STATES), -1 where none",
}

assert len(set(SEGMENT_COLUMNS)) == len(SEGMENT_COLUMNS)
assert set(UNITS) == set(SEGMENT_COLUMNS)
