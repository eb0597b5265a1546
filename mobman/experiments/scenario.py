"""Scenario files (TOML): an experiment described end to end, validated field by field.

Schema (every key optional unless marked; units in brackets). Unknown keys are errors.

```toml
name = "paper_experiment1"
description = "..."
duration = 60.0            # [s] (required)
seed = 1                   # >= 0; seeds the parameter error, the noise and the faults

[rates]
plant_hz = 1000.0          # plant integration rate [Hz]
control_hz = 100.0         # controller rate [Hz], zero-order hold (plant_hz a multiple of it)

[plant]
engine = "pinocchio"       # the simulated robots: mobman's batched Pinocchio model of eq. 3,
                           # or "mujoco": wheels on the ground, contacts, a rigid object

[[robots]]                 # n >= 3 tables, in formation order R1..Rn (required)
model = "paper"            # a bundled name, or a table: {robot = "paper", <RobotSpec field> = ...}
                           # or {urdf = "...", platform = "...", end_effector = "...", ...}
                           # (fields of mobman.robots.spec.RobotSpec, e.g. mount, locked_joints,
                           # platform_body, position_limits = {joint = [lower, upper]})
label = "R1"
initial = { x = 3.0, y = 6.0, yaw = 0.0 }   # platform pose [m, m, rad] (required)
arm_initial = [0.0, -0.6, 1.2]             # arm joints [rad or m], default: the robot's home
arm_desired = [0.0, -0.6065, 1.2346]       # theta_d of eq. 18, default: arm_initial
kinematic = { method = "qp", solver = "daqp" }   # per-robot override of [kinematic] keys

[formation]
handedness = 1             # +1 / -1, or a list with one per prism
k1 = 0.5                   # eq. 7 gains, a number or 3n numbers
k2 = 1.0
jacobian_at = "actual"     # or "desired"

[trajectory]
kind = "paper"             # paper | line | circle | lemniscate | spline, plus the parameters
                           # of that kind (mobman.control.planning: e.g. line: start, velocity, psi)

[shape]                    # desired shape: p, q, beta, z1, z2, z3, then q2, beta2, z4, ...
p = 1.75                   # [m] (angles in rad); lists with `times` make it time-varying
q = 1.2
beta = 1.4
z1 = 0.4
z2 = 0.3
z3 = 0.3
# times = [0.0, 30.0]      # [s] key times for list-valued entries

[kinematic]
method = "pinv"            # pinv (eq. 13) | qp
solver = "osqp"            # QP backend: osqp | proxqp | daqp | qpsolvers:<name>
K = 1.0                    # eq. 13 gains: a number or one per entry
L_K = 0.5
D = 1.0
L_D = 0.5
W = 1.0                    # weights of the mobility inputs in J#
damping = 1e-3             # > 0: lambda^2 near singular configurations
w_threshold = 1e-2         # > 0: manipulability below which the damping starts
k_v = 1.0                  # eq. 18 joint pull [1/s]
secondary = "joints"       # or "gradient" (of the manipulability, eq. 15)
k_w = 1.0                  # gain of the gradient
qp = {}                    # QP options (mobman.control.kinematic.qp.QPController keywords)

[dynamics]
mode = "adaptive"          # off | fixed | adaptive
parameter_error = 0.3      # relative error of the initial estimates (paper: 30%)
K_v = 10.0
L_v = 5.0
adaptation_rate = 2.0
leakage = 0.01             # sigma-modification [1/s]
leak_to = "zero"           # eq. 25 as printed, or "initial"
vc_dot_filter = 0.02       # time constant of the v_c_dot filter [s]
floor = 1e-3               # smallest parameter scale of the adaptation gain (relative)
saturate = "platform"      # v_ref clipped to the velocity limits: platform | all | none

[payload]
mass = 0.0                 # [kg], total, shared by the end-effectors (true model only)
attach_time = 0.0          # [s]
model = "point"            # point masses at the end-effectors, or "rigid": one rigid box held
                           # at every end-effector (plant.engine = "mujoco")
size = [1.0, 1.0, 0.05]    # the rigid box's extents [m] (uniform density)

[disturbance]
amplitude = 0.0            # bounded d(t) of eq. 3 [velocity units]
frequency = 0.5            # [Hz]

[environment]
# arm_clearance_height = 0.25   # [m] obstacles lower than this are avoided (default: all)
obstacles = []             # {kind = "cylinder", center = [x, y], radius = r, height = h} or
                           # {kind = "box", center = [x, y], size = [sx, sy, sz], yaw = 0.0}

[avoidance]                # eq. 16-17: obstacles (through the lasers) and team-mates
enabled = true
k_u = 0.5
k_omega = 1.0
d_o = 1.0                  # [m] distance at which avoidance starts
impedance = [1.0, 4.0, 4.0]   # I, B, K of Z = I s^2 + B s + K
teammate_gap = 0.15        # [m] footprint gap below which a team-mate repels

[safety]                   # the safety governor between planning and formation control
governor = true            # false: the paper's pure scheme
slow_distance = 0.08       # [m] platform clearance below which the trajectory slows down
stop_distance = 0.03       # [m] ... at which it stops
resume_rate = 0.5          # [1/s] largest rise of the speed factor
blocked_timeout = 10.0     # [s] held (nearly) stopped this long: the run ends, blocked

[laser]
fov = 3.14159              # [rad]
n_beams = 91
max_range = 4.0            # [m]
noise_std = 0.0            # [m]
mount_xy = [0.0, 0.0]      # laser position on the platform (forward, left) [m]

[faults]                   # reliability testing: no fault by default
noise_q = 0.0              # measurement noise std on q [m, rad]
noise_v = 0.0              # ... on v
delay_steps = 0            # servo references arrive this many control periods late
drop_probability = 0.0     # controller updates lost at random
saturation = false         # clip references to the velocity limits
# unresponsive_robot = 2   # a robot (0-based) that stops responding ...
unresponsive_at = 0.0      # ... from this time on [s]
# Breakdown detection is on by default, from breakdown_after_s on (default: the transient):
breakdown_position_m = 1.0 # formation error beyond which the run reports a breakdown [m]
breakdown_angle_rad = 1.0  # ... [rad]
on_breakdown = "stop"      # or "continue"

[analysis]
transient_s = 15.0         # default: a quarter of the run
position_tolerance = 0.02  # [m]
angle_tolerance = 0.02     # [rad]
```
"""

