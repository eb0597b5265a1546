"""Labels and texts that other libraries interpret (matplotlib mathtext, HTML, CSV) break no run
and inject nothing.
"""

from __future__ import annotations

import json

from conftest import EXAMPLES

from mobman import cli
from mobman.experiments.sweep.results import _csv_cell

EXP1 = str(EXAMPLES / "paper_experiment1.toml")
LABELS = ["$\\frac{1}{0}$", "<script>alert(1)</script>", '=HYPERLINK("http://x")']


def test_hostile_labels_do_not_break_the_figures_or_the_replay(tmp_path) -> None:
    sets = ["--set", "duration=2"]
    for i, label in enumerate(LABELS):
        sets += ["--set", f"robots.{i}.label={json.dumps(label)}"]
    assert cli.main(["run", EXP1, "--out", str(tmp_path), "--quiet", "--allow-incomplete",
                     *sets]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["robots"] == LABELS
    assert {"stroboscopic.png", "pose_errors.png", "parameters.png"} <= set(summary["plots"])
    assert "<script>alert(1)</script>" not in (tmp_path / "replay.html").read_text()


def test_csv_cells_that_a_spreadsheet_would_run_are_quoted() -> None:
    assert _csv_cell('=HYPERLINK("x")') == '\'=HYPERLINK("x")'
    assert _csv_cell("+cmd") == "'+cmd" and _csv_cell("@SUM(1)") == "'@SUM(1)"
    assert _csv_cell("-2.5") == "-2.5" and _csv_cell(-2.5) == "-2.5"
    assert _csv_cell("plain") == "plain"
