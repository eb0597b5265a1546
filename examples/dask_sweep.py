"""The same kind of sweep on a Dask cluster: here a LocalCluster on loopback started for the
sweep (``--dask local``); give a scheduler address (``tcp://host:8786``) to use a real cluster,
with the campaign folder on a file system the workers share.

    python examples/dask_sweep.py [--dask local] [--workers 2] [--quick]

Needs dask.distributed (``pip install 'mobman[cluster]'``). Each run's seed comes from its
scenario, so the results do not depend on where it ran: the script checks it against the same
runs in this process.
"""

import argparse
import tempfile
from pathlib import Path

from mobman.experiments.sweep import read_results, run_sweep

BASE = Path(__file__).parent / "paper_experiment1.toml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dask", default="local", help="'local' or a scheduler address")
    parser.add_argument("--workers", type=int, default=2, help="workers of a local cluster")
    parser.add_argument("--quick", action="store_true", help="2 runs of 2 s")
    args = parser.parse_args()
    duration = 2.0 if args.quick else 20.0
    sweep = {"base": str(BASE), "set": {"duration": duration,
                                        "analysis.transient_s": duration / 2},
             "axes": {"seed": [1, 2] if args.quick else [1, 2, 3, 4]}}
    with tempfile.TemporaryDirectory() as tmp:
        on_dask = run_sweep(sweep, Path(tmp) / "dask", workers=args.workers, dask=args.dask,
                            progress=False, plots=False)
        here = run_sweep(sweep, Path(tmp) / "here", workers=1, progress=False, plots=False)
        a, b = read_results(on_dask.results_csv), read_results(here.results_csv)
    print(f"{len(a)} runs on Dask in {on_dask.wall_time_s:.1f} s")
    for ra, rb in zip(a, b, strict=True):
        same = ra["rms_x"] == rb["rms_x"] and ra["velocity_error_rms_mean"] == \
            rb["velocity_error_rms_mean"]
        print(f"seed {ra['seed']}: {ra['status']}, RMS x {ra['rms_x']:.6f} m, "
              f"same as in this process: {same}")


if __name__ == "__main__":
    main()