from __future__ import annotations

import copy
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mobman.errors import ScenarioError, did_you_mean
from mobman.files import UnsafeFileError, read_regular

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

NUM = (int, float)
#: the largest scenario file read [bytes]
MAX_TOML_BYTES = 5_000_000
#: the simulated robots' engines (``[plant] engine``)
PLANT_ENGINES = ("pinocchio", "mujoco")
#: the carried object's models (``[payload] model``)
PAYLOAD_MODELS = ("point", "rigid")
#: keys whose value may be infinite (TOML ``inf``)
INFINITE_OK = frozenset({"environment.arm_clearance_height"})

#: section -> {key: expected type(s)} (a type, NUM, or a tuple of those).
SCHEMA: dict[str, dict[str, Any]] = {
    "": {
        "name": str, "description": str, "duration": NUM, "seed": int, "rates": dict,
        "robots": list, "formation": dict, "trajectory": dict, "shape": dict,
        "kinematic": dict, "dynamics": dict, "payload": dict, "disturbance": dict,
        "environment": dict, "avoidance": dict, "laser": dict, "analysis": dict,
        "faults": dict, "plant": dict, "safety": dict,
    },
    "rates": {"plant_hz": NUM, "control_hz": NUM},
    "plant": {"engine": str},
    "robots": {
        "model": (str, dict), "label": str, "initial": dict, "arm_initial": list,
        "arm_desired": list, "kinematic": dict,
    },
    "robots.initial": {"x": NUM, "y": NUM, "yaw": NUM},
    "formation": {"handedness": (int, list), "k1": (NUM, list), "k2": (NUM, list),
                  "jacobian_at": str},
    "trajectory": {"kind": str},
    "shape": None,  # names depend on n; checked against the formation
    "kinematic": {
        "method": str, "solver": str, "K": (NUM, list), "L_K": (NUM, list), "D": (NUM, list),
        "L_D": (NUM, list), "W": (NUM, list), "damping": NUM, "w_threshold": NUM,
        "k_v": (NUM, list), "secondary": str, "k_w": NUM, "qp": dict,
    },
    "dynamics": {
        "mode": str, "parameter_error": NUM, "K_v": (NUM, list), "L_v": (NUM, list),
        "adaptation_rate": NUM, "leakage": NUM, "leak_to": str, "vc_dot_filter": NUM,
        "floor": NUM, "saturate": str,
    },
    "payload": {"mass": NUM, "attach_time": NUM, "model": str, "size": list},
    "disturbance": {"amplitude": NUM, "frequency": NUM},
    "environment": {"arm_clearance_height": NUM, "obstacles": list},
    "avoidance": {"enabled": bool, "k_u": NUM, "k_omega": NUM, "d_o": NUM, "impedance": list,
                  "teammate_gap": NUM},
    "safety": {"governor": bool, "slow_distance": NUM, "stop_distance": NUM,
               "resume_rate": NUM, "blocked_timeout": NUM},
    "laser": {"fov": NUM, "n_beams": int, "max_range": NUM, "noise_std": NUM,
              "mount_xy": list},
    "analysis": {"transient_s": NUM, "position_tolerance": NUM, "angle_tolerance": NUM},
    "faults": {
        "noise_q": NUM, "noise_v": NUM, "delay_steps": int, "drop_probability": NUM,
        "saturation": bool, "unresponsive_robot": int, "unresponsive_at": NUM,
        "breakdown_position_m": NUM, "breakdown_angle_rad": NUM, "breakdown_after_s": NUM,
        "on_breakdown": str,
    },
}

