"""Size-like inputs are bounded by what the machine can hold, checked before allocation."""

from __future__ import annotations

import pytest
from conftest import EXAMPLES

from mobman import cli
from mobman.experiments.runner import build_team
from mobman.experiments.scenario import load_scenario
from mobman.world.recorder import memory_budget_bytes, recording_bytes

EXP1 = str(EXAMPLES / "paper_experiment1.toml")


def test_a_run_too_long_to_record_is_refused_before_anything_is_allocated(tmp_path, capsys,
                                                                          monkeypatch):
    import collections

    import mobman.world.simulation as simulation

    usage = collections.namedtuple("Usage", "total used free")(1 << 40, 0, 100 << 30)
    monkeypatch.setattr(simulation.shutil, "disk_usage", lambda path: usage)  # 100 GiB free
    code = cli.main(["run", EXP1, "--out", str(tmp_path / "x"), "--set", "duration=1e6"])
    err = capsys.readouterr().err
    assert code == 2
    # mobman run streams a long recording to the run folder: the bound is the free disk
    assert "[duration] recording 100000001 control samples takes" in err
    assert "GiB free on" in err
    assert "rates.control_hz" in err and "(--set duration=1e6)" in err
    assert not (tmp_path / "x").exists()


def test_the_recording_estimate_matches_what_is_allocated() -> None:
    from mobman.world.recorder import Recorder
    from mobman.world.simulation import Faults

    team = build_team(load_scenario(EXP1))
    rec = Recorder(team, 1000, Faults(), rays=False)
    res = rec.res
    arrays = [res.t, res.r, res.r_desired, res.r_tilde, res.h, res.h_desired,
              res.min_clearance, res.internal_force,
              *res.q, *res.v, *res.v_c, *res.v_ref, *res.chi_hat]
    assert recording_bytes(team, 1000, False) == sum(a.nbytes for a in arrays)
    assert 0 < memory_budget_bytes()


@pytest.mark.parametrize("hz", [1000.0])
def test_a_faster_control_rate_counts(hz) -> None:
    team = build_team(load_scenario(EXP1, [f"rates.control_hz={hz}"]))
    assert recording_bytes(team, 10, False) == 10 * recording_bytes(team, 1, False)


@pytest.mark.parametrize(("field", "value"), [
    ("environment.obstacles",
     "[" + ", ".join(["{kind = 'cylinder', center = [50.0, 50.0], radius = 0.1, height = 0.1}"]
                     * 10_001) + "]"),
    ("shape.times", "[" + ", ".join(str(float(k)) for k in range(100_001)) + "]"),
])
def test_counts_beyond_their_bounds_are_refused(tmp_path, capsys, field, value) -> None:
    code = cli.main(["run", EXP1, "--out", str(tmp_path / "x"), "--set", f"{field}={value}"])
    err = capsys.readouterr().err
    assert code == 2 and f"[{field}]" in err and "more than the" in err, err[-300:]
