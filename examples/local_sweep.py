"""A parameter sweep on this machine: experiment 1 over the formation gain k1 and the dynamic
compensation mode, in local worker processes (what ``mobman sweep FILE --out DIR`` does).

    python examples/local_sweep.py [--out runs/k1_sweep] [--workers 2] [--quick]

Running it again with the same ``--out`` skips the runs already done. Prints one line per run
from ``results.csv``.
"""

import argparse
import tempfile
from pathlib import Path

from mobman.experiments.sweep import read_results, run_sweep

BASE = Path(__file__).parent / "paper_experiment1.toml"


def sweep(quick: bool) -> dict:
    """The sweep, as the content of a sweep file (see :mod:`mobman.experiments.sweep`)."""
    duration = 3.0 if quick else 30.0
    return {
        "base": str(BASE),
        "set": {"duration": duration, "analysis.transient_s": duration / 2},
        "axes": {"formation.k1": [0.25, 0.5] if quick else [0.25, 0.5, 1.0],
                 "dynamics.mode": ["fixed", "adaptive"]},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="campaign folder")
    parser.add_argument("--workers", type=int, default=2, help="local worker processes")
    parser.add_argument("--quick", action="store_true", help="4 runs of 3 s")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "sweep"
        result = run_sweep(sweep(args.quick), out, workers=args.workers, progress=False,
                           plots=not args.quick)
        rows = read_results(result.results_csv)
        print(f"{len(rows)} runs ({result.n_skipped} already done) in {result.wall_time_s:.1f} s")
        print("| k1 | dynamics | status | RMS x [m] | velocity error RMS |")
        print("|---|---|---|---|---|")
        for row in rows:
            print(f"| {row['formation.k1']} | {row['dynamics.mode']} | {row['status']} "
                  f"| {row.get('rms_x', float('nan')):.4f} "
                  f"| {row.get('velocity_error_rms_mean', float('nan')):.4f} |")


if __name__ == "__main__":
    main()