DEFAULTS: dict[str, Any] = {
    "seed": 0,
    "rates": {"plant_hz": 1000.0, "control_hz": 100.0},
    "plant": {"engine": "pinocchio"},
    "formation": {"handedness": 1, "k1": 0.5, "k2": 1.0, "jacobian_at": "actual"},
    "trajectory": {"kind": "paper"},
    "kinematic": {
        "method": "pinv", "solver": "osqp", "K": 1.0, "L_K": 0.5, "D": 1.0, "L_D": 0.5,
        "W": 1.0, "damping": 1e-3, "w_threshold": 1e-2, "k_v": 1.0, "secondary": "joints",
        "k_w": 1.0, "qp": {},
    },
    "dynamics": {
        "mode": "adaptive", "parameter_error": 0.3, "K_v": 10.0, "L_v": 5.0,
        "adaptation_rate": 2.0, "leakage": 0.01, "leak_to": "zero", "vc_dot_filter": 0.02,
        "floor": 1e-3, "saturate": "platform",
    },
    "payload": {"mass": 0.0, "attach_time": 0.0, "model": "point", "size": [1.0, 1.0, 0.05]},
    "disturbance": {"amplitude": 0.0, "frequency": 0.5},
    "environment": {"arm_clearance_height": math.inf, "obstacles": []},
    "avoidance": {"enabled": True, "k_u": 0.5, "k_omega": 1.0, "d_o": 1.0,
                  "impedance": [1.0, 4.0, 4.0], "teammate_gap": 0.15},
    # below the 0.107 m at which experiment 2 passes its obstacles: the paper's runs unchanged
    "safety": {"governor": True, "slow_distance": 0.08, "stop_distance": 0.03,
               "resume_rate": 0.5, "blocked_timeout": 10.0},
    "laser": {"fov": math.pi, "n_beams": 91, "max_range": 4.0, "noise_std": 0.0,
              "mount_xy": [0.0, 0.0]},
    "analysis": {"position_tolerance": 0.02, "angle_tolerance": 0.02},
    "faults": {
        "noise_q": 0.0, "noise_v": 0.0, "delay_steps": 0, "drop_probability": 0.0,
        "saturation": False, "unresponsive_at": 0.0, "breakdown_position_m": 1.0,
        "breakdown_angle_rad": 1.0, "on_breakdown": "stop",
    },
}


@dataclass
class Scenario:
    """A validated scenario: ``data`` holds every value (defaults filled in)."""

    data: dict[str, Any]
    source: str = "<dict>"
    base_dir: Path = Path(".")
    overrides: tuple[str, ...] = ()  #: the ``--set`` items it was loaded with

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], source: str = "<dict>", base_dir: Path | None = None
    ) -> Scenario:
        """Validate ``data`` and fill in the defaults."""
        d = validate(data, source)
        return cls(d, source, base_dir or Path("."))

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return len(self.data["robots"])

    def get(self, dotted: str) -> Any:
        """The value at a dotted key (``"dynamics.mode"``, ``"robots.0.label"``)."""
        node: Any = self.data
        for part in dotted.split("."):
            node = node[int(part)] if isinstance(node, list) else node[part]
        return node


