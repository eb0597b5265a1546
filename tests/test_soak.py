"""Soak test (issue 8): a long run of experiment 1 in adaptive mode, excluded from the default
suite (``@pytest.mark.slow``; run with ``pytest -m slow tests/test_soak.py``).

1800 s simulated at 200 Hz plant / 50 Hz control (the plant integrates the servo term
implicitly, so 5 ms plant steps are stable; see ``mobman.world.plant``), paper trajectory, 30%
parameter error, sigma-modification leakage 0.01 1/s toward zero.

Bounds:

- parameter estimates: with the leakage toward zero, eq. 25 gives
  ``d|chi_hat|/dt <= |gamma^-1 Phi^T H v~| - leakage |chi_hat|``, so |chi_hat| stays in a ball
  whose radius is set by the tracking error, not by time. We require max_t |chi_hat| below 20x
  the true parameter norm and the last third of the run not to exceed the second third by
  more than 5%. (The largest estimates occur in the first seconds: the robots start 0.3-0.5 m
  off the desired formation and gamma^-1 scales with the squared nominal parameters, so the
  first updates at 50 Hz are large; the sigma-modification then pulls them back.);
- formation error: no drift, max |r_tilde| in the last third <= max in the second third +
  0.01 (m or rad).

Measured once (2 cores shared with other jobs, load average about 6): wall 308 s for 1800 s
simulated (real-time factor 5.8), whole test 320 s.

======  =============  =============  ================  =====================
robot   |chi| true     |chi_hat| max  2nd third max     last third max (final)
======  =============  =============  ================  =====================
R1      130.9          408.1 (3.1x)   131.8             131.8 (128.6)
R2      130.9          387.1 (3.0x)   152.4             152.4 (127.7)
R3      130.9          1228.8 (9.4x)  145.2             145.2 (128.3)
======  =============  =============  ================  =====================

max |r_tilde| (m or rad): 0.0191 after the transient (450 s), 0.0191 in the second third,
0.0191 in the last third: the loop settles into the periodic regime of the trajectory
(period 2 pi / 0.1 = 62.8 s) and does not drift.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import EXAMPLES, experiment1_dict

from mobman.experiments.runner import build_simulation, summarize
from mobman.experiments.scenario import Scenario

DURATION_S = 1800.0
CHI_BOUND_FACTOR = 20.0
CHI_GROWTH = 1.05
ERROR_MARGIN = 0.01


@pytest.mark.slow
def test_soak(capsys):
    """Experiment 1, 1800 s at 200 / 50 Hz, adaptive (numbers: module docstring).

    Runs ``Simulation.run`` without checkpoints: compressing the growing time series every
    5 s of wall time would dominate a run this long.
    """
    d = experiment1_dict(duration=DURATION_S, rates={"plant_hz": 200.0, "control_hz": 50.0},
                         dynamics={"mode": "adaptive"})
    sc = Scenario.from_dict(d, "soak", EXAMPLES)
    sim = build_simulation(sc)
    t0 = time.perf_counter()
    res = sim.run()
    wall = time.perf_counter() - t0
    assert res.completed, res.stop_reason
    s = summarize(sc, sim, res)
    assert not s["faults"]["non_finite"]
    t = res.t
    second = (t >= DURATION_S / 3) & (t < 2 * DURATION_S / 3)
    last = t >= 2 * DURATION_S / 3
    err = np.abs(res.r_tilde).max(axis=1)
    lines = [f"wall {wall:.1f} s, sim {t[-1]:.1f} s, real-time factor {t[-1] / wall:.1f}"]
    e2, e3 = float(err[second].max()), float(err[last].max())
    lines.append(f"max |r_tilde|: second third {e2:.4f}, last third {e3:.4f}, "
                 f"after transient {float(err[t >= 450].max()):.4f}")
    ok_chi = []
    for i, rs in enumerate(sim.robots):
        chi_true = np.linalg.norm(sim.plant.models[i].parameters())  # the true model
        norm = np.linalg.norm(res.chi_hat[i], axis=1)
        assert np.all(np.isfinite(norm))
        n_max, n2, n3 = float(norm.max()), float(norm[second].max()), float(norm[last].max())
        lines.append(f"{rs.model.name}: |chi| true {chi_true:.2f}, initial {norm[0]:.2f}, max "
                     f"{n_max:.2f} ({n_max / chi_true:.2f}x), 2nd third {n2:.2f}, "
                     f"last third {n3:.2f}, final {norm[-1]:.2f}")
        ok_chi.append((n_max < CHI_BOUND_FACTOR * chi_true, n3 <= CHI_GROWTH * n2))
    with capsys.disabled():
        print("\nSOAK " + "\nSOAK ".join(lines))
    for i, (bounded, flat) in enumerate(ok_chi):
        assert bounded, f"robot {i}: parameter estimates beyond {CHI_BOUND_FACTOR}x"
        assert flat, f"robot {i}: parameter estimates still growing in the last third"
    assert e3 <= e2 + ERROR_MARGIN, "formation error drifts"
