"""The robots on MuJoCo (``[plant] engine = "mujoco"``): wheels on the ground, contacts, the
carried object as a rigid body.

:class:`MujocoPlant` implements :class:`mobman.world.plant.Plant` on the scene of
:mod:`mobman.world.mujoco_scene`. It measures mobman's coordinates from MuJoCo's state (the platform
pose from the chassis' free joint, the mobility vector in the platform frame), holds the servo
references over ``mj_step`` ticks, casts the lasers into the scene (``mj_multiRay``), attaches
the payload (point masses at the end-effectors, or the rigid object on ``connect`` constraints),
logs every contact between robots, with obstacles and of an arm with the floor, and measures the
object's internal forces (the end-effector forces in the null space of the grasp matrix). The
controller knows none of this.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from pathlib import Path

import mujoco
import numpy as np

from mobman.errors import SimulationError
from mobman.files import ensure_dir, write_new
from mobman.jit import jit
from mobman.robots.model import MobileManipulator
from mobman.world.environment import Environment
from mobman.world.mujoco_scene import (
    GROUP_BODY,
    LASER_HEIGHT_M,
    RigidObject,
    Scene,
    build_scene,
)
from mobman.world.pinocchio_plant import Disturbance
from mobman.world.plant import GroundTruth, step_ticks
from mobman.world.sensing import LaserRangefinder, Scan

__all__ = ["MujocoPlant"]

_FREE, _PLANAR = 0, 1
#: platform kinds of the measurement kernel's table
_UNICYCLE, _CARLIKE, _OMNI = 0, 1, 2


#: MuJoCo's warnings (``mjtWarning`` index) -> (what it means, fatal?)
_WARNINGS: dict[int, tuple[str, bool]] = {
    int(mujoco.mjtWarning.mjWARN_INERTIA): ("a body's inertia is invalid", False),
    int(mujoco.mjtWarning.mjWARN_CONTACTFULL): ("the contact buffer is full", False),
    int(mujoco.mjtWarning.mjWARN_CNSTRFULL): ("the constraint buffer is full", False),
    int(mujoco.mjtWarning.mjWARN_BADQPOS): ("NaN, Inf or huge value in the positions", True),
    int(mujoco.mjtWarning.mjWARN_BADQVEL): ("NaN, Inf or huge value in the velocities", True),
    int(mujoco.mjtWarning.mjWARN_BADQACC): ("NaN, Inf or huge value in the accelerations",
                                            True),
    int(mujoco.mjtWarning.mjWARN_BADCTRL): ("NaN, Inf or huge value in the controls", True),
}
#: the warnings whose ``lastinfo`` is a DOF index
_DOF_WARNINGS = frozenset(int(getattr(mujoco.mjtWarning, n)) for n in (
    "mjWARN_BADQVEL", "mjWARN_BADQACC"))


class MujocoPlant:
    """The robots of a run simulated by MuJoCo.

    Args:
        models: per robot, the true model (its URDF, inertias and servo parameters), in
            formation order.
        q0: per robot, the initial configuration (nq,).
        plant_dt: MuJoCo's time step [s].
        environment: the obstacles (static geometry in the scene).
        lasers: per robot, its laser (None: none).
        disturbance: d(t) of eq. 3, subtracted from the servo references at every tick.
        rigid_object: the carried object as a rigid body (None: point masses).

    """

    def __init__(
        self, models: Sequence[MobileManipulator], q0: Sequence[np.ndarray], plant_dt: float,
        environment: Environment | None = None,
        lasers: Sequence[LaserRangefinder | None] | None = None,
        disturbance: Disturbance | None = None, rigid_object: RigidObject | None = None,
        rest_configurations: Sequence[Sequence[np.ndarray]] | None = None,
    ) -> None:
        self.models = list(models)
        n = len(self.models)
        self.plant_dt = float(plant_dt)
        self.environment = environment
        self.lasers = list(lasers) if lasers is not None else [None] * n
        self.disturbance = disturbance or Disturbance()
        rng = np.random.default_rng(self.disturbance.seed)
        self._phases = [rng.uniform(0, 2 * np.pi, m.nv) for m in self.models]
        self.scene: Scene = build_scene(self.models, q0, plant_dt, environment, rigid_object,
                                        rest_configurations=rest_configurations)
        try:
            self.model = mujoco.MjModel.from_xml_string(self.scene.xml, self.scene.assets)
        except ValueError as exc:
            raise SimulationError(f"MuJoCo could not compile the scene: {exc}") from None
        self.data = mujoco.MjData(self.model)
        self.rigid_object = rigid_object
        self._index(q0)
        self._radii = np.array([m.footprint_radius for m in self.models])
        self.payload_mass = 0.0
        self.contact_events: list[dict] = []  #: closed contact intervals (see contacts())
        self._open: dict[tuple, dict] = {}
        self.self_contact_events: list[dict] = []  #: closed self-contact intervals
        self._open_self: dict[tuple, dict] = {}
        self.internal_force = math.nan  #: |internal force| of the rigid object now [N]
        self.t = 0.0
        mujoco.mj_forward(self.model, self.data)
        self._warnings = self.data.warning.number  # a view: MuJoCo's counters as they change
        self._warning_counts = self._warnings.tolist()
        self._warned: set[str] = set()
        self._qpos0 = self.data.qpos.copy()  # the initial state, a keyframe of scene.xml
        if not self._read():
            raise SimulationError("MuJoCo's initial state is not finite")

    # ------------------------------------------------------------------ indexing
    def _index(self, q0: Sequence[np.ndarray]) -> None:
        m, d = self.model, self.data
        jid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
        self._robots = []
        for i, (robot, idx) in enumerate(zip(self.models, self.scene.robots, strict=True)):
            q = np.asarray(q0[i], dtype=float)
            if idx.platform_joints[0].endswith("free"):
                j = jid(idx.platform_joints[0])
                qa, va = int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
                d.qpos[qa : qa + 3] = (q[0], q[1], 0.0)
                d.qpos[qa + 3 : qa + 7] = (math.cos(q[2] / 2), 0.0, 0.0, math.sin(q[2] / 2))
                mode = _FREE
            else:
                adr = [int(m.jnt_qposadr[jid(n)]) for n in idx.platform_joints]
                qa, va = adr[0], int(m.jnt_dofadr[jid(idx.platform_joints[0])])
                d.qpos[qa : qa + 3] = q[:3]
                mode = _PLANAR
            names = ([idx.steer] if idx.steer else []) + idx.arm_joints
            rest_q = np.array([m.jnt_qposadr[jid(n)] for n in names], dtype=int)
            rest_v = np.array([m.jnt_dofadr[jid(n)] for n in names], dtype=int)
            d.qpos[rest_q] = q[3:] if idx.steer else q[robot.nq_p :]
            acts = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
                             for a in idx.actuators], dtype=int)
            if len(acts) != robot.nv or np.any(acts < 0):
                raise SimulationError(f"{robot.name}: the scene has {len(acts)} servos for "
                                      f"{robot.nv} mobility inputs")
            body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, idx.chassis)
            site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, idx.ee_site)
            pay = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, idx.payload_body)
            self._robots.append({
                "mode": mode, "qa": qa, "va": va, "rest_q": rest_q, "rest_v": rest_v,
                "acts": acts, "body": body, "ee_site": site, "payload": pay,
                "carlike": robot.platform.kind == "carlike", "omni": mode == _PLANAR,
                "nq_p": robot.nq_p, "nv_p": robot.nv_p,
            })
        # who owns each geom: robot index (or -1) and its role, for the contact log
        ng = m.ngeom
        self._geom_robot = np.full(ng, -1, dtype=int)
        self._geom_role = np.zeros(ng, dtype=int)  # 0 world/floor, 1 obstacle, 2 body, 3 wheel
        body_robot = np.full(m.nbody, -1, dtype=int)
        for i, r in enumerate(self._robots):
            root = r["body"]
            body_robot[root] = i
        for b in range(1, m.nbody):  # bodies are ordered parents first
            if body_robot[b] < 0 and body_robot[m.body_parentid[b]] >= 0:
                body_robot[b] = body_robot[m.body_parentid[b]]
        wheel = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g)
                 for idx in self.scene.robots for g in idx.wheel_geoms}
        for g in range(ng):
            self._geom_robot[g] = body_robot[m.geom_bodyid[g]]
            if self._geom_robot[g] >= 0:
                self._geom_role[g] = 3 if g in wheel else 2
        self._floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self._obstacle_names = {}
        for k, name in enumerate(self.scene.obstacles):
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
            self._geom_role[g] = 1
            self._obstacle_names[g] = f"obstacle {k}"
        self._object = None
        if self.scene.object_body is not None:
            self._object = {
                "body": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object"),
                "qa": int(m.jnt_qposadr[jid("object_free")]),
                "va": int(m.jnt_dofadr[jid("object_free")]),
                "park": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, "object_park"),
                "grasp": [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, r.prefix + "grasp")
                          for r in self.scene.robots],
                "attached": False,
            }
        self._ray_groups = np.zeros(6, dtype=np.uint8)
        self._ray_groups[GROUP_BODY] = 1
        self._index_arrays(q0)

    def _index_arrays(self, q0: Sequence[np.ndarray]) -> None:
        """The flat index arrays a step works with: every servo's actuator (the references are
        written in one assignment), the measurement kernel's table (per robot its kind, qpos /
        qvel addresses and where its q and v go in the flat measurement), and views of MuJoCo's
        arrays (they stay valid as long as the data do).
        """
        d = self.data
        acts = np.concatenate([r["acts"] for r in self._robots])
        start = int(acts[0])
        # the servos in robot order, side by side: a slice of ctrl (else an index array)
        self._act_index = (slice(start, start + len(acts))
                           if np.array_equal(acts, np.arange(start, start + len(acts)))
                           else acts)
        self._u = np.zeros(len(acts))  # every servo reference, robot after robot
        table, rest_q, rest_v = [], [], []
        self._q_slices, self._v_slices = [], []
        oq = ov = 0
        for robot, r in zip(self.models, self._robots, strict=True):
            kind = _CARLIKE if r["carlike"] else _OMNI if r["omni"] else _UNICYCLE
            table.append((kind, r["qa"], r["va"], oq, ov, len(r["rest_q"]), len(rest_q)))
            rest_q += [int(a) for a in r["rest_q"]]
            rest_v += [int(a) for a in r["rest_v"]]
            self._q_slices.append(slice(oq, oq + robot.nq))
            self._v_slices.append(slice(ov, ov + robot.nv))
            oq, ov = oq + robot.nq, ov + robot.nv
        self._table = np.array(table, dtype=np.int64).reshape(-1, 7)
        self._rest_q = np.array(rest_q, dtype=np.int64)
        self._rest_v = np.array(rest_v, dtype=np.int64)
        self._nq_all, self._nv_all = oq, ov
        self._yaw = np.array([float(np.asarray(q, dtype=float)[2]) for q in q0])
        self._xy = np.zeros((len(self._robots), 2))  # platform positions, for the clearance
        self._q: list[np.ndarray] = []
        self._v: list[np.ndarray] = []
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        self._contact = d.contact  # MuJoCo's contact list: follows ncon as the data step
        self._phase_all = np.concatenate(self._phases) if self._phases else np.zeros(0)
        self._logged = np.zeros(64, dtype=np.int64)  # the contacts the log keeps, this tick

    def _scan_contacts(self, geoms: np.ndarray) -> int:
        """How many of this tick's contacts (``geoms``, MuJoCo's contact geoms) the log keeps;
        their indices are the first rows of ``self._logged``.
        """
        count = _logged_contacts(geoms, self._geom_robot, self._geom_role, self._floor,
                                 self._logged)
        if count > len(self._logged):
            self._logged = np.zeros(2 * count, dtype=np.int64)
            count = _logged_contacts(geoms, self._geom_robot, self._geom_role, self._floor,
                                     self._logged)
        return count

    # ------------------------------------------------------------------ the Plant interface
    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return len(self.models)

    def measure(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Per robot (q, v) in mobman's coordinates, from MuJoCo's state (exact)."""
        return list(self._q), list(self._v)

    def ground_truth(self) -> GroundTruth:
        """The state and the smallest platform clearance (footprint discs, as on the Pinocchio
        plant) [m]; the physical contacts are in :attr:`contact_events`.
        """
        clearance = math.nan
        if self.environment is not None:
            clearance = self.environment.nearest_clearance(self._xy, self._radii)
        return GroundTruth(list(self._q), list(self._v), clearance, self.internal_force)

    def step(self, v_refs: Sequence[np.ndarray], t: float, duration: float) -> None:
        """``duration / plant_dt`` MuJoCo steps from ``t`` with the servo references held.

        The contacts are looked at after every MuJoCo step (a compiled scan of the contact
        list that finds those the log keeps: between robots, with obstacles, of an arm with the
        floor, of a robot's own bodies); the log's bookkeeping runs only on the steps that have
        such a contact or close an interval.
        """
        nstep = step_ticks(duration, self.plant_dt, v_refs, len(self._robots))
        m, d = self.model, self.data
        u, ctrl, act = self._u, self._ctrl, self._act_index
        for i, sl in enumerate(self._v_slices):
            ui = v_refs[i]
            if not isinstance(ui, np.ndarray):
                ui = np.asarray(ui, dtype=float)
            if ui.shape != (sl.stop - sl.start,):
                raise SimulationError(f"plant step of {self.models[i].name}: the servo "
                                      "reference must be finite, one per mobility input")
            u[sl] = ui
        bad = _first_non_finite(u, self._table)
        if bad >= 0:
            raise SimulationError(f"plant step of {self.models[bad].name}: the servo "
                                  "reference must be finite, one per mobility input")
        dist = self.disturbance
        disturbed = dist.amplitude != 0.0
        if not disturbed:
            ctrl[act] = u
        owner, role, floor = self._geom_robot, self._geom_role, self._floor
        logged = self._logged
        step1, tk, contact = mujoco.mj_step, t, self._contact
        for j in range(nstep):
            if disturbed:
                ctrl[act] = u - dist.amplitude * np.sin(
                    2 * np.pi * dist.frequency * tk + self._phase_all)
                tk += self.plant_dt
            step1(m, d)
            geoms = contact.geom
            count = _logged_contacts(geoms, owner, role, floor, logged)
            if count > len(logged):
                count = self._scan_contacts(geoms)
                logged = self._logged
            if count or self._open or self._open_self:
                self._check_health(t, t + duration)  # nothing of a state MuJoCo reset
                self._log_contacts(t + duration * (j + 1) / nstep, geoms, count)
        self._check_health(t, t + duration)
        if not self._read():
            raise SimulationError(f"MuJoCo's state became non-finite at t = {t + duration:.3f} s")
        self.t = t + duration
        if self._object is not None and self._object["attached"]:
            self.internal_force = self._internal_force()

    def _check_health(self, t0: float, t1: float) -> None:
        """MuJoCo's warning counters (``data.warning``) since the last step: a non-finite or
        huge position, velocity, acceleration or control (after which MuJoCo resets the state,
        so the robots would silently stand still) stops the run, naming the joint and the
        likely cause; a full contact or constraint buffer or a bad inertia is recorded in
        :attr:`scene` ``.warnings`` once.

        Raises:
            SimulationError: a fatal warning, with its cause (also in ``scene.warnings``).

        """
        counts = self.data.warning.number.tolist()
        seen = self._warning_counts
        if counts == seen:
            return
        self._warning_counts = counts
        for index, (now, before) in enumerate(zip(counts, seen, strict=True)):
            if now < before:  # the data were reset (mj_resetData zeroes the counters)
                before = 0
            if now <= before:
                continue
            name, fatal = _WARNINGS.get(index, (f"warning {index}", False))
            where = self._dof_name(int(self.data.warning[index].lastinfo), index)
            text = (f"MuJoCo at t = {t0:.3f}-{t1:.3f} s: {name}{where} ({now - before} time(s)"
                    ")")
            if fatal:
                text += ("; MuJoCo reset the state, the run cannot go on. Likely cause: a servo "
                         "bandwidth, friction ratio or gain too high, or a wheel track or mass "
                         "too small, for the plant rate (rates.plant_hz)")
                self.scene.warnings.append(text)
                raise SimulationError(text)
            if name not in self._warned:
                self._warned.add(name)
                self.scene.warnings.append(text)

    def _dof_name(self, info: int, index: int) -> str:
        """`` at joint 'x' (robot)`` for the DOF a QPOS / QVEL / QACC warning names."""
        if index not in _DOF_WARNINGS or not 0 <= info < self.model.nv:
            return ""
        joint = int(self.model.dof_jntid[info])
        name = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, joint) or str(joint)
        return f" at DOF {info} (joint {name!r})"

    def scan(self, i: int) -> Scan | None:
        """Robot i's laser: rays in the plane ``LASER_HEIGHT_M`` above the floor, cast into the
        scene (every body's collision geometry, the obstacles); returns off the robot itself are
        masked (no return), as a real laser's self-filter does.
        """
        laser = self.lasers[i]
        if laser is None:
            return None
        r = self._robots[i]
        x, y, yaw = self._q[i][:3]
        c, s = math.cos(yaw), math.sin(yaw)
        mx, my = laser.mount_xy
        pnt = np.array([x + c * mx - s * my, y + s * mx + c * my, LASER_HEIGHT_M])
        ang = yaw + laser.angles
        n = len(ang)
        vec = np.zeros((n, 3))
        vec[:, 0] = np.cos(ang)
        vec[:, 1] = np.sin(ang)
        geomid = np.zeros(n, dtype=np.int32)
        dist = np.zeros(n)
        mujoco.mj_multiRay(self.model, self.data, pnt, vec.reshape(-1), self._ray_groups, True,
                           r["body"], geomid, dist, None, n, laser.max_range)
        ranges = np.where((dist < 0) | (dist >= laser.max_range), laser.max_range, dist)
        own = (geomid >= 0) & (self._geom_robot[np.maximum(geomid, 0)] == i)
        ranges[own] = laser.max_range
        if laser.noise_std > 0.0:
            hit = ranges < laser.max_range
            ranges[hit] += laser._rng.normal(0.0, laser.noise_std, int(hit.sum()))
            np.clip(ranges, 0.0, laser.max_range, out=ranges)
        return Scan(laser.angles, ranges, laser.max_range, laser.mount_xy)

    def attach_payload(self, mass: float) -> None:
        """Point masses of ``mass / n`` at the end-effectors, or the rigid object (its own mass)
        placed at the end-effectors' centroid and held by one ``connect`` each.
        """
        if not (math.isfinite(mass) and mass >= 0):
            raise SimulationError(f"payload mass must be >= 0 kg, got {mass!r}")
        m, d = self.model, self.data
        if self._object is None:
            share = mass / len(self._robots)
            for r in self._robots:
                m.body_mass[r["payload"]] = max(share, 1e-6)
        else:
            ob = self._object
            ee = np.array([d.site_xpos[r["ee_site"]] for r in self._robots])
            centre = ee.mean(axis=0)
            d.qpos[ob["qa"] : ob["qa"] + 3] = centre
            d.qpos[ob["qa"] + 3 : ob["qa"] + 7] = (1.0, 0.0, 0.0, 0.0)
            # taken with the hands' motion: the rigid motion that fits their velocities best
            vel = np.zeros((len(ee), 6))
            for k, r in enumerate(self._robots):
                mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, r["ee_site"], vel[k], 0)
            lin = vel[:, 3:]
            A = np.zeros((3 * len(ee), 6))
            for k, pk in enumerate(ee - centre):
                A[3 * k : 3 * k + 3, :3] = np.eye(3)
                A[3 * k : 3 * k + 3, 3:] = -np.array([[0, -pk[2], pk[1]], [pk[2], 0, -pk[0]],
                                                      [-pk[1], pk[0], 0]])
            sol = np.linalg.lstsq(A, lin.reshape(-1), rcond=None)[0]
            d.qvel[ob["va"] : ob["va"] + 3] = sol[:3]  # world linear velocity of the centre
            d.qvel[ob["va"] + 3 : ob["va"] + 6] = sol[3:]  # angular (body = world axes here)
            for k, r in enumerate(self._robots):
                e = ob["grasp"][k]
                m.eq_data[e, 0:3] = ee[k] - centre  # on the object (its frame is world-aligned)
                m.eq_data[e, 3:6] = m.site_pos[r["ee_site"]]  # on the end-effector's body
                d.eq_active[e] = 1
            d.eq_active[ob["park"]] = 0
            ob["attached"] = True
            mujoco.mj_forward(m, d)
            self.internal_force = self._internal_force()
        self.payload_mass = float(mass)

    # ------------------------------------------------------------------ the state
    def _read(self) -> bool:
        """Measure every robot's q and v (fresh arrays) from qpos / qvel and the platform
        positions; False (nothing measured) when MuJoCo's state is not finite.
        """
        Q, V = np.empty(self._nq_all), np.empty(self._nv_all)
        if not _measure(self._qpos, self._qvel, self._table, self._rest_q, self._rest_v,
                        self._yaw, Q, V, self._xy):
            return False
        self._q = [Q[sl] for sl in self._q_slices]
        self._v = [V[sl] for sl in self._v_slices]
        return True

    def _log_contacts(self, t: float, geoms: np.ndarray | None = None,
                      count: int | None = None) -> None:
        """Open, extend or close the contact intervals of robots with robots, obstacles and
        (arms) the floor, from this tick's contacts (``geoms``: MuJoCo's contact geoms, whose
        first ``count`` rows of ``self._logged`` the compiled scan picked; None: scanned here).
        """
        d = self.data
        if geoms is None:
            geoms = d.contact.geom
            count = self._scan_contacts(geoms)
        now: dict[tuple, float] = {}
        mine: dict[tuple, float] = {}  # one robot's bodies against each other
        if count:
            dist = d.contact.dist
            owner, role = self._geom_robot, self._geom_role
            for k in self._logged[:count].tolist():
                g1, g2 = int(geoms[k, 0]), int(geoms[k, 1])
                a, b = owner[g1], owner[g2]
                if a < 0 or (b >= 0 and b < a):
                    g1, g2, a, b = g2, g1, b, a
                pen = max(-float(dist[k]), 0.0)
                if a == b:
                    key = (self.models[a].name, *self._body_pair(g1, g2, a))
                    mine[key] = max(mine.get(key, 0.0), pen)
                    continue
                if b >= 0:
                    key = (self.models[a].name, self.models[b].name)
                elif role[g2] == 1:
                    key = (self.models[a].name, self._obstacle_names[g2])
                else:  # an arm on the floor
                    key = (self.models[a].name, "floor")
                now[key] = max(now.get(key, 0.0), pen)
        _intervals(t, now, self._open, self.contact_events,
                   lambda key: {"between": list(key)})
        _intervals(t, mine, self._open_self, self.self_contact_events,
                   lambda key: {"robot": key[0], "bodies": list(key[1:])})

    def _body_pair(self, g1: int, g2: int, i: int) -> tuple[str, str]:
        """The names of the bodies of geoms g1, g2 of robot i (without the scene's prefix),
        looked up once per pair of geoms.
        """
        names = self.__dict__.setdefault("_pair_names", {})
        got = names.get((g1, g2))
        if got is None:
            m, p = self.model, self.scene.robots[i].prefix
            n1, n2 = sorted((m.body(int(m.geom_bodyid[g1])).name,
                             m.body(int(m.geom_bodyid[g2])).name))
            got = names[(g1, g2)] = (n1.removeprefix(p), n2.removeprefix(p))
        return got

    def self_contacts(self) -> list[dict]:
        """Every interval of a robot's bodies touching each other (those that touch at rest are
        excluded in the scene): ``{robot, bodies, t_start, t_end, max_penetration_m}``.
        """
        return sorted(self.self_contact_events + [dict(e) for e in self._open_self.values()],
                      key=lambda e: (e["t_start"], e["robot"], e["bodies"]))

    def contacts(self) -> list[dict]:
        """Every contact interval so far: ``{between, t_start, t_end, max_penetration_m}``."""
        return sorted(self.contact_events + [dict(e) for e in self._open.values()],
                      key=lambda e: (e["t_start"], e["between"]))

    def end_effector_forces(self) -> np.ndarray | None:
        """(n, 3) forces the end-effectors apply on the rigid object [N] (None: not held)."""
        ob = self._object
        if ob is None or not ob["attached"]:
            return None
        d = self.data
        f = np.zeros((len(self._robots), 3))
        eq_rows = np.flatnonzero(d.efc_type[: d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        for k, e in enumerate(ob["grasp"]):
            rows = eq_rows[d.efc_id[eq_rows] == e]
            if len(rows) == 3:
                f[k] = d.efc_force[rows]  # on body1 (the object), from body2 (the hand)
        return f

    def _internal_force(self) -> float:
        """|f_int|: the end-effector forces in the null space of the grasp matrix [N]."""
        f = self.end_effector_forces()
        if f is None:
            return math.nan
        com = self.data.xipos[self._object["body"]]
        ee = np.array([self.data.site_xpos[r["ee_site"]] for r in self._robots])
        G = np.zeros((6, 3 * len(ee)))
        for k, p in enumerate(ee - com):
            G[:3, 3 * k : 3 * k + 3] = np.eye(3)
            G[3:, 3 * k : 3 * k + 3] = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]],
                                                 [-p[1], p[0], 0]])
        fv = f.reshape(-1)
        f_int = fv - np.linalg.pinv(G) @ (G @ fv)
        return float(np.linalg.norm(f_int))

    def write_scene(self, folder: str | os.PathLike) -> Path:
        """Write the simulated model as ``scene.xml`` (and its meshes) into ``folder``, with the
        initial state as the keyframe ``initial``; open it with
        ``python -m mujoco.viewer --mjcf folder/scene.xml``.
        """
        out = ensure_dir(folder)
        if self.scene.assets:
            ensure_dir(out / "meshes")
        for name, data in self.scene.assets.items():
            write_new(out / name, data)
        root = ET.fromstring(self.scene.xml)
        keys = ET.SubElement(root, "keyframe")
        ET.SubElement(keys, "key", name="initial", time="0",
                      qpos=" ".join(repr(float(x)) for x in self._qpos0))
        ET.indent(root)
        path = out / "scene.xml"
        write_new(path, ET.tostring(root, encoding="unicode").encode("utf-8"))
        return path