_TYPE_NAMES = {str: "a string", int: "an integer", float: "a number", dict: "a table",
               list: "a list", bool: "true/false"}


def _flatten(expected: Any) -> tuple[type, ...]:
    """``str``, ``NUM``, ``(NUM, list)`` ... as one flat tuple of types."""
    if isinstance(expected, tuple):
        return tuple(t for e in expected for t in _flatten(e))
    return (expected,)


def _type_name(types: tuple[type, ...]) -> str:
    names = ["a number" if t is float else _TYPE_NAMES.get(t, t.__name__) for t in types
             if not (t is int and float in types)]
    return " or ".join(dict.fromkeys(names))


def _check_type(field: str, value: Any, expected: Any, source: str) -> None:
    types = _flatten(expected)
    # bool is an int subclass: accept it only where a bool is expected
    if (isinstance(value, bool) and bool not in types) or not isinstance(value, types):
        raise ScenarioError(field, f"expected {_type_name(types)}, got {value!r}", source)
    if isinstance(value, float) and not math.isfinite(value) and field not in INFINITE_OK:
        raise ScenarioError(field, f"must be finite, got {value!r}", source)


def _check_section(name: str, table: Mapping[str, Any], source: str, prefix: str) -> None:
    schema = SCHEMA[name]
    for key, value in table.items():
        field = f"{prefix}{key}" if prefix else key
        if key not in schema:
            raise ScenarioError(
                field, f"unknown key{did_you_mean(key, schema)}; valid keys here: "
                f"{', '.join(sorted(schema))}", source
            )
        _check_type(field, value, schema[key], source)


def _positive(d: Mapping[str, Any], key: str, field: str, source: str, allow_zero=False) -> None:
    v = d[key]
    if not (isinstance(v, NUM) and not isinstance(v, bool) and math.isfinite(v)
            and (v >= 0 if allow_zero else v > 0)):
        raise ScenarioError(field, f"must be {'>= 0' if allow_zero else '> 0'}, got {v!r}", source)


