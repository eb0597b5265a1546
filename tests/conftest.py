"""Shared fixtures: small scenarios built from the paper's experiment 1."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from mobman.experiments.scenario import Scenario, read_toml

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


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
