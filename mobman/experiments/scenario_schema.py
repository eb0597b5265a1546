"""The scenario schema (TOML): every section, key, type and default, documented by example.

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
floor = 0.0                # smallest parameter scale of the adaptation gain (relative)
saturate = "all"           # v_ref clipped to the command envelope: all | platform | none
projection = "box"         # estimates kept in the box of physical parameters, or "none"
mass_ratio = [0.25, 4.0]   # every body's mass within these multiples of its estimate
payload_capacity = 5.0     # [kg] the end-effector may carry beyond its estimate
size_margin = 1.5          # factor on every body's radius in the bounds
dead_zone = 0.0            # [velocity units] no adaptation within this velocity error
noise_dead_zone = 2.0      # plus this many standard deviations of the estimated noise
step_gain = 1.0            # largest gain of one sampled adaptation step (> 2 diverges)

[envelope]                 # the envelope supervisor: a controlled stop when a robot leaves it
enabled = true
velocity_ratio = 2.0       # a measured velocity beyond this multiple of its limit ...
hold_s = 0.25              # ... for this long [s]
velocity_error_ratio = 1.0 # |v_c - v| beyond this multiple of the limit ...
velocity_error_hold_s = 1.0  # ... for this long [s]
joint_limit_margin = 0.1   # [rad or m] beyond a joint's position limits
at_bound_fraction = 0.5    # more than this share of a robot's estimates at a bound ...
at_bound_s = 5.0           # ... for this long [s]
error_m = 1.0              # formation error growth beyond its start [m] ...
error_rad = 1.0            # ... [rad]
stop_time_s = 1.0          # [s] the controlled stop ramps every input to zero within this
rest_ratio = 0.02          # at rest: every velocity below this share of its limit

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
filter = true              # control barrier functions on the platforms' commands (docs/safety.md)
filter_margin = 0.05       # [m] clearance the filter keeps between footprints
filter_rate = 1.0          # [1/s] a clearance may shrink at most at this rate times itself
filter_response_s = 0.3    # [s] time the platforms' velocities take to follow a command

[acquisition]              # from a start far from the formation: move into it, then track
enabled = true
position_threshold_m = 1.0 # [m] start errors beyond which the team moves into the formation
angle_threshold_rad = 1.0  # [rad] ... (psi, beta...); experiment 1 starts at 0.90 m, 0.72 rad
speed_m_s = 0.3            # [m/s] fastest change of a position or length during the move
rate_rad_s = 0.3           # [rad/s] fastest change of an angle during the move
settle_position_m = 0.05   # [m] error within which tracking starts ...
settle_angle_rad = 0.05    # [rad] ...
settle_timeout_s = 20.0    # [s] tracking starts at the latest this long after the move
servo_speed_share = 0.9    # share of each platform's steady servo speed the move may need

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

[deployment]               # where the layers run (docs/deployment.md)
mode = "process"           # one process, or "zenoh": every node its own process on Eclipse Zenoh
robots_per_process = 1     # robots a robot node hosts
clock = "simulated"        # lock-step on the plant's clock, or "wall": the plant paced by the
                           # wall clock, every robot node stepping at the control rate on its own
later_prisms = "formation" # each later prism's controller (eq. 7) on the formation node, or
                           # "robot": on its robot's node (Remark 6)
launch = true              # start the nodes (false: they are started by hand, `mobman node`)
key_prefix = "mobman"      # the messages' keys: <key_prefix>/state, .../command/<node>, ...
deadline_s = 1.0           # [s wall] a node waits this long for the current step's message, then
                           # holds the last one (counted late)
startup_timeout_s = 120.0  # [s wall] the nodes have this long to start (and load their kernels)
lost_after_s = 2.0         # [s wall] a node silent this long (or its liveliness gone) is lost
heartbeat_s = 0.05         # [s wall] a node's heartbeat after this long without another message
listen = ""                # the plant node's endpoint ("": tcp/127.0.0.1 on a free port)
zenoh = {}                 # more Zenoh settings: {"transport/link/tls/root_ca_certificate" = ...}

[network]                  # faults added at the sending side of every Zenoh link
latency_s = 0.0            # [s] added delay (in simulated time in lock-step)
jitter_s = 0.0             # [s] uniform extra delay in [0, jitter_s]
loss = 0.0                 # probability that a message is dropped, in [0, 1)

[analysis]
transient_s = 15.0         # default: a quarter of the run
position_tolerance = 0.02  # [m]
angle_tolerance = 0.02     # [rad]

[task]                     # did the run do its task? (summary.json task; exit code 6 if not)
tolerance_m = 0.05         # [m] largest formation error after the transient, positions
tolerance_rad = 0.05       # [rad] ... angles (psi, beta...)
min_trajectory_fraction = 0.99   # share of the planned trajectory the run must reach
infeasible = "refuse"      # a task beyond what the robots can do, found before the run:
                           # refuse (exit 2) | warn (run anyway; mobman run --allow-infeasible)
```
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["DEFAULTS", "DEPLOYMENT_CLOCKS", "DEPLOYMENT_MODES", "INFEASIBLE", "INFINITE_OK",
           "KEY_PREFIX_PATTERN", "LATER_PRISMS", "MAX_OBSTACLES", "MAX_ROBOTS",
           "MAX_SHAPE_TIMES", "MAX_WAYPOINTS", "NUM", "PAYLOAD_MODELS", "PLANT_ENGINES",
           "QP_OPTIONS", "SCHEMA"]

#: the number types of a numeric field (an integer is accepted where a number is expected)
NUM = (int, float)
#: the simulated robots' engines (``[plant] engine``)
PLANT_ENGINES = ("pinocchio", "mujoco")
#: what the checks before a run do with a task beyond what the robots can do (``[task]
#: infeasible``)
INFEASIBLE = ("refuse", "warn")
#: where the layers run (``[deployment] mode``)
DEPLOYMENT_MODES = ("process", "zenoh")
#: the deployed nodes' clock (``[deployment] clock``)
DEPLOYMENT_CLOCKS = ("simulated", "wall")
#: where the later prisms' controllers run (``[deployment] later_prisms``)
LATER_PRISMS = ("formation", "robot")
#: a message key prefix (``[deployment] key_prefix``): segments of letters, digits, ``_``,
#: ``-`` separated by ``/``, no wildcard
KEY_PREFIX_PATTERN = r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$"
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
        "faults": dict, "plant": dict, "safety": dict, "envelope": dict, "task": dict,
        "acquisition": dict, "deployment": dict, "network": dict,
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
        "floor": NUM, "saturate": str, "projection": str, "mass_ratio": list,
        "payload_capacity": NUM, "size_margin": NUM, "dead_zone": (NUM, list),
        "noise_dead_zone": NUM, "step_gain": NUM,
    },
    "envelope": {"enabled": bool, "velocity_ratio": NUM, "hold_s": NUM,
                 "velocity_error_ratio": NUM, "velocity_error_hold_s": NUM,
                 "joint_limit_margin": NUM, "at_bound_fraction": NUM, "at_bound_s": NUM,
                 "error_m": NUM, "error_rad": NUM, "stop_time_s": NUM, "rest_ratio": NUM},
    "payload": {"mass": NUM, "attach_time": NUM, "model": str, "size": list},
    "disturbance": {"amplitude": NUM, "frequency": NUM},
    "environment": {"arm_clearance_height": NUM, "obstacles": list},
    "avoidance": {"enabled": bool, "k_u": NUM, "k_omega": NUM, "d_o": NUM, "impedance": list,
                  "teammate_gap": NUM},
    "safety": {"governor": bool, "slow_distance": NUM, "stop_distance": NUM,
               "resume_rate": NUM, "blocked_timeout": NUM, "filter": bool, "filter_margin": NUM,
               "filter_rate": NUM, "filter_response_s": NUM},
    "acquisition": {"enabled": bool, "position_threshold_m": NUM, "angle_threshold_rad": NUM,
                    "speed_m_s": NUM, "rate_rad_s": NUM, "settle_position_m": NUM,
                    "settle_angle_rad": NUM, "settle_timeout_s": NUM,
                    "servo_speed_share": NUM},
    "laser": {"fov": NUM, "n_beams": int, "max_range": NUM, "noise_std": NUM,
              "mount_xy": list},
    "analysis": {"transient_s": NUM, "position_tolerance": NUM, "angle_tolerance": NUM},
    "task": {"tolerance_m": NUM, "tolerance_rad": NUM, "min_trajectory_fraction": NUM,
             "infeasible": str},
    "deployment": {"mode": str, "robots_per_process": int, "clock": str, "later_prisms": str,
                   "launch": bool, "key_prefix": str,
                   "deadline_s": NUM, "startup_timeout_s": NUM, "lost_after_s": NUM,
                   "heartbeat_s": NUM, "listen": str, "zenoh": dict},
    "network": {"latency_s": NUM, "jitter_s": NUM, "loss": NUM},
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
        "floor": 0.0, "saturate": "all", "projection": "box", "mass_ratio": [0.25, 4.0],
        "payload_capacity": 5.0, "size_margin": 1.5, "dead_zone": 0.0,
        "noise_dead_zone": 2.0, "step_gain": 1.0,
    },
    "envelope": {"enabled": True, "velocity_ratio": 2.0, "hold_s": 0.25,
                 "velocity_error_ratio": 1.0, "velocity_error_hold_s": 1.0,
                 "joint_limit_margin": 0.1, "at_bound_fraction": 0.5, "at_bound_s": 5.0,
                 "error_m": 1.0, "error_rad": 1.0, "stop_time_s": 1.0, "rest_ratio": 0.02},
    "payload": {"mass": 0.0, "attach_time": 0.0, "model": "point", "size": [1.0, 1.0, 0.05]},
    "disturbance": {"amplitude": 0.0, "frequency": 0.5},
    "environment": {"arm_clearance_height": math.inf, "obstacles": []},
    "avoidance": {"enabled": True, "k_u": 0.5, "k_omega": 1.0, "d_o": 1.0,
                  "impedance": [1.0, 4.0, 4.0], "teammate_gap": 0.15},
    # below the 0.107 m at which experiment 2 passes its obstacles: the paper's runs unchanged
    # the filter's margin and rate: inactive all along experiments 1, 2 and ten_robots (their
    # platforms' clearances shrink at most at 0.63 times themselves per second there)
    "safety": {"governor": True, "slow_distance": 0.08, "stop_distance": 0.03,
               "resume_rate": 0.5, "blocked_timeout": 10.0, "filter": True,
               "filter_margin": 0.05, "filter_rate": 1.0, "filter_response_s": 0.3},
    # above experiment 1's start (0.90 m, 0.72 rad from the formation), which eq. 7 corrects
    "acquisition": {"enabled": True, "position_threshold_m": 1.0, "angle_threshold_rad": 1.0,
                    "speed_m_s": 0.3, "rate_rad_s": 0.3, "settle_position_m": 0.05,
                    "settle_angle_rad": 0.05, "settle_timeout_s": 20.0,
                    # 1 - SPEED_HEADROOM: the headroom the checks before a run leave a task
                    "servo_speed_share": 0.9},
    "laser": {"fov": math.pi, "n_beams": 91, "max_range": 4.0, "noise_std": 0.0,
              "mount_xy": [0.0, 0.0]},
    "analysis": {"position_tolerance": 0.02, "angle_tolerance": 0.02},
    # above the largest errors after the transient of experiments 1 (0.012 m, 0.011 rad),
    # 2 (0.011 m, 0.006 rad) and ten_robots (0.030 m, 0.006 rad); a governor that slowed the
    # team briefly may cost up to 1 % of the trajectory
    "task": {"tolerance_m": 0.05, "tolerance_rad": 0.05, "min_trajectory_fraction": 0.99,
             "infeasible": "refuse"},
    "deployment": {"mode": "process", "robots_per_process": 1, "clock": "simulated",
                   "later_prisms": "formation", "launch": True,
                   "key_prefix": "mobman",
                   "deadline_s": 1.0, "startup_timeout_s": 120.0, "lost_after_s": 2.0,
                   "heartbeat_s": 0.05, "listen": "", "zenoh": {}},
    "network": {"latency_s": 0.0, "jitter_s": 0.0, "loss": 0.0},
    "faults": {
        "noise_q": 0.0, "noise_v": 0.0, "delay_steps": 0, "drop_probability": 0.0,
        "saturation": False, "unresponsive_at": 0.0, "breakdown_position_m": 1.0,
        "breakdown_angle_rad": 1.0, "on_breakdown": "stop",
    },
}

#: the QP options of ``[kinematic] qp`` (keywords of
#: :class:`mobman.control.kinematic.qp.QPController`) and their types, checked at load whether the
#: QP is used or not
QP_OPTIONS: dict[str, Any] = {
    "task": str, "task_weight": NUM, "secondary_weight": NUM, "regularization": NUM,
    "acceleration_limit": (NUM, list), "position_limit_margin": NUM, "damper_gain": NUM,
    "damper_distances": list, "solver_options": dict, "slack_weight": NUM, "max_dampers": int,
}

#: bounds of the size-like inputs: what one run on this machine class can hold and compute in
#: reasonable time (the recording's size is checked against the machine's memory when built)
MAX_ROBOTS = 1000
MAX_OBSTACLES = 10_000
MAX_WAYPOINTS = 100_000
MAX_SHAPE_TIMES = 100_000


#: the physical ranges of the numeric fields: field -> (lowest, highest, lowest allowed?).
#: A list-valued field's every element is checked. Bounds from physics, not taste: a
#: gain beyond them makes the zero-order-hold loop at any control rate mobman accepts unstable
#: or the commanded speeds exceed any wheeled robot's by orders of magnitude; distances are
#: bounded by a site of 10 km, masses by what a team of mobile manipulators can carry.
RANGES: dict[str, tuple[float, float, bool]] = {
    "rates.plant_hz": (0.0, 1e6, False),            # [Hz] a microsecond step at the finest
    "rates.control_hz": (0.0, 1e5, False),          # [Hz]
    "formation.k1": (0.0, 100.0, False),            # saturation of eq. 7 [units of r / s]
    "formation.k2": (0.0, 1e3, False),              # slope of eq. 7 [1 / units of r]
    "kinematic.K": (0.0, 1e3, False),               # eq. 13 saturation [m/s, rad/s]
    "kinematic.L_K": (0.0, 1e3, False),             # eq. 13 slope [1/m, 1/rad]
    "kinematic.D": (0.0, 1e3, False),
    "kinematic.L_D": (0.0, 1e3, False),
    "kinematic.W": (0.0, 1e6, False),               # relative weights of J#
    "kinematic.damping": (0.0, 1.0, False),         # lambda^2
    "kinematic.w_threshold": (0.0, 1e3, False),
    "kinematic.k_v": (0.0, 1e3, True),              # [1/s]
    "kinematic.k_w": (0.0, 1e3, True),
    "dynamics.K_v": (0.0, 1e3, False),              # eq. 20 [1/s]
    "dynamics.L_v": (0.0, 1e3, False),
    "dynamics.adaptation_rate": (0.0, 1e4, False),
    "dynamics.leakage": (0.0, 1e3, True),           # [1/s]
    "dynamics.vc_dot_filter": (0.0, 10.0, False),   # [s]
    "dynamics.floor": (0.0, 1.0, True),             # relative (0: the physical scales)
    "dynamics.mass_ratio": (1e-3, 1e3, False),      # multiples of a body's mass estimate
    "dynamics.payload_capacity": (0.0, 1e4, True),  # [kg]
    "dynamics.size_margin": (1.0, 100.0, True),
    "dynamics.dead_zone": (0.0, 100.0, True),       # [m/s, rad/s]
    "dynamics.noise_dead_zone": (0.0, 100.0, True), # standard deviations of the noise
    "dynamics.step_gain": (0.0, 1e3, False),        # > 2: the sampled law diverges
    "envelope.velocity_ratio": (1.0, 1e3, True),    # multiples of the velocity limits
    "envelope.hold_s": (0.0, 1e3, False),           # [s]
    "envelope.velocity_error_ratio": (0.0, 1e3, False),
    "envelope.velocity_error_hold_s": (0.0, 1e6, False),  # [s]
    "envelope.joint_limit_margin": (0.0, 1e3, False),  # [rad or m]
    "envelope.at_bound_fraction": (0.0, 1.0, False),
    "envelope.at_bound_s": (0.0, 1e6, False),       # [s]
    "envelope.error_m": (0.0, 1e4, False),          # [m]
    "envelope.error_rad": (0.0, 1e3, False),        # [rad]
    "envelope.stop_time_s": (0.0, 1e3, False),      # [s]
    "envelope.rest_ratio": (0.0, 1.0, False),
    "payload.mass": (0.0, 1e4, True),               # [kg]
    "payload.attach_time": (0.0, 1e6, True),        # [s]
    "payload.size": (0.01, 100.0, True),            # [m] an object of 1 cm and more
    "disturbance.amplitude": (0.0, 100.0, True),    # [m/s, rad/s]: beyond any actuator
    "disturbance.frequency": (0.0, 1e5, False),     # [Hz]
    "environment.arm_clearance_height": (0.0, math.inf, True),  # [m]
    "avoidance.k_u": (0.0, 100.0, False),           # eq. 16 [1/s]
    "avoidance.k_omega": (0.0, 100.0, False),       # eq. 17 [rad/(m s)]
    "avoidance.d_o": (0.0, 100.0, False),           # [m]
    "avoidance.impedance": (1e-6, 1e6, True),       # I, B, K of Z (its poles within reach)
    "avoidance.teammate_gap": (0.0, 10.0, True),    # [m]
    "safety.slow_distance": (0.0, 10.0, False),     # [m]
    "safety.stop_distance": (0.0, 10.0, True),      # [m]
    "safety.resume_rate": (0.0, 1e3, False),        # [1/s]
    "safety.blocked_timeout": (0.0, 1e6, False),    # [s]
    "laser.fov": (0.0, 2 * math.pi + 1e-9, False),  # [rad]
    "laser.max_range": (0.0, 1e3, False),           # [m]
    "laser.noise_std": (0.0, 10.0, True),           # [m]
    "laser.mount_xy": (-10.0, 10.0, True),          # [m] on the platform
    "analysis.transient_s": (0.0, 1e6, True),       # [s]
    "analysis.position_tolerance": (0.0, 1e3, False),  # [m]
    "analysis.angle_tolerance": (0.0, 2 * math.pi, False),  # [rad]
    "faults.noise_q": (0.0, 10.0, True),            # [m, rad]
    "faults.noise_v": (0.0, 100.0, True),           # [m/s, rad/s]
    "faults.unresponsive_at": (0.0, 1e6, True),     # [s]
    "faults.breakdown_position_m": (0.0, 1e4, False),
    "faults.breakdown_angle_rad": (0.0, 1e3, False),
    "faults.breakdown_after_s": (0.0, 1e6, True),
    "robots.initial.x": (-1e4, 1e4, True),          # [m] a site of 10 km
    "robots.initial.y": (-1e4, 1e4, True),
    "robots.initial.yaw": (-1e3, 1e3, True),        # [rad]
    "robots.arm_initial": (-1e3, 1e3, True),        # [rad or m]
    "robots.arm_desired": (-1e3, 1e3, True),
    "shape": (-1e4, 1e4, True),                     # every shape entry [m or rad]
    "trajectory": (-1e6, 1e6, True),                # every number of the trajectory table
}
#: the ranges of an obstacle's numbers (``environment.obstacles.<k>.<key>``) [m, rad]
OBSTACLE_RANGES: dict[str, tuple[float, float, bool]] = {
    "center": (-1e4, 1e4, True), "radius": (0.0, 1e3, False), "height": (0.0, 1e3, False),
    "size": (0.0, 1e3, False), "yaw": (-1e3, 1e3, True),
}
#: the largest magnitude of a QP option's number (weights, limits, solver tolerances)
MAX_QP_NUMBER = 1e12