def validate(data: Mapping[str, Any], source: str = "<dict>") -> dict[str, Any]:
    """Check every field of a scenario dict and return it with defaults filled in."""
    if not isinstance(data, Mapping):
        raise ScenarioError("<root>", "a scenario must be a table", source)
    _check_section("", data, source, "")
    d = copy.deepcopy(dict(data))
    for key, default in DEFAULTS.items():
        if isinstance(default, dict):
            merged = copy.deepcopy(default)
            merged.update(d.get(key, {}))
            d[key] = merged
        else:
            d.setdefault(key, default)
    for section in ("rates", "plant", "formation", "trajectory", "kinematic", "dynamics", "payload",
                    "disturbance", "environment", "avoidance", "laser", "analysis", "faults",
                    "safety"):
        if section == "trajectory":
            _check_type("trajectory.kind", d["trajectory"]["kind"], str, source)
            continue
        _check_section(section, {k: v for k, v in data.get(section, {}).items()}, source,
                       section + ".")
    if "duration" not in d:
        raise ScenarioError("duration", "missing: the simulated time [s]", source)
    _positive(d, "duration", "duration", source)
    if d["duration"] > 1e6:
        raise ScenarioError("duration", f"unreasonably long: {d['duration']} s", source)
    for k in ("plant_hz", "control_hz"):
        _positive(d["rates"], k, f"rates.{k}", source)
    ratio = d["rates"]["plant_hz"] / d["rates"]["control_hz"]
    if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
        raise ScenarioError(
            "rates.plant_hz", "must be an integer multiple of rates.control_hz", source
        )
    _check_sizes(d, source)
    engine = d["plant"]["engine"]
    if engine not in PLANT_ENGINES:
        raise ScenarioError("plant.engine", f"unknown engine {engine!r}"
                            f"{did_you_mean(engine, PLANT_ENGINES)}; valid: "
                            f"{', '.join(PLANT_ENGINES)}", source)
    robots = d.get("robots")
    if not robots:
        raise ScenarioError("robots", "missing: at least 3 [[robots]] tables", source)
    if len(robots) < 3:
        raise ScenarioError("robots", f"a formation needs n >= 3 robots, got {len(robots)}",
                            source)
    for i, rob in enumerate(robots):
        f = f"robots.{i}"
        if not isinstance(rob, Mapping):
            raise ScenarioError(f, "each robot must be a table", source)
        _check_section("robots", rob, source, f + ".")
        if "model" not in rob:
            raise ScenarioError(f + ".model", "missing: a bundled robot name or a table", source)
        if "initial" not in rob:
            raise ScenarioError(f + ".initial", "missing: {x, y, yaw} of the platform", source)
        _check_section("robots.initial", rob["initial"], source, f + ".initial.")
        for key in ("arm_initial", "arm_desired"):
            for j, val in enumerate(rob.get(key, [])):
                if isinstance(val, bool) or not isinstance(val, NUM) or not math.isfinite(val):
                    raise ScenarioError(f"{f}.{key}.{j}", f"must be a finite number, got {val!r}",
                                        source)
        if "kinematic" in rob:
            _check_section("kinematic", rob["kinematic"], source, f + ".kinematic.")
    dyn = d["dynamics"]
    if dyn["mode"] not in ("off", "fixed", "adaptive"):
        raise ScenarioError(
            "dynamics.mode", f"unknown mode {dyn['mode']!r}"
            f"{did_you_mean(dyn['mode'], ('off', 'fixed', 'adaptive'))}; valid: off, fixed, "
            "adaptive", source)
    _check_solvers(d, source)
    _check_kinematic_table(d["kinematic"], "kinematic", source)
    for i, rob in enumerate(robots):
        if isinstance(rob.get("kinematic"), Mapping):
            _check_kinematic_table(rob["kinematic"], f"robots.{i}.kinematic", source)
    if isinstance(d.get("shape"), Mapping):
        _check_shape_table(d["shape"], source)
    labels: dict[str, int] = {}
    for i, rob in enumerate(robots):
        label = rob.get("label")
        if label is not None:
            if label in labels:
                raise ScenarioError(f"robots.{i}.label", f"{label!r} is robots.{labels[label]}"
                                    "'s label too: labels name the robots in the results, "
                                    "they must differ", source)
            labels[label] = i
    pe = dyn["parameter_error"]
    if not (0 <= pe < 1):
        raise ScenarioError("dynamics.parameter_error", f"must be in [0, 1), got {pe!r}", source)
    _positive(d["payload"], "mass", "payload.mass", source, allow_zero=True)
    _positive(d["payload"], "attach_time", "payload.attach_time", source, allow_zero=True)
    pm = d["payload"]["model"]
    if pm not in PAYLOAD_MODELS:
        raise ScenarioError("payload.model", f"unknown model {pm!r}"
                            f"{did_you_mean(pm, PAYLOAD_MODELS)}; valid: "
                            f"{', '.join(PAYLOAD_MODELS)}", source)
    if pm == "rigid" and engine != "mujoco":
        raise ScenarioError("payload.model", "a rigid object needs plant.engine = 'mujoco' "
                            "(the Pinocchio plant carries point masses)", source)
    size = d["payload"]["size"]
    if len(size) != 3 or not all(isinstance(x, NUM) and not isinstance(x, bool)
                                 and math.isfinite(x) and x > 0 for x in size):
        raise ScenarioError("payload.size", f"must be 3 extents > 0 [m], got {size!r}", source)
    if pm == "rigid" and d["payload"]["mass"] <= 0:
        raise ScenarioError("payload.mass", "a rigid object needs a mass > 0 kg", source)
    _positive(d["disturbance"], "amplitude", "disturbance.amplitude", source, allow_zero=True)
    _positive(d["disturbance"], "frequency", "disturbance.frequency", source)
    an = d["analysis"]
    an.setdefault("transient_s", d["duration"] / 4)
    _positive(an, "transient_s", "analysis.transient_s", source, allow_zero=True)
    if an["transient_s"] >= d["duration"]:
        raise ScenarioError("analysis.transient_s", "must be shorter than the run", source)
    for k in ("position_tolerance", "angle_tolerance"):
        _positive(an, k, f"analysis.{k}", source)
    fl = d["faults"]
    fl.setdefault("breakdown_after_s", an["transient_s"])
    _positive(fl, "breakdown_after_s", "faults.breakdown_after_s", source, allow_zero=True)
    for k in ("noise_q", "noise_v", "unresponsive_at"):
        _positive(fl, k, f"faults.{k}", source, allow_zero=True)
    for k in ("breakdown_position_m", "breakdown_angle_rad"):
        _positive(fl, k, f"faults.{k}", source)
    if fl["delay_steps"] < 0 or fl["delay_steps"] > 1000:
        raise ScenarioError("faults.delay_steps", "must be in [0, 1000]", source)
    if not 0 <= fl["drop_probability"] < 1:
        raise ScenarioError("faults.drop_probability", "must be in [0, 1)", source)
    if fl["on_breakdown"] not in ("stop", "continue"):
        raise ScenarioError("faults.on_breakdown", "must be 'stop' or 'continue'", source)
    ur = fl.get("unresponsive_robot")
    if ur is not None and not 0 <= ur < len(robots):
        raise ScenarioError("faults.unresponsive_robot",
                            f"must be a robot index in [0, {len(robots)}), got {ur}", source)
    if d["formation"]["jacobian_at"] not in ("actual", "desired"):
        raise ScenarioError("formation.jacobian_at", "must be 'actual' or 'desired'", source)
    if d["seed"] < 0 or d["seed"] >= 2**63:
        raise ScenarioError("seed", f"must be an integer in [0, 2^63), got {d['seed']}", source)
    av, la = d["avoidance"], d["laser"]
    for k in ("k_u", "k_omega", "d_o"):
        _positive(av, k, f"avoidance.{k}", source)
    for k in ("fov", "max_range"):
        _positive(la, k, f"laser.{k}", source)
    if la["fov"] > 2 * math.pi + 1e-9:
        raise ScenarioError("laser.fov", f"must be at most 2 pi rad, got {la['fov']}", source)
    if la["n_beams"] < 1 or la["n_beams"] > 100_000:
        raise ScenarioError("laser.n_beams", f"must be in [1, 100000], got {la['n_beams']}",
                            source)
    _positive(la, "noise_std", "laser.noise_std", source, allow_zero=True)
    mxy = la["mount_xy"]
    if len(mxy) != 2 or not all(isinstance(x, NUM) and not isinstance(x, bool)
                                and math.isfinite(x) for x in mxy):
        raise ScenarioError("laser.mount_xy", f"must be [forward, left] in m, got {mxy!r}",
                            source)
    imp = d["avoidance"]["impedance"]
    if len(imp) != 3 or not all(isinstance(x, NUM) and x > 0 for x in imp):
        raise ScenarioError("avoidance.impedance", "must be [I, B, K], all > 0", source)
    _positive(av, "teammate_gap", "avoidance.teammate_gap", source, allow_zero=True)
    sa = d["safety"]
    _positive(sa, "stop_distance", "safety.stop_distance", source, allow_zero=True)
    for k in ("slow_distance", "resume_rate", "blocked_timeout"):
        _positive(sa, k, f"safety.{k}", source)
    if not sa["slow_distance"] > sa["stop_distance"]:
        raise ScenarioError("safety.slow_distance", f"must be > safety.stop_distance "
                            f"({sa['stop_distance']} m), got {sa['slow_distance']} m", source)
    return d


