"""The example scripts a user copies run as documented: each in its quick mode (``--quick``:
a few simulated seconds), against this source tree, with what it prints checked."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
from conftest import EXAMPLES, ROOT


def run_example(name: str, *args: str, timeout: float = 180) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True,
                       text=True, timeout=timeout, env=env, cwd=ROOT)
    assert p.returncode == 0, f"{name}: exit {p.returncode}\n{p.stdout}\n{p.stderr}"
    return p.stdout


def number(pattern: str, text: str) -> float:
    m = re.search(pattern, text)
    assert m, f"{pattern!r} not in:\n{text}"
    return float(m.group(1))


def test_own_plant_example_keeps_the_formation() -> None:
    """examples/own_plant.py: the controller on a plant the script writes (kinematic unicycles
    with a first-order servo lag) keeps experiment 1's formation within 3 cm / 0.03 rad after the
    transient.
    """
    out = run_example("own_plant.py", "--duration", "24", timeout=300)
    m = re.search(r"after ([\d.]+) s: ([\d.]+) mm, ([\d.]+) mrad", out)
    assert m, out
    assert float(m.group(1)) == 12.0
    assert float(m.group(2)) < 30.0 and float(m.group(3)) < 30.0, out
    assert "kinematic fallbacks: {'R1': 0, 'R2': 0, 'R3': 0}" in out


def test_mujoco_own_loop_from_exported_urdfs_closes_the_formation() -> None:
    out = run_example("mujoco_own_loop.py", "--quick")
    start = number(r"at the start: ([\d.]+) mm", out)
    later = number(r"second half: ([\d.]+) mm", out)
    assert "18 joints" in out  # three exported robots of 6 joints in one scene
    assert later < 0.15 * start, out  # measured: 896 mm -> 56 mm within 4 s


def test_mujoco_rigid_box_heterogeneous_team() -> None:
    out = run_example("mujoco_rigid_box.py", "--quick")
    assert "plant mujoco: completed=True" in out and "contacts: 0" in out, out
    assert number(r"after [\d.]+ s: ([\d.]+) mm", out) < 50.0  # measured 23.2 mm
    assert 0.0 < number(r"internal force on the box: RMS ([\d.]+) N", out) < 50.0


def test_pinv_vs_qp_where_joint_limits_matter() -> None:
    out = run_example("pinv_vs_qp.py", "--quick")
    rows = {m.group(1): [float(x) for x in m.group(2).split("|")]
            for m in re.finditer(r"^\| (pinv|qp) \| (.*) \|$", out, re.M)}
    assert set(rows) == {"pinv", "qp"}, out
    # both keep the shoulders inside their limits (eq. 13 by saturation in the null space;
    # measured 0 rad for both, the plain eq. 13 went 0.10 rad past them)
    assert rows["pinv"][2] < 1e-3 and rows["qp"][2] < 1e-3
    assert rows["pinv"][1] < 0.06  # and tracks as the QP does (measured 0.045 m for both)


def test_adaptation_brings_the_velocity_error_down_after_the_payload() -> None:
    out = run_example("adaptation_payload.py", "--quick")
    rows = {m.group(1): [float(x) for x in m.group(2).split("|")]
            for m in re.finditer(r"^\| (fixed|adaptive) \| (.*) \|$", out, re.M)}
    assert set(rows) == {"fixed", "adaptive"}, out
    assert rows["adaptive"][2] < 0.7 * rows["fixed"][2]  # measured 0.216 vs 0.452


def test_obstacles_and_the_laser() -> None:
    out = run_example("obstacles_laser.py", "--quick")
    assert "nearest return 0.450 m at +0.0 deg" in out, out
    assert "completed=True" in out and "collisions: 0" in out
    assert number(r"to an obstacle ([\d.]+) m", out) > 0.0


def test_live_viewer_starts_serves_and_stops_on_loopback() -> None:
    out = run_example("live_viewer.py", "--quick")
    assert re.search(r"viewer at http://127\.0\.0\.1:\d+/static/", out), out
    assert "page: HTTP 200" in out and "viewer stopped" in out


def test_replay_pages_are_written() -> None:
    out = run_example("replay_run.py", "--quick")
    assert number(r"replay\.html: ([\d.]+) MB", out) > 0.1
    assert number(r"first_half\.html: (\d+) frames", out) >= 10


def test_local_sweep() -> None:
    out = run_example("local_sweep.py", "--quick")
    assert "4 runs (0 already done)" in out, out
    assert len(re.findall(r"^\| [\d.]+ \| (fixed|adaptive) \| ok \|", out, re.M)) == 4


def test_dask_sweep_on_a_loopback_cluster_matches_local_runs() -> None:
    pytest.importorskip("distributed")
    out = run_example("dask_sweep.py", "--quick")
    assert "2 runs on Dask" in out, out
    assert out.count("ok, RMS x") == 2 and out.count("same as in this process: True") == 2


def test_a_robot_from_your_own_urdf() -> None:
    out = run_example("own_urdf_robot.py", "--quick")
    assert "my-arm: nq=6, nv=6" in out and "completed=True" in out, out
    assert number(r"after [\d.]+ s: ([\d.]+) mm", out) < 20.0  # measured 3.8 mm


def test_reading_results_and_plotting_them(tmp_path) -> None:
    png = tmp_path / "errors.png"
    out = run_example("read_results.py", "--quick", "--png", str(png))
    assert "completed=True" in out and "301 samples of 9 structure variables" in out, out
    assert png.stat().st_size > 10_000


def test_compare_dynamics_table(tmp_path) -> None:
    out = run_example("compare_dynamics.py", "--quick", "--out", str(tmp_path / "cmp"),
                      timeout=240)
    assert out.count("| paper_experiment1") == 6, out


def test_monte_carlo_quick(tmp_path) -> None:
    out = run_example("monte_carlo.py", "--quick", "--out", str(tmp_path / "mc"), "--workers",
                      "2", timeout=240)
    assert re.search(r"\| 30% \| adaptive \| 2 \|", out), out


def test_adaptation_soak_quick() -> None:
    """examples/adaptation_soak.py: every bundled robot as a team of three (and ten_robots),
    noise at twice the fault tests' level, with and without a payload step: every run completes,
    no servo reference leaves its envelope, the step guard never acts (measured: 0 in all 14)."""
    out = run_example("adaptation_soak.py", "--quick", timeout=300)
    rows = [line.split("|")[1:-1] for line in out.splitlines()
            if line.startswith("| ") and not line.startswith("| team")]
    assert len(rows) == 14, out
    for row in rows:
        cells = [c.strip() for c in row]
        assert cells[3] == "yes", out
        assert float(cells[7]) <= 1.0 + 1e-9, out
        assert cells[9] == "0", out


def test_bench_step_quick() -> None:
    out = run_example("bench_step.py", "--quick", timeout=240)
    assert "real-time factor" in out, out


def test_every_python_example_is_run_by_this_file() -> None:
    here = open(__file__).read()
    scripts = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert len(scripts) >= 12
    missing = [s for s in scripts if f'"{s}"' not in here]
    assert not missing, missing
