"""On MuJoCo a robot's own bodies touching each other are reported apart from collisions, and the
pairs that touch at rest (the construction of the robot's collision hulls) are excluded.

Cases: TIAGo (its torso column and first arm link, grandparent bodies 13 mm apart at home,
touch as soon as the shoulder moves) in a team with two of the paper's robots.
"""

from __future__ import annotations

import json

import mujoco
import numpy as np
from conftest import EXAMPLES

import mobman
from mobman import cli
from mobman.world.mujoco_plant import MujocoPlant
from mobman.world.mujoco_scene import GRANDPARENT_MARGIN_M, resting_self_contacts


def test_tiago_s_torso_and_shoulder_are_excluded_at_rest():
    tiago = mobman.load_robot("tiago")
    pairs = resting_self_contacts(tiago, [tiago.neutral()])
    assert ("arm_1_joint", "chassis") in pairs
    # the paper's robot has no such pair: nothing is excluded that need not be
    paper = mobman.load_robot("paper")
    assert resting_self_contacts(paper, [paper.neutral()]) == []
    q = [paper.neutral(), paper.neutral(), tiago.neutral()]
    for i, (x, y) in enumerate([(0.0, 0.0), (2.0, 0.0), (0.0, 2.0)]):
        q[i][:2] = (x, y)
    plant = MujocoPlant([paper, paper, tiago], q, 0.001)
    assert plant.scene.excluded[2] == pairs and plant.scene.excluded[0] == []
    assert '<exclude body1="r2_arm_1_joint" body2="r2_chassis"' in plant.scene.xml
    # the excluded pair at rest is within the margin, and no contact is left at rest
    m, d = plant.model, plant.data
    g1 = [g for g in range(m.ngeom) if m.body(int(m.geom_bodyid[g])).name == "r2_chassis"]
    g2 = [g for g in range(m.ngeom) if m.body(int(m.geom_bodyid[g])).name == "r2_arm_1_joint"]
    gap = min(mujoco.mj_geomDistance(m, d, a, b, 1.0, None) for a in g1 for b in g2)
    assert 0.0 < gap <= GRANDPARENT_MARGIN_M
    plant._log_contacts(0.0)
    assert plant.contacts() == [] and plant.self_contacts() == []


def test_a_folded_arm_is_a_self_contact_not_a_collision():
    """TIAGo's arm posed at random until two of its bodies touch: the contact log keeps it out of
    the collisions and names the robot and its bodies."""
    tiago = mobman.load_robot("tiago")
    paper = mobman.load_robot("paper")
    q = [paper.neutral(), paper.neutral(), tiago.neutral()]
    for i, (x, y) in enumerate([(0.0, 0.0), (2.0, 0.0), (0.0, 2.0)]):
        q[i][:2] = (x, y)
    plant = MujocoPlant([paper, paper, tiago], q, 0.001)
    m, d = plant.model, plant.data
    arm = plant._robots[2]["rest_q"]
    rng = np.random.default_rng(5)
    lo, hi = tiago.lower[tiago.nq_p :], tiago.upper[tiago.nq_p :]
    for _ in range(500):
        d.qpos[arm] = rng.uniform(lo, hi)
        mujoco.mj_forward(m, d)
        plant._log_contacts(0.0)
        if plant.self_contacts():
            break
    own = plant.self_contacts()
    assert own, "no folded configuration found"
    assert all(c["robot"] == tiago.name for c in own)
    assert all(len(c["bodies"]) == 2 and c["bodies"][0] != c["bodies"][1] for c in own)
    assert all(tuple(c["bodies"]) not in plant.scene.excluded[2] for c in own)
    assert not any(c["between"][0] == c["between"][1] for c in plant.contacts())


def test_a_tiago_run_on_mujoco_has_no_self_collision(tmp_path):
    """Experiment 1 with TIAGo as R3 on MuJoCo, its end-effector asked 0.3 m high (it bends):
    its shoulder grazes its torso column all along, which counted as a collision (exit 4)."""
    text = (EXAMPLES / "paper_experiment1.toml").read_text()
    r3 = text.index('label = "R3"')
    start = text.rindex("[[robots]]", 0, r3)
    end = text.index("[formation]")
    text = (text[:start] + '[[robots]]\nmodel = "tiago"\nlabel = "R3"\n'
            'initial = { x = 2.80, y = 4.70, yaw = 0.0 }\n\n' + text[end:])
    text += '\n[plant]\nengine = "mujoco"\n'
    path = tmp_path / "tiago.toml"
    path.write_text(text)
    out = tmp_path / "run"
    code = cli.main(["run", str(path), "--out", str(out), "--quiet", "--no-plots", "--no-replay",
                     "--allow-incomplete", "--set", "duration=3"])
    s = json.loads((out / "summary.json").read_text())
    assert s["plant"] == "mujoco" and s["completed"]
    assert s["safety"]["collisions"] == []
    assert all(c["robot"] == "R3" for c in s["safety"]["self_contacts"])
    assert code == 0