#: the QP options of ``[kinematic] qp`` (``mobman.control.kinematic.qp.QPController`` keywords) and
#: their
#: types, checked at load whether the QP is used or not
QP_OPTIONS: dict[str, Any] = {
    "task": str, "task_weight": NUM, "secondary_weight": NUM, "regularization": NUM,
    "acceleration_limit": (NUM, list), "position_limit_margin": NUM, "damper_gain": NUM,
    "damper_distances": list, "solver_options": dict, "slack_weight": NUM, "max_dampers": int,
}


def _check_kinematic_table(table: Mapping[str, Any], field: str, source: str) -> None:
    """Element types of the list-valued gains and the QP options' types."""
    for key in ("K", "L_K", "D", "L_D", "W", "k_v"):
        value = table.get(key)
        if isinstance(value, list):
            for j, x in enumerate(value):
                if isinstance(x, bool) or not isinstance(x, NUM) or not math.isfinite(x):
                    raise ScenarioError(f"{field}.{key}.{j}", f"must be a finite number, got "
                                        f"{x!r}", source)
    qp = table.get("qp")
    if isinstance(qp, Mapping):
        for key, value in qp.items():
            if key not in QP_OPTIONS:
                raise ScenarioError(f"{field}.qp.{key}", f"unknown QP option"
                                    f"{did_you_mean(key, QP_OPTIONS)}; valid: "
                                    f"{', '.join(sorted(QP_OPTIONS))}", source)
            _check_type(f"{field}.qp.{key}", value, QP_OPTIONS[key], source)


