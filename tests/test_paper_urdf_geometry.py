"""The paper robot's URDF is physically consistent with its own experiments.

With Pinocchio's collision geometry (``urdf/paper_mm.urdf``, distances by coal), at every arm
pose the example scenarios start from or hold as ``theta_d`` (``arm_initial`` / ``arm_desired``
of every paper robot in ``examples/*.toml``, and the robot's home pose), no arm body comes within
``MIN_CLEARANCE_M`` of the platform (body box, wheels, caster, the arm's mount) nor reaches the
floor. Before the URDF mend the platform box reached 0.25 m, 0.10 m below the shoulder, and the
elbow-down upper arm of experiment 1's R2/R3 sank 9 cm into it; with real contacts (MuJoCo)
that cost 137 mm of formation error. The same holds over the configurations experiments 1 and 2
actually reach (every 10th control sample), where the elbow-down arms bend further down to hold
the end-effectors at 0.3 m.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLES

from mobman.experiments.scenario import read_toml
from mobman.robots.catalog import URDF_DIR, bundled_spec
from mobman.robots.urdf_check import read_urdf

pin = pytest.importorskip("pinocchio")
coal = pytest.importorskip("coal")

PAPER_URDF = URDF_DIR / "paper_mm.urdf"
#: smallest accepted distance [m] between an arm body and the platform
MIN_CLEARANCE_M = 0.02
ARM_JOINTS = ("arm_joint_1", "arm_joint_2", "arm_joint_3")
#: the platform parts no arm body may come near, the arm's first link included
PLATFORM_PARTS = ("base_link", "left_wheel", "right_wheel")


def _is_paper(model) -> bool:
    return model == "paper" or (isinstance(model, dict) and model.get("robot") == "paper")


def _poses() -> dict[str, tuple[float, ...]]:
    """label -> arm pose: the home pose and every example's paper arm_initial / arm_desired."""
    home_d = bundled_spec("paper").home
    home = tuple(float(home_d[j]) for j in ARM_JOINTS)
    poses = {"home": home}
    for path in sorted(EXAMPLES.glob("*.toml")):
        robots = read_toml(path).get("robots", [])  # sweep files have none (their base does)
        for k, rob in enumerate(robots):
            if not _is_paper(rob.get("model")):
                continue
            initial = tuple(float(x) for x in rob.get("arm_initial", home))
            desired = tuple(float(x) for x in rob.get("arm_desired", initial))
            label = rob.get("label", f"robot{k}")
            poses[f"{path.stem}:{label}:arm_initial"] = initial
            poses[f"{path.stem}:{label}:arm_desired"] = desired
    return poses


POSES = _poses()


class PaperGeometry:
    """The paper robot's fixed-base model and collision geometry, arm-platform pairs only."""

    def __init__(self, urdf: Path | str = PAPER_URDF) -> None:
        info = read_urdf(str(urdf))  # mobman's URDF checker accepts it (a file or the XML text)
        self.model = pin.buildModelFromXML(info.xml)
        self.geom = pin.buildGeomFromUrdfString(self.model, info.xml, pin.GeometryType.COLLISION)
        self.data = self.model.createData()
        j1 = self.model.getJointId("arm_joint_1")
        seat = info.joints["arm_joint_1"].parent  # the link the arm's first link turns on
        first = info.joints["arm_joint_1"].child
        arm_joints = set(self.model.subtrees[j1])
        self.arm, self.platform = [], []
        for k, go in enumerate(self.geom.geometryObjects):
            link = self.model.frames[go.parentFrame].name
            (self.arm if go.parentJoint in arm_joints else self.platform).append((k, link))
        self.platform_links = {link for _, link in self.platform}
        for a, a_link in self.arm:
            for p, p_link in self.platform:
                if a_link == first and p_link == seat and seat not in PLATFORM_PARTS:
                    continue  # the turntable on its bearing housing
                self.geom.addCollisionPair(pin.CollisionPair(a, p))
        self.gdata = pin.GeometryData(self.geom)

    def q(self, arm: tuple[float, ...]) -> np.ndarray:
        q = pin.neutral(self.model)
        for name, value in zip(ARM_JOINTS, arm, strict=True):
            q[self.model.joints[self.model.getJointId(name)].idx_q] = value
        return q

    def shoulder_height(self) -> float:
        pin.forwardKinematics(self.model, self.data, pin.neutral(self.model))
        return float(self.data.oMi[self.model.getJointId("arm_joint_2")].translation[2])

    def clearances(self, arm: tuple[float, ...]) -> dict[tuple[str, str], float]:
        """(arm link, platform link) -> signed distance [m] (negative: penetration depth)."""
        pin.computeDistances(self.model, self.data, self.geom, self.gdata, self.q(arm))
        names = {k: link for k, link in self.arm + self.platform}
        out: dict[tuple[str, str], float] = {}
        for cp, res in zip(self.geom.collisionPairs, self.gdata.distanceResults, strict=True):
            key = (names[cp.first], names[cp.second])
            out[key] = min(out.get(key, math.inf), res.min_distance)
        return out

    def floor_clearance(self, arm: tuple[float, ...]) -> float:
        """Smallest height [m] of any arm body above the floor z = 0."""
        pin.updateGeometryPlacements(self.model, self.data, self.geom, self.gdata, self.q(arm))
        floor = coal.Halfspace(np.array([0.0, 0.0, 1.0]), 0.0)
        best = math.inf
        for k, _ in self.arm:
            M = self.gdata.oMg[k]
            d = coal.distance(self.geom.geometryObjects[k].geometry,
                              coal.Transform3s(M.rotation, M.translation), floor,
                              coal.Transform3s(), coal.DistanceRequest(), coal.DistanceResult())
            best = min(best, d)
        return best

    def worst(self, arm: tuple[float, ...]) -> tuple[float, tuple[str, str]]:
        c = self.clearances(arm)
        key = min(c, key=c.get)
        return c[key], key