def _intervals(t: float, now: dict[tuple, float], open_: dict[tuple, dict], closed: list[dict],
               head: Callable[[tuple], dict]) -> None:
    """Open, extend or close contact intervals from this tick's ``{key: penetration [m]}``."""
    for key, pen in now.items():
        ev = open_.get(key)
        if ev is None:
            open_[key] = {**head(key), "t_start": t, "t_end": t, "max_penetration_m": pen}
        else:
            ev["t_end"] = t
            ev["max_penetration_m"] = max(ev["max_penetration_m"], pen)
    for key in [k for k in open_ if k not in now]:
        closed.append(open_.pop(key))


# ---------------------------------------------------------------------------- kernels
@jit
def _remainder(x: float, y: float) -> float:
    """IEEE 754 remainder of x by y > 0 for finite x (``math.remainder``, its algorithm)."""
    absx, absy = abs(x), abs(y)
    m = np.fmod(absx, absy)
    c = absy - m
    if m < c:
        r = m
    elif m > c:
        r = -c
    else:  # half-way: the even multiple
        r = m - 2.0 * np.fmod(0.5 * (absx - m), absy)
    return math.copysign(1.0, x) * r


@jit
def _measure(qpos, qvel, table, rest_q, rest_v, yaw_prev, Q, V, XY) -> bool:
    """Every robot's q and v in mobman's coordinates from MuJoCo's qpos / qvel, into the flat
    Q and V (robot i's at its offsets in ``table``), its platform position into XY; the yaw is
    continued from ``yaw_prev`` (updated). False, with nothing written, when qpos or qvel is not
    finite.

    ``table`` rows: kind (unicycle, car-like, omni), qpos and qvel address of the platform
    joint, offsets in Q and V, the number of the robot's other joints (steering, arm) and their
    offset in ``rest_q`` / ``rest_v``.
    """
    for k in range(qpos.shape[0]):
        if not math.isfinite(qpos[k]):
            return False
    for k in range(qvel.shape[0]):
        if not math.isfinite(qvel[k]):
            return False
    for i in range(table.shape[0]):
        kind, qa, va, oq, ov = table[i, 0], table[i, 1], table[i, 2], table[i, 3], table[i, 4]
        nr, orest = table[i, 5], table[i, 6]
        if kind != _OMNI:  # a free joint: position, quaternion; world linear, body angular
            w, qx, qy, qz = qpos[qa + 3], qpos[qa + 4], qpos[qa + 5], qpos[qa + 6]
            yaw = math.atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            vx, vy = qvel[va], qvel[va + 1]
            # the yaw rate: the body-frame angular velocity mapped to the world's z axis
            wx, wy, wz = qvel[va + 3], qvel[va + 4], qvel[va + 5]
            R20 = 2.0 * (qx * qz - w * qy)
            R21 = 2.0 * (qy * qz + w * qx)
            R22 = 1.0 - 2.0 * (qx * qx + qy * qy)
            omega = R20 * wx + R21 * wy + R22 * wz
            x, y = qpos[qa], qpos[qa + 1]
        else:
            x, y, yaw = qpos[qa], qpos[qa + 1], qpos[qa + 2]
            vx, vy, omega = qvel[va], qvel[va + 1], qvel[va + 2]
        yaw = yaw_prev[i] + _remainder(yaw - yaw_prev[i], 2.0 * math.pi)  # continuous
        yaw_prev[i] = yaw
        c, s = math.cos(yaw), math.sin(yaw)
        Q[oq], Q[oq + 1], Q[oq + 2] = x, y, yaw
        XY[i, 0], XY[i, 1] = x, y
        for k in range(nr):
            Q[oq + 3 + k] = qpos[rest_q[orest + k]]
        V[ov] = c * vx + s * vy
        if kind == _CARLIKE:
            o = ov + 1
        elif kind == _OMNI:
            V[ov + 1] = -s * vx + c * vy
            V[ov + 2] = omega
            o = ov + 3
        else:
            V[ov + 1] = omega
            o = ov + 2
        for k in range(nr):
            V[o + k] = qvel[rest_v[orest + k]]
    return True