def _check_shape_table(shape: Mapping[str, Any], source: str) -> None:
    """Every shape entry a number or a list of numbers, ``times`` increasing numbers, and the
    lists as long as ``times``.
    """
    times = shape.get("times")
    if times is not None:
        if not isinstance(times, list) or not times:
            raise ScenarioError("shape.times", f"must be a list of times [s], got {times!r}",
                                source)
        for j, x in enumerate(times):
            if isinstance(x, bool) or not isinstance(x, NUM) or not math.isfinite(x):
                raise ScenarioError(f"shape.times.{j}", f"must be a finite time [s], got {x!r}",
                                    source)
        if any(b <= a for a, b in zip(times, times[1:], strict=False)):
            raise ScenarioError("shape.times", f"must increase, got {times}", source)
    for key, value in shape.items():
        if key == "times":
            continue
        values = value if isinstance(value, list) else [value]
        for j, x in enumerate(values):
            if isinstance(x, bool) or not isinstance(x, NUM) or not math.isfinite(x):
                where = f"shape.{key}.{j}" if isinstance(value, list) else f"shape.{key}"
                raise ScenarioError(where, f"must be a finite number, got {x!r}", source)
        if isinstance(value, list) and times is not None and len(value) != len(times):
            raise ScenarioError(f"shape.{key}", f"has {len(value)} values for "
                                f"{len(times)} shape.times", source)


#: bounds of the size-like inputs: what one run on this machine class can hold and compute in
#: reasonable time (the recording's size is checked against the machine's memory when built)
MAX_ROBOTS = 1000
MAX_OBSTACLES = 10_000
MAX_WAYPOINTS = 100_000
MAX_SHAPE_TIMES = 100_000


def _check_sizes(d: Mapping[str, Any], source: str) -> None:
    """Counts of robots, obstacles, spline waypoints and shape key times within their bounds."""
    for field, items, limit, name in (
        ("robots", d.get("robots") or [], MAX_ROBOTS, "MAX_ROBOTS"),
        ("environment.obstacles", d["environment"].get("obstacles") or [], MAX_OBSTACLES,
         "MAX_OBSTACLES"),
        ("trajectory.times", d["trajectory"].get("times") or [], MAX_WAYPOINTS,
         "MAX_WAYPOINTS"),
        ("trajectory.points", d["trajectory"].get("points") or [], MAX_WAYPOINTS,
         "MAX_WAYPOINTS"),
        ("shape.times", (d.get("shape") or {}).get("times") or [], MAX_SHAPE_TIMES,
         "MAX_SHAPE_TIMES"),
    ):
        if isinstance(items, list) and len(items) > limit:
            raise ScenarioError(field, f"{len(items)} entries: more than the {limit} one run "
                                f"accepts (mobman.experiments.scenario.{name})", source)


def _check_solvers(d: Mapping[str, Any], source: str) -> None:
    """Every ``kinematic.solver`` (and per-robot one) names an installed QP backend, used or not:
    a typo must not wait for the day the QP is switched on.
    """
    from mobman.control.kinematic.qp import available_qp_solvers

    installed = available_qp_solvers()
    places = [("kinematic.solver", d["kinematic"].get("solver"))]
    places += [(f"robots.{i}.kinematic.solver", r.get("kinematic", {}).get("solver"))
               for i, r in enumerate(d.get("robots", [])) if isinstance(r, Mapping)
               and isinstance(r.get("kinematic"), Mapping)]
    for field, name in places:
        if name is not None and name not in installed:
            raise ScenarioError(
                field, f"unknown or uninstalled QP solver {name!r}"
                f"{did_you_mean(name, installed)}; installed: {', '.join(installed)}", source)


