"""Validation of a scenario dict (:func:`validate`): the one place where its fields are checked.

Every error is a :class:`mobman.errors.ScenarioError` naming the field; what passes is turned
into the typed :class:`mobman.experiments.config.ScenarioConfig` once, and nothing downstream
checks types again.
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping
from typing import Any

from mobman.errors import MobmanError, ScenarioError, did_you_mean
from mobman.experiments.scenario_schema import (
    DEFAULTS,
    DEPLOYMENT_CLOCKS,
    DEPLOYMENT_MODES,
    INFEASIBLE,
    INFINITE_OK,
    KEY_PREFIX_PATTERN,
    LATER_PRISMS,
    MAX_OBSTACLES,
    MAX_QP_NUMBER,
    MAX_ROBOTS,
    MAX_SHAPE_TIMES,
    MAX_WAYPOINTS,
    NUM,
    OBSTACLE_RANGES,
    PAYLOAD_MODELS,
    PLANT_ENGINES,
    QP_OPTIONS,
    RANGES,
    SCHEMA,
)
from mobman.robots.spec import range_text

__all__ = ["validate"]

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


def _check_deployment(d: dict[str, Any], source: str) -> None:
    """``[deployment]`` and ``[network]`` (docs/deployment.md)."""
    dep, net = d["deployment"], d["network"]
    if dep["mode"] not in DEPLOYMENT_MODES:
        raise ScenarioError("deployment.mode", f"unknown mode {dep['mode']!r}"
                            f"{did_you_mean(dep['mode'], DEPLOYMENT_MODES)}; valid: "
                            f"{', '.join(DEPLOYMENT_MODES)}", source)
    for k, valid in (("clock", DEPLOYMENT_CLOCKS), ("later_prisms", LATER_PRISMS)):
        if dep[k] not in valid:
            raise ScenarioError(f"deployment.{k}", f"unknown value {dep[k]!r}"
                                f"{did_you_mean(str(dep[k]), valid)}; valid: "
                                f"{', '.join(valid)}", source)
    rpp = dep["robots_per_process"]
    if not 1 <= rpp <= MAX_ROBOTS:
        raise ScenarioError("deployment.robots_per_process",
                            f"must be an integer in [1, {MAX_ROBOTS}], got {rpp}", source)
    for k in ("deadline_s", "startup_timeout_s", "lost_after_s", "heartbeat_s"):
        _positive(dep, k, f"deployment.{k}", source)
    if dep["heartbeat_s"] >= dep["lost_after_s"]:
        raise ScenarioError("deployment.heartbeat_s", f"must be shorter than "
                            f"deployment.lost_after_s ({dep['lost_after_s']} s), got "
                            f"{dep['heartbeat_s']}", source)
    if not re.match(KEY_PREFIX_PATTERN, dep["key_prefix"]):
        raise ScenarioError("deployment.key_prefix", f"{dep['key_prefix']!r} is not a key "
                            "prefix (segments of letters, digits, '_' or '-' separated by "
                            "'/', no wildcard)", source)
    listen = dep["listen"]
    if listen and not re.match(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$", listen):
        raise ScenarioError("deployment.listen", f"{listen!r} is not a Zenoh endpoint "
                            "(e.g. tcp/127.0.0.1:7447)", source)
    for k in ("latency_s", "jitter_s"):
        _positive(net, k, f"network.{k}", source, allow_zero=True)
    if not (isinstance(net["loss"], NUM) and 0 <= net["loss"] < 1):
        raise ScenarioError("network.loss", f"must be in [0, 1), got {net['loss']!r}", source)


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
                    "safety", "envelope", "task", "acquisition", "deployment", "network"):
        if section == "trajectory":
            _check_type("trajectory.kind", d["trajectory"]["kind"], str, source)
            continue
        _check_section(section, {k: v for k, v in data.get(section, {}).items()}, source,
                       section + ".")
    _check_ranges(d, source)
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
    _check_numbers(d["formation"], ("k1", "k2"), "formation", source)
    _check_numbers(dyn, ("K_v", "L_v", "dead_zone", "mass_ratio"), "dynamics", source)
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
    for k in ("position_threshold_m", "angle_threshold_rad", "speed_m_s", "rate_rad_s",
              "settle_position_m", "settle_angle_rad", "settle_timeout_s"):
        _positive(d["acquisition"], k, f"acquisition.{k}", source)
    tk = d["task"]
    for k in ("tolerance_m", "tolerance_rad"):
        _positive(tk, k, f"task.{k}", source)
    if not 0.0 < tk["min_trajectory_fraction"] <= 1.0:
        raise ScenarioError("task.min_trajectory_fraction", f"must be in (0, 1], got "
                            f"{tk['min_trajectory_fraction']!r}", source)
    if tk["infeasible"] not in INFEASIBLE:
        raise ScenarioError("task.infeasible", f"unknown value {tk['infeasible']!r}"
                            f"{did_you_mean(str(tk['infeasible']), INFEASIBLE)}; valid: "
                            f"{', '.join(INFEASIBLE)}", source)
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
    _check_deployment(d, source)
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
    if len(imp) != 3:
        raise ScenarioError("avoidance.impedance", "must be [I, B, K], all > 0", source)
    _positive(av, "teammate_gap", "avoidance.teammate_gap", source, allow_zero=True)
    sa = d["safety"]
    _positive(sa, "stop_distance", "safety.stop_distance", source, allow_zero=True)
    for k in ("slow_distance", "resume_rate", "blocked_timeout", "filter_rate"):
        _positive(sa, k, f"safety.{k}", source)
    for k in ("filter_margin", "filter_response_s"):
        _positive(sa, k, f"safety.{k}", source, allow_zero=True)
    if not sa["slow_distance"] > sa["stop_distance"]:
        raise ScenarioError("safety.slow_distance", f"must be > safety.stop_distance "
                            f"({sa['stop_distance']} m), got {sa['slow_distance']} m", source)
    return d



def _check_numbers(table: Mapping[str, Any], keys: tuple[str, ...], field: str,
                   source: str) -> None:
    """Every element of the list-valued ``keys`` of ``table`` a finite number."""
    for key in keys:
        value = table.get(key)
        if isinstance(value, list):
            for j, x in enumerate(value):
                if isinstance(x, bool) or not isinstance(x, NUM) or not math.isfinite(x):
                    raise ScenarioError(f"{field}.{key}.{j}", f"must be a finite number, got "
                                        f"{x!r}", source)


def _check_kinematic_table(table: Mapping[str, Any], field: str, source: str) -> None:
    """Element types of the list-valued gains and the QP options' types."""
    _check_numbers(table, ("K", "L_K", "D", "L_D", "W", "k_v"), field, source)
    qp = table.get("qp")
    if isinstance(qp, Mapping):
        for key, value in qp.items():
            if key not in QP_OPTIONS:
                raise ScenarioError(f"{field}.qp.{key}", f"unknown QP option"
                                    f"{did_you_mean(key, QP_OPTIONS)}; valid: "
                                    f"{', '.join(sorted(QP_OPTIONS))}", source)
            _check_type(f"{field}.qp.{key}", value, QP_OPTIONS[key], source)
        _check_numbers(qp, ("acceleration_limit", "damper_distances"), f"{field}.qp", source)
        for key, value in qp.items():
            if key != "solver_options":
                _in_range(f"{field}.qp.{key}", value, (-MAX_QP_NUMBER, MAX_QP_NUMBER, True),
                          source)
        if isinstance(qp.get("solver_options"), Mapping):
            from mobman.control.kinematic.backends import check_solver_options

            try:
                check_solver_options(qp["solver_options"])
            except MobmanError as exc:
                raise ScenarioError(f"{field}.qp.solver_options", str(exc), source) from None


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




