"""A replay: a self-contained HTML page that plays a run back in any browser (no server).

    python examples/replay_run.py [--out runs/replay] [--quick]

Runs experiment 1 (``run_scenario`` writes ``replay.html`` beside the results, as
``mobman run`` does), then writes a second, shorter replay of the same robots by hand with
:func:`mobman.viz.replay.write_replay_info` from the recorded time series.
"""

import argparse
import tempfile
from pathlib import Path

from mobman.experiments.runner import run_scenario
from mobman.experiments.scenario import load_scenario
from mobman.robots.catalog import load_robot
from mobman.viz.figures import load_run
from mobman.viz.replay import write_replay_info

SCENARIO = Path(__file__).parent / "paper_experiment1.toml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="run folder (default: temporary)")
    parser.add_argument("--quick", action="store_true", help="a 3 s run")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "run"
        sc = load_scenario(SCENARIO, ["duration=3"] if args.quick else [])
        run_scenario(sc, out, replay=True, plots=False)
        page = out / "replay.html"
        print(f"{page.name}: {page.stat().st_size / 1e6:.1f} MB")
        # by hand: the first half of the run at 10 frames per second
        run = load_run(out)
        half = run.t <= run.t[-1] / 2
        robots = [load_robot("paper") for _ in run.robots]  # experiment 1's robots
        info = write_replay_info(out / "first_half.html", robots, run.t[half],
                                 [r.q[half] for r in run.robots], h=run.h[half],
                                 h_desired=run.h_desired[half], fps=10.0,
                                 title="experiment 1, first half")
        print(f"{info.path.name}: {info.n_frames} frames, {info.duration_s:.1f} s, "
              f"{info.size_bytes / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
