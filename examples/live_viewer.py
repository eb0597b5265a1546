"""The live viewer: experiment 1 drawn in the browser while it runs (meshcat, served on
loopback only).

    python examples/live_viewer.py [--open] [--speed 1] [--quick]

Open the printed address (``--open`` does it for you). ``--quick`` runs one simulated second
unpaced, checks that the page answers, and stops the viewer.
"""

import argparse
import urllib.request
from pathlib import Path

from mobman.experiments.runner import build_simulation
from mobman.experiments.scenario import load_scenario
from mobman.viz.live import LiveViewer

SCENARIO = Path(__file__).parent / "paper_experiment1.toml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--open", action="store_true", help="open the page in a browser")
    parser.add_argument("--speed", type=float, default=1.0, help="simulated s per wall s")
    parser.add_argument("--quick", action="store_true", help="1 s, unpaced, then stop")
    args = parser.parse_args()
    sc = load_scenario(SCENARIO, ["duration=1"] if args.quick else [])
    sim = build_simulation(sc)
    speed = 0.0 if args.quick else args.speed  # 0: no pacing
    with LiveViewer([rs.model for rs in sim.robots], sim.environment.obstacles, host="127.0.0.1",
                    open_browser=args.open, speed=speed) as viewer:
        print(f"viewer at {viewer.url}")
        if args.quick:  # the page is served while the loop runs
            with urllib.request.urlopen(viewer.url, timeout=10) as page:
                print(f"page: HTTP {page.status}, {len(page.read())} bytes")

        def on_frame(t, q, h, h_desired):
            viewer.update(t, q, h, h_desired)

        res = sim.run(on_frame=on_frame)
    print(f"{res.t[-1]:.2f} s simulated; viewer stopped")


if __name__ == "__main__":
    main()
