"""The clearance figure shows the range that matters: the minimum readable, the safety
governor's distances drawn, far-away starts off the top of the plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from test_plots import _axes, _write_run

from mobman.viz.figures import clearance_figure, load_run, plot_run, safety_distances
from mobman.viz.figures.clearance import MIN_SHOWN_M


def test_the_y_range_fits_the_minimum_and_the_distances(tmp_path: Path) -> None:
    run = load_run(_write_run(tmp_path / "run", 3))
    lowest = float(np.nanmin(run.min_clearance))
    highest = float(np.nanmax(run.min_clearance))
    figure = clearance_figure(run, {"slow": 0.08, "stop": 0.03})
    (ax,) = _axes(figure, "full")
    lines = [line for line in ax.get_lines() if line.get_gid() == "safety_distance"]
    ys = sorted(float(line.get_ydata()[0]) for line in lines)
    assert len(ys) == 2
    f = ys[1] / 0.08  # the axis' unit factor
    np.testing.assert_allclose(ys[0], f * 0.03, rtol=1e-12)
    bottom, top = ax.get_ylim()
    np.testing.assert_allclose(top, f * max(MIN_SHOWN_M, 3 * lowest, 1.5 * 0.08), rtol=1e-12)
    assert bottom < 0.0 and bottom <= f * 1.1 * lowest
    assert f * highest > top  # the far-away part leaves the plot; the minimum is readable
    texts = [t.get_text() for t in ax.texts]
    assert "slow 0.08 m" in texts and "stop 0.03 m" in texts
    figure = clearance_figure(run)  # no distances: none drawn
    for ax in figure.axes:
        assert not [line for line in ax.get_lines() if line.get_gid() == "safety_distance"]


def test_safety_distances_come_from_the_run_folder(tmp_path: Path) -> None:
    run_dir = _write_run(tmp_path / "run", 3)
    assert safety_distances(run_dir) == {}
    (run_dir / "scenario.toml").write_text(
        "[safety]\ngovernor = true\nslow_distance = 0.1\nstop_distance = 0.04\n")
    assert safety_distances(run_dir) == {"slow": 0.1, "stop": 0.04}
    assert any(p.name == "clearance.png" for p in plot_run(run_dir, tmp_path / "png"))
    (run_dir / "scenario.toml").write_text("[safety]\ngovernor = false\nslow_distance = 0.1\n")
    assert safety_distances(run_dir) == {}
    (run_dir / "scenario.toml").write_text("not toml [")
    assert safety_distances(run_dir) == {}