def parse_value(text: str) -> Any:
    """Parse an override value as a TOML literal (``3``, ``0.5``, ``"x"``, ``[1, 2]``,
    ``true``), falling back to the raw string.
    """
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        try:
            return json.loads(text)
        except json.JSONDecodeError:
            return text


def _set_dotted(d: dict[str, Any], key: str, value: Any) -> None:
    """``d[key] = value`` for a dotted key (list indices as numbers), creating tables."""
    parts = key.split(".")
    if not all(parts):
        raise ScenarioError(key, "empty part in the dotted key")
    node: Any = d
    for j, part in enumerate(parts[:-1]):
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ScenarioError(key, f"no list element {part!r}")
            node = node[int(part)]
        else:
            if part not in node:
                node[part] = {}
            node = node[part]
            if not isinstance(node, (dict, list)):
                raise ScenarioError(".".join(parts[: j + 1]), "is not a table")
    last = parts[-1]
    if isinstance(node, list):
        if not last.isdigit() or int(last) >= len(node):
            raise ScenarioError(key, f"no list element {last!r}")
        node[int(last)] = value
    else:
        node[last] = value


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply ``"dotted.key=value"`` overrides (list indices as numbers: ``robots.0.label``)."""
    d = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ScenarioError(str(item), "an override must look like dotted.key=value")
        key, text = item.split("=", 1)
        _set_dotted(d, key.strip(), parse_value(text.strip()))
    return d


def apply_override_values(data: Mapping[str, Any], values: Mapping[str, Any]) -> dict[str, Any]:
    """Apply ``{dotted.key: value}`` overrides (values as Python objects, not TOML text)."""
    if not isinstance(values, Mapping):
        raise ScenarioError("<overrides>", f"must be a dict of dotted keys, got "
                            f"{type(values).__name__}")
    d = copy.deepcopy(dict(data))
    for key, value in values.items():
        if not isinstance(key, str):
            raise ScenarioError(repr(key), "override keys must be dotted strings")
        _set_dotted(d, key.strip(), copy.deepcopy(value))
    return d


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, with errors that name the file."""
    p = Path(path)
    try:
        text = read_regular(p, MAX_TOML_BYTES)
    except UnsafeFileError as exc:
        problem = str(exc)
        if problem.startswith("file too large"):
            problem = f"file larger than 5 MB ({problem})"
        elif problem.startswith("cannot open"):
            problem = "cannot read" + problem[len("cannot open"):]
        elif problem == "not a regular file":  # a directory, a FIFO, a device
            problem = "cannot read: not a regular file"
        raise ScenarioError("<file>", problem, str(p)) from None
    try:
        return tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError("<file>", f"not valid TOML: {exc}", str(p)) from None
    except RecursionError:
        raise ScenarioError("<file>", "TOML nested too deeply", str(p)) from None


def load_scenario(
    path: str | Path, overrides: Sequence[str] = (), values: Mapping[str, Any] | None = None
) -> Scenario:
    """Read, override and validate a scenario file.

    Args:
        path: the TOML file.
        overrides: ``"dotted.key=value"`` items (``--set``), applied first.
        values: ``{dotted.key: value}`` overrides as Python values, applied next.

    """
    raw = read_toml(path)
    raw = apply_overrides(raw, overrides)
    if values:
        raw = apply_override_values(raw, values)
    try:
        sc = Scenario.from_dict(raw, str(path), Path(path).resolve().parent)
    except ScenarioError as exc:
        raise attribute(exc, str(path), overrides, values) from None
    sc.overrides = tuple(overrides) + tuple(f"{k}={v!r}" for k, v in (values or {}).items())
    return sc


def attribute(exc: ScenarioError, path: str, overrides: Sequence[str] = (),
              values: Mapping[str, Any] | None = None) -> ScenarioError:
    """``exc`` citing the ``--set`` item (or override value) that set its field, else the
    file: an error caused by ``--set`` names the ``--set``, not the TOML file.
    """
    field = exc.field
    keys = [(item.split("=", 1)[0].strip(), f"--set {item}") for item in overrides
            if "=" in item] + [(k, f"override {k}={v!r}") for k, v in (values or {}).items()]
    for key, where in reversed(keys):  # the last override of a key wins
        if field == key or field.startswith(key + ".") or key.startswith(field + "."):
            return ScenarioError(field, exc.problem, f"{path} ({where})")
    return ScenarioError(field, exc.problem, exc.source or path)