@jit
def _first_non_finite(u, table) -> int:
    """The first robot (by its offset in ``table``) with a non-finite servo reference, or -1."""
    n = table.shape[0]
    for k in range(u.shape[0]):
        if not math.isfinite(u[k]):
            i = n - 1
            while table[i, 4] > k:
                i -= 1
            return i
    return -1


@jit
def _logged_contacts(geom, owner, role, floor, out) -> int:
    """The contacts of the list (ncon, 2 geoms) the log keeps, their indices into ``out``
    (grown by the caller when full; returns their number): between two robots, of a robot with
    an obstacle, of a robot's body (not a wheel) with the floor, of two bodies of one robot
    (not a wheel): :meth:`MujocoPlant._log_contacts`'s cases.
    """
    count = 0
    for k in range(geom.shape[0]):
        g1, g2 = geom[k, 0], geom[k, 1]
        a, b = owner[g1], owner[g2]
        if a < 0 and b < 0:
            continue
        if a < 0 or (b >= 0 and b < a):
            g1, g2, a, b = g2, g1, b, a
        if b >= 0:
            if a == b and (role[g1] == 3 or role[g2] == 3):
                continue  # a wheel against its own chassis' neighbours
        elif not (role[g2] == 1 or (g2 == floor and role[g1] == 2)):
            continue
        if count < out.shape[0]:
            out[count] = k
        count += 1
    return count