def _in_range(field: str, value: Any, bounds: tuple[float, float, bool], source: str,
              nested: bool = False) -> None:
    """A number, or every element of a list (of lists with ``nested``), real and within
    ``bounds`` (lowest, highest, lowest allowed?); other values (text, tables, None) are
    typed elsewhere.
    """
    if isinstance(value, list):
        for j, x in enumerate(value):
            if isinstance(x, bool) or not isinstance(x, (list, *NUM) if nested else NUM):
                raise ScenarioError(f"{field}.{j}", f"must be a finite number, got {x!r}",
                                    source)
            _in_range(f"{field}.{j}", x, bounds, source, nested)
        return
    if isinstance(value, bool) or not isinstance(value, NUM):
        return
    lo, hi, lo_ok = bounds
    if math.isnan(value) or (math.isinf(value) and not math.isinf(hi)):
        raise ScenarioError(field, f"must be finite, got {value!r}", source)
    if value > hi or value < lo or (value == lo and not lo_ok):
        raise ScenarioError(field, f"must be {range_text(bounds)}, got {value!r} (outside "
                            "the physical range: scenario_schema.RANGES)", source)


def _check_ranges(d: Mapping[str, Any], source: str) -> None:
    """Every numeric field (and list element) within its physical range
    (:data:`mobman.experiments.scenario_schema.RANGES`), bools refused in numeric lists.
    """
    robots = [r for r in d.get("robots") or [] if isinstance(r, Mapping)]
    for field, bounds in RANGES.items():
        parts = field.split(".")
        if parts[0] == "robots":
            for i, rob in enumerate(robots):
                node: Any = rob
                for part in parts[1:]:
                    node = node.get(part) if isinstance(node, Mapping) else None
                _in_range(f"robots.{i}.{'.'.join(parts[1:])}", node, bounds, source)
        elif len(parts) == 1:
            for key, value in (d.get(field) or {}).items():
                if field == "shape" and key == "times":
                    continue  # times [s], checked with the shape's lists
                _in_range(f"{field}.{key}", value, bounds, source, nested=field == "trajectory")
        else:
            _in_range(field, (d.get(parts[0]) or {}).get(parts[1]), bounds, source)
    for i, rob in enumerate(robots):
        for key, value in (rob.get("kinematic") or {}).items():
            bounds = RANGES.get(f"kinematic.{key}")
            if bounds is not None:
                _in_range(f"robots.{i}.kinematic.{key}", value, bounds, source)
    obstacles = (d.get("environment") or {}).get("obstacles")
    for k, ob in enumerate(obstacles if isinstance(obstacles, list) else []):
        for key, value in (ob.items() if isinstance(ob, Mapping) else ()):
            bounds = OBSTACLE_RANGES.get(key)
            if bounds is not None:
                field = f"environment.obstacles.{k}.{key}"
                if isinstance(value, bool) or (value is not None and not isinstance(
                        value, (list, *NUM))):
                    raise ScenarioError(field, f"must be a number or a list of numbers, got "
                                        f"{value!r}", source)
                _in_range(field, value, bounds, source)
    hand = (d.get("formation") or {}).get("handedness")
    for j, h in enumerate(hand if isinstance(hand, list) else [hand]):
        if h is not None and (isinstance(h, bool) or h not in (-1, 1)):
            where = f"formation.handedness.{j}" if isinstance(hand, list) else \
                "formation.handedness"
            raise ScenarioError(where, f"must be +1 or -1, got {h!r}", source)
