"""Shared fixtures: small scenarios built from the paper's experiment 1."""

from __future__ import annotations

import copy
import json
import os
import tempfile
from pathlib import Path

import pytest

from mobman.experiments.scenario import Scenario, read_toml

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


@pytest.fixture(autouse=True, scope="session")
def _temporary_files_inside_the_session(tmp_path_factory):
    """The files mobman writes to the temporary folder (an internal error's log when no run
    folder can take it) go to the session's own folder, this process's and its children's,
    instead of the system's."""
    folder = tmp_path_factory.mktemp("tmp")
    before, before_env = tempfile.tempdir, os.environ.get("TMPDIR")
    tempfile.tempdir = str(folder)
    os.environ["TMPDIR"] = str(folder)
    yield
    tempfile.tempdir = before
    if before_env is None:
        os.environ.pop("TMPDIR", None)
    else:
        os.environ["TMPDIR"] = before_env


def run_experiment1(out: Path, sets, *flags) -> tuple[int, dict]:
    """``mobman run`` of experiment 1 into ``out`` with ``--set`` overrides and flags (no plots,
    no replay, quiet); returns (exit code, summary)."""
    from mobman import cli

    argv = ["run", str(EXAMPLES / "paper_experiment1.toml"), "--out", str(out), "--no-plots",
            "--no-replay", "--quiet"]
    for s in sets:
        argv += ["--set", s]
    code = cli.main([*argv, *flags])
    return code, json.loads((Path(out) / "summary.json").read_text())


def experiment1_dict(**changes) -> dict:
    """The paper's experiment 1 as a dict, with top-level/section changes applied."""
    d = copy.deepcopy(read_toml(EXAMPLES / "paper_experiment1.toml"))
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(d.get(key), dict):
            d[key].update(value)
        else:
            d[key] = value
    return d


@pytest.fixture
def exp1_scenario():
    def make(**changes) -> Scenario:
        return Scenario.from_dict(experiment1_dict(**changes), "exp1-test", EXAMPLES)

    return make
