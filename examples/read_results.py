"""Reading a run's results and plotting them: ``summary.json`` (the headline numbers),
``timeseries.npz`` (every recorded signal, read with :func:`mobman.viz.figures.load_run`) and a
figure of your own with Matplotlib.

    python examples/read_results.py [--run DIR] [--png errors.png] [--quick]

Without ``--run`` it first runs experiment 1 (``mobman run`` writes the same folder).
"""

import argparse
import json
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mobman.experiments.runner import run_scenario  # noqa: E402
from mobman.experiments.scenario import load_scenario  # noqa: E402
from mobman.viz.figures import load_run  # noqa: E402

SCENARIO = Path(__file__).parent / "paper_experiment1.toml"


def report(run_dir: Path, png: Path) -> None:
    summary = json.loads((run_dir / "summary.json").read_text())
    print(f"{summary['scenario']}: completed={summary['completed']}, "
          f"{summary['sim_time_s']:g} s simulated, real-time factor "
          f"{summary['real_time_factor']:.1f}")
    print("RMS formation error:", {k: round(v, 4) for k, v in
                                   summary["formation_error"]["rms"].items()})
    run = load_run(run_dir)
    print(f"timeseries: {run.t.size} samples of {len(run.variable_names)} structure variables "
          f"and {run.n_robots} robots")
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for k, name in enumerate(run.variable_names):
        if name in ("x", "y", "p", "q"):
            top.plot(run.t, run.r_tilde[:, k], label=name)
    top.set_ylabel("formation error [m]")
    top.legend(ncol=4)
    for r in run.robots:
        bottom.plot(run.t, np.linalg.norm(r.v_c - r.v, axis=1), label=r.name)
    bottom.set_ylabel("|v_c - v|")
    bottom.set_xlabel("t [s]")
    bottom.legend()
    fig.savefig(png, dpi=80)
    print(f"wrote {png}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=None, help="a run folder")
    parser.add_argument("--png", type=Path, default=None, help="the figure to write")
    parser.add_argument("--quick", action="store_true", help="a 3 s run to read")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = args.run
        if run_dir is None:
            run_dir = Path(tmp) / "run"
            sc = load_scenario(SCENARIO, ["duration=3"] if args.quick else [])
            run_scenario(sc, run_dir, replay=False, plots=False)
        report(run_dir, args.png or Path(tmp) / "errors.png")


if __name__ == "__main__":
    main()
