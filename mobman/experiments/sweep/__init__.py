"""Parameter sweeps and Monte-Carlo campaigns over scenarios (``mobman sweep``).

A sweep file names a base scenario and the scenario keys to vary; every combination of
the values is one run of :func:`mobman.experiments.runner.run_scenario`:

    base = "paper_experiment1.toml"   # relative to this file (or to the CWD)
    repeats = 1                       # optional: N seeds per combination (see below)
    plots = false                     # per-run PNG plots (default false)
    replay = false                    # per-run replay.html (default false)

    [set]                             # fixed overrides for every run
    duration = 20.0

    [axes]                            # one dimension per key, the first is the outermost
    "dynamics.mode" = ["off", "fixed", "adaptive"]
    "dynamics.parameter_error" = { start = 0.1, stop = 0.5, num = 3 }
    seed = { start = 1, stop = 5, step = 1 }

    [[zip]]                           # one dimension whose lists advance together
    "kinematic.K" = [0.5, 1.0]
    "kinematic.L_K" = [0.25, 0.5]

Ranges include ``stop`` when it lies on the grid (``{start=1, stop=5, step=1}`` is
1, 2, 3, 4, 5); their values are rounded to 12 significant digits (0.1 + 0.2 is 0.3) and
are integers when ``start``, ``stop`` (and ``step``) are. ``repeats = N`` adds an
innermost ``seed`` dimension ``seed0, ..., seed0 + N - 1`` where ``seed0`` is the seed of the
base scenario after ``[set]``; it cannot be combined with a swept ``seed``.

Output in ``out_dir``: ``results.csv`` (one row per run, rewritten atomically after each
run), ``runs/<run_id>/`` (the run's own folder: ``summary.json``, ``timeseries.npz``, ...,
and a ``DONE`` marker), ``sweep.json`` (the expanded plan) and ``plots/*.png`` (box plots
of the RMS formation and velocity errors per value of the first dimension that is not a
seed, coloured by the next one, pooled over the others). A campaign
started again with the same ``out_dir`` skips every run whose ``DONE`` marker matches its
resolved scenario (the SHA-256 of the base with every override applied, defaults filled
in): editing the base, or anything else that changes a run's scenario, runs it again. One
sweep at a time holds ``out_dir`` (a lock on ``out_dir/.sweep.lock``); another is refused.
Runs execute in local worker processes (``spawn`` context; they die with the sweep process)
or on a Dask cluster; each run's seed comes from its scenario, so results do not depend on
where it ran.
"""

from mobman.experiments.sweep.campaign import SweepResult, run_sweep
from mobman.experiments.sweep.command import add_sweep_arguments, main, sweep_command
from mobman.experiments.sweep.lock import LOCK_NAME
from mobman.experiments.sweep.plan import MAX_RUNS, SweepDimension, SweepPlan, SweepRun, load_sweep
from mobman.experiments.sweep.results import RunRecord, headline_metrics, read_results
from mobman.experiments.sweep.runs import DONE_MARKER, Runner

__all__ = [
    "DONE_MARKER",
    "LOCK_NAME",
    "MAX_RUNS",
    "RunRecord",
    "Runner",
    "SweepDimension",
    "SweepPlan",
    "SweepResult",
    "SweepRun",
    "add_sweep_arguments",
    "headline_metrics",
    "load_sweep",
    "main",
    "read_results",
    "run_sweep",
    "sweep_command",
]
