"""The formation node: the planning layer, the safety governor and eq. 7 for the whole team.

Every control step, what :meth:`mobman.TeamController.step` does above the robots
(:meth:`mobman.TeamController.formation_reference`): the end-effector positions from the
measured configurations (the forward kinematics of every robot), the formation acquisition
(:mod:`mobman.control.acquisition`), the governor's time scaling
(:mod:`mobman.control.governor`) from the platforms' clearances (those of the robots the
safety filter held back taken at most the stop distance), the desired structure variables
r_d(tau) (planning), and the formation controller
(eq. 7) with every prism (the first prism's three robots and each later robot's prism), plus the
envelope supervisor's formation-error check. It publishes one ``reference`` frame per step:
the robots' desired end-effector positions and velocities ``x_d``, ``x_d_dot`` (eq. 7), and
``x``, ``r``, ``r_d``, ``r_d_dot``, ``r_tilde`` for the record.

The governor's clearances are those of the previous step: the robot nodes compute them (their
lasers, their team-mates) and the plant node relays them in its next ``state`` frame, so that
the governor's input does not depend on which frame arrives first. Far from obstacles (the
governor at full speed) this changes nothing; near one, the governor reacts one control period
later than in a single process.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from mobman.control.team import DT_ROUNDOFF, TeamController
from mobman.deployment.messages import Message
from mobman.deployment.node import FORMATION, PLANT, Node
from mobman.experiments.build import build_team
from mobman.experiments.scenario import Scenario

__all__ = ["FormationLayers", "FormationNode"]


class FormationLayers:
    """Planning, the governor and eq. 7 of ``team`` (module doc)."""

    def __init__(self, team: TeamController, first_prism_only: bool = False) -> None:
        self.team = team
        #: publish the first prism's references only (``deployment.later_prisms = "robot"``)
        self.first_prism_only = first_prism_only
        self._x = np.empty(3 * team.n)
        self._t_prev: float | None = None

    def step(self, t: float, qs: Sequence[np.ndarray], clearance: np.ndarray,
             filter_held: Sequence[int] = ()) -> Message:
        """The ``reference`` message of the step at ``t`` [s] (its seq set by the caller);
        ``clearance``: the platforms' clearances [m], ``filter_held``: the robots the safety
        filter held back (both of the previous step, relayed by the plant node).
        """
        team = self.team
        prev, dt0 = self._t_prev, team.control_dt
        dt = dt0 if prev is None else t - prev
        if prev is not None and abs(dt - dt0) <= DT_ROUNDOFF * dt0:
            dt = dt0
        x = self._x
        for i, rc in enumerate(team.robots):
            x[3 * i: 3 * i + 3] = rc.model.kinematics(qs[i]).h
        plan, gov, cmd = team.formation_reference(t, dt, x, clearance, filter_held, qs)
        self._t_prev = t
        env = team.envelope
        env.check(t, dt, [], [], [], [], [], cmd.r_tilde)
        st = env.state
        fields: dict[str, Any] = {
            "sigma": 1.0 if gov is None else gov.sigma, "status": st.status,
            "reason": st.reason, "quantity": st.quantity, "robot": st.robot,
            "t_trip": st.t_trip}
        if gov is not None:
            fields.update(tau=gov.tau, clearance=gov.clearance, clearance_robot=gov.robot,
                          stopped_s=gov.stopped_s, blocked=gov.blocked,
                          filter_held=gov.filter_held)
        x_d, x_d_dot = cmd.x_d, cmd.x_d_dot
        if self.first_prism_only:  # the later prisms' references come from their robots
            x_d, x_d_dot = x_d[:9], x_d_dot[:9]
        arrays = {"x": x.copy(), "x_d": x_d, "x_d_dot": x_d_dot, "r": cmd.r,
                  "r_d": plan.r_d, "r_d_dot": plan.r_d_dot, "r_tilde": cmd.r_tilde}
        return Message("reference", 0, t, FORMATION, fields, arrays)

    def report(self) -> dict[str, Any]:
        """The governor's counters and the formation acquisition's time."""
        gov, acq = self.team.governor, self.team.acquisition
        return {"acquisition_time_s": 0.0 if acq is None else acq.acquisition_time_s,
                "governor": None if gov is None else {
            "slowed_s": gov.slowed_time_s, "stopped_s": gov.stopped_time_s,
            "trajectory_time_s": gov.tau}}


class FormationNode(Node):
    """The formation node's process (module doc)."""

    def __init__(self, scenario: Scenario, listen: Sequence[str] = (),
                 connect: Sequence[str] = ()) -> None:
        super().__init__(scenario, FORMATION, listen, connect)
        self.team = build_team(scenario)
        self.layers = FormationLayers(
            self.team, first_prism_only=scenario.config.deployment.later_prisms == "robot")
        self.audience = FORMATION  # the state and control frames sent to it
        self.out = self.sender("reference")

    def run(self) -> str:
        """The loop: one ``reference`` per ``state`` frame, until the end."""
        self.ready()
        if not self.wait_plant(self.config.startup_timeout_s):
            return "the plant node did not appear within deployment.startup_timeout_s"
        inbox, n = self.inbox, self.team.n
        k_done, state = -1, None
        while True:
            why, k, t = self.next_state(k_done)
            if why is not None:
                return why
            new = inbox.take("state", PLANT, self.now(t), k)
            if new is not None:
                state = new
            if new is None or new.seq < k:
                inbox.note_late("state", PLANT)
            if state is None:
                msg = Message("reference", k, t, FORMATION, {"hold": True})
            else:
                qs = [state.arrays[f"q{i}"] for i in range(n)]
                c = state.arrays.get("clearance")
                clearance = np.full(n, math.inf) if c is None else c
                h = state.arrays.get("filter_held")
                held = () if h is None else tuple(int(i) for i in np.flatnonzero(h))
                msg = self.layers.step(t, qs, clearance, held)
                msg.seq = k
            self.out.send(msg)
            k_done = k

    def report(self) -> Message:
        """The ``report`` message sent at the end."""
        return Message("report", 0, 0.0, self.name, {
            "node": self.name, **self.layers.report(), "cost_s": self.cost(),
            "links": self.link_summaries(), "senders": self.senders_summary()})