@pytest.fixture(scope="module")
def geometry() -> PaperGeometry:
    return PaperGeometry()


def test_geometry_covers_the_platform_and_the_whole_arm(geometry) -> None:
    assert set(PLATFORM_PARTS) <= geometry.platform_links
    assert {"arm_base", "upper_arm", "forearm"} <= {link for _, link in geometry.arm}
    assert any(k.startswith("paper_experiment1:R2") for k in POSES)  # the elbow-down robots
    assert len(set(POSES.values())) >= 2  # both elbow configurations are checked


@pytest.mark.parametrize("label", sorted(POSES))
def test_no_arm_body_near_the_platform_or_the_floor(geometry, label) -> None:
    arm = POSES[label]
    d, pair = geometry.worst(arm)
    assert d > MIN_CLEARANCE_M, f"{label} {arm}: {pair[0]} is {d * 1e3:.1f} mm from {pair[1]}"
    assert geometry.floor_clearance(arm) > 0.0, label


def test_the_check_sees_the_pre_mend_intersection() -> None:
    """With the platform box as tall as before the mend (0.18 m, its top at 0.25 m, 0.10 m below
    the shoulder), the elbow-down pose of experiment 1's R2/R3 puts the upper arm inside it."""
    xml = PAPER_URDF.read_text(encoding="utf-8")
    slab = '<origin xyz="0 0 0.06" rpy="0 0 0"/>\n      <geometry><box size="0.44 0.38 0.06"/>'
    assert xml.count(slab) == 2  # the slab's visual and collision
    old_box = '<origin xyz="0 0 0.16" rpy="0 0 0"/>\n      <geometry><box size="0.44 0.38 0.18"/>'
    old = PaperGeometry(xml.replace(slab, old_box))
    d, pair = old.worst((0.0, 0.6065, -1.2346))
    assert d < -0.05 and pair[1] == "base_link", (d, pair)


@pytest.mark.parametrize("example", ["paper_experiment1.toml", "paper_experiment2.toml"])
def test_no_arm_body_near_the_platform_along_the_experiments(geometry, example) -> None:
    """The configurations the experiments reach (every 10th control sample of the whole run)."""
    from mobman.experiments.runner import build_simulation
    from mobman.experiments.scenario import load_scenario

    res = build_simulation(load_scenario(EXAMPLES / example)).run()
    assert res.completed, res.stop_reason
    for i, q in enumerate(res.q):
        for k in range(0, len(q), 10):
            arm = tuple(q[k, -3:])
            d, pair = geometry.worst(arm)
            assert d > MIN_CLEARANCE_M, (
                f"{example} robot {i} t={res.t[k]:.2f}: {pair[0]} {d * 1e3:.1f} mm from {pair[1]}"
            )
            assert geometry.floor_clearance(arm) > 0.0
