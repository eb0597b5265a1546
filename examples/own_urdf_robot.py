"""A robot from your own URDF: a 3-joint arm written here (any URDF file works the same way),
mounted on a box omnidirectional platform; three of them carry an object along a line.

    python examples/own_urdf_robot.py [--quick]

The robot spec names the URDF (a path or the XML text), the platform kind, the end-effector
frame, the mount of the URDF's root on the platform frame (floor level, on the yaw axis) and
the box platform added below it. No initial poses are written: the controller places the
platforms on the desired formation (``TeamController.from_scenario``), and the run starts there.
"""

import argparse
import math
import tempfile
from pathlib import Path

import mobman
from mobman.experiments.runner import run_scenario
from mobman.experiments.scenario import Scenario


def link(name: str, mass: float, length: float) -> str:
    """A cylinder link of radius 4 cm along its z axis, its inertia about its centre."""
    ixx = mass * (3 * 0.04**2 + length**2) / 12
    izz = mass * 0.04**2 / 2
    return f"""
  <link name="{name}">
    <inertial><origin xyz="0 0 {length / 2}"/><mass value="{mass}"/>
      <inertia ixx="{ixx}" iyy="{ixx}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 {length / 2}"/>
      <geometry><cylinder radius="0.04" length="{length}"/></geometry></collision>
  </link>"""


def joint(name: str, parent: str, child: str, z: float, axis: str) -> str:
    return f"""
  <joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>
    <origin xyz="0 0 {z}"/><axis xyz="{axis}"/>
    <limit lower="-2.5" upper="2.5" velocity="1.5" effort="50"/></joint>"""


URDF = f"""<?xml version="1.0"?>
<robot name="my_arm">
  <link name="base"><inertial><mass value="2.0"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  {link("turret", 1.5, 0.1)}{link("upper_arm", 1.2, 0.4)}{link("forearm", 0.8, 0.35)}
  <link name="tool"/>
  {joint("yaw", "base", "turret", 0.05, "0 0 1")}
  {joint("shoulder", "turret", "upper_arm", 0.1, "0 1 0")}
  {joint("elbow", "upper_arm", "forearm", 0.4, "0 1 0")}
  <joint name="tool_fixed" type="fixed"><parent link="forearm"/><child link="tool"/>
    <origin xyz="0 0 0.35"/></joint>
</robot>"""

SPEC = {"urdf": URDF, "platform": "omni", "end_effector": "tool", "name": "my-arm",
        "mount": {"xyz": [0.1, 0.0, 0.3], "rpy": [0.0, 0.0, 0.0]},
        "platform_body": {"mass": 20.0, "size": [0.5, 0.4, 0.3]},
        "home": {"shoulder": 0.6, "elbow": 0.9}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 4 s run")
    args = parser.parse_args()
    robot = mobman.load_robot(SPEC)
    z = float(robot.kinematics(robot.home).h[2])  # the end-effector height at home
    print(f"{robot.name}: nq={robot.nq}, nv={robot.nv}, end-effector at home {z:.3f} m high")
    duration = 4.0 if args.quick else 30.0
    data = {
        "name": "own_urdf", "duration": duration, "seed": 1,
        "robots": [{"model": SPEC, "label": f"A{i + 1}"} for i in range(3)],
        "trajectory": {"kind": "line", "start": [0.0, 0.0], "velocity": [0.1, 0.0]},
        "shape": {"p": 1.3, "q": 1.3, "beta": math.pi / 3, "z1": z, "z2": z, "z3": z},
        "analysis": {"transient_s": duration / 2},
    }
    # the controller alone, from the scenario without initial poses: placed on the formation
    team = mobman.TeamController.from_scenario(data)
    poses = team.desired_platform_poses(0.0)
    for label, (x, y, yaw) in zip(team.labels, poses, strict=True):
        print(f"{label} starts at x={x:+.3f} m, y={y:+.3f} m, yaw={yaw:+.3f} rad")
    for i, (x, y, yaw) in enumerate(poses):  # start 5 cm off, for the controller to act
        data["robots"][i]["initial"] = {"x": float(x) - 0.05, "y": float(y), "yaw": float(yaw)}
    with tempfile.TemporaryDirectory() as tmp:
        s = run_scenario(Scenario.from_dict(data), Path(tmp) / "run", replay=False, plots=False)
    worst = s["formation_error"]["max_after_transient"]
    print(f"completed={s['completed']}; largest error after {duration / 2:g} s: "
          f"{1000 * max(v for k, v in worst.items() if k not in ('psi', 'beta')):.1f} mm, "
          f"{1000 * max(worst['psi'], worst['beta']):.1f} mrad")


if __name__ == "__main__":
    main()
