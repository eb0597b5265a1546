"""``deployment.mode = "zenoh"``: the scenario's nodes as separate processes on one machine,
and the entry point of one node (``mobman node``).

:func:`build_deployment` turns the single-process simulation of a scenario into a
:class:`mobman.deployment.plant_node.DeployedSimulation`: ``mobman run`` becomes the plant
node, listening on loopback on a free port (or ``deployment.listen``); when the run starts it
launches the formation node and one robot node per ``deployment.robots_per_process`` robots
(``python -m mobman node ...``, each connecting to the plant node, each with a log file), and
when it ends (or fails) it ends them: the ``control: end`` message, then SIGTERM, then SIGKILL,
each bounded in time. A launched node also ends by itself when its launcher is gone.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import mobman
from mobman.deployment.node import FORMATION, PARENT_ENV, PLANT, robot_groups, robot_node_name
from mobman.deployment.plant_node import DeployedSimulation
from mobman.deployment.transport import LOOPBACK, DeploymentError, free_port
from mobman.experiments.run_folder import scenario_toml
from mobman.experiments.scenario import Scenario
from mobman.world.simulation import Simulation

__all__ = ["DEFAULT_ENDPOINT", "build_deployment", "run_node"]

#: where ``mobman node plant`` listens without ``--listen`` or ``deployment.listen``
DEFAULT_ENDPOINT = f"tcp/{LOOPBACK}:7447"
#: wall time a node has to exit after ``end``, then after SIGTERM [s]
EXIT_GRACE_S = (10.0, 3.0)
#: lines of a failed node's log quoted in the error
LOG_TAIL_LINES = 15


def build_deployment(scenario: Scenario, sim: Simulation) -> DeployedSimulation:
    """The deployed form of ``sim`` (module doc)."""
    dep = scenario.config.deployment
    endpoint = dep.listen or (f"tcp/{LOOPBACK}:{free_port()}" if dep.launch
                              else DEFAULT_ENDPOINT)
    state: dict[str, Any] = {}

    def launch() -> tuple[Callable[[], str | None], Callable[[], dict]]:
        folder = Path(tempfile.mkdtemp(prefix="mobman-nodes-"))
        path = folder / "scenario.toml"
        path.write_text(scenario_toml(scenario.data, scenario.base_dir), encoding="utf-8")
        env = dict(os.environ)
        root = str(Path(mobman.__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
        env[PARENT_ENV] = str(os.getpid())
        procs: dict[str, tuple[subprocess.Popen, Path]] = {}
        roles = [(FORMATION, ["formation"])] + [
            (robot_node_name(j), ["robot", "--robot", str(j)])
            for j in range(len(robot_groups(len(scenario.config.robots),
                                            dep.robots_per_process)))]
        try:
            for name, role in roles:
                log = folder / f"{name}.log"
                with open(log, "wb") as fh:
                    procs[name] = (subprocess.Popen(
                        [sys.executable, "-m", "mobman", "node", role[0], str(path),
                         *role[1:], "--connect", endpoint],
                        stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                        env=env, start_new_session=True), log)
        except OSError as exc:
            _stop(procs, ended=False)
            shutil.rmtree(folder, ignore_errors=True)
            raise DeploymentError(f"could not start the node processes: {exc}") from None
        state["procs"] = procs

        def dead() -> str | None:
            for name, (p, log) in procs.items():
                if p.poll() is not None:
                    return (f"node {name} exited with code {p.returncode} before the run "
                            f"started; its log ends with:\n{_tail(log)}")
            return None

        def stop() -> dict:
            codes = _stop(procs, ended=True)
            failed = {n: _tail(procs[n][1]) for n, c in codes.items() if c != 0}
            if failed:  # kept for the user: what the failed nodes printed
                return {"exit_codes": codes, "logs": str(folder), "failed": failed}
            shutil.rmtree(folder, ignore_errors=True)
            return {"exit_codes": codes}

        return dead, stop

    out = DeployedSimulation(scenario, sim, listen=[endpoint],
                             launch=launch if dep.launch else None)
    out.endpoint = endpoint
    return out


def _tail(log: Path) -> str:
    try:
        lines = log.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(lines[-LOG_TAIL_LINES:]) or "(empty)"


def _stop(procs: dict[str, tuple[subprocess.Popen, Path]], ended: bool) -> dict[str, Any]:
    """End every process (bounded: end message already sent, then SIGTERM, then SIGKILL of
    its process group); each one's exit code.
    """
    end = time.perf_counter() + (EXIT_GRACE_S[0] if ended else 0.0)
    for p, _ in procs.values():
        try:
            p.wait(timeout=max(end - time.perf_counter(), 0.01))
        except subprocess.TimeoutExpired:
            pass
    for sig, grace in ((signal.SIGTERM, EXIT_GRACE_S[1]), (signal.SIGKILL, 5.0)):
        alive = [p for p, _ in procs.values() if p.poll() is None]
        if not alive:
            break
        for p in alive:
            try:
                os.killpg(p.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass
        end = time.perf_counter() + grace
        for p in alive:
            try:
                p.wait(timeout=max(end - time.perf_counter(), 0.01))
            except subprocess.TimeoutExpired:
                pass
    return {name: p.returncode for name, (p, _) in procs.items()}


def run_node(role: str, scenario: Scenario, robot: int | None = None,
             listen: Sequence[str] = (), connect: Sequence[str] = ()) -> int:
    """Run one formation or robot node until the plant node ends it (``mobman node``);
    returns the exit code: 0 ended by the plant, 3 the plant node was lost or never came.
    """
    if role == FORMATION:
        from mobman.deployment.formation_node import FormationNode

        node: Any = FormationNode(scenario, listen, connect)
    elif role == "robot":
        from mobman.deployment.robot_node import RobotNode

        if robot is None:
            raise DeploymentError("mobman node robot: --robot I (the robot node's index) is "
                                  "required")
        node = RobotNode(scenario, robot, listen, connect)
    else:
        raise DeploymentError(f"unknown node role {role!r}; valid: formation, robot, {PLANT}")
    try:
        why = node.run()
        if why == "end":
            node.sender("report", node.name, faults=False).send(node.report())
            time.sleep(0.05)  # let the frame leave before the session closes
            return 0
        print(f"mobman node {node.name}: {why}", file=sys.stderr)
        return 3
    finally:
        node.close()
