"""Run the mobman benchmark (same as ``mobman bench``): per-layer step times, plant tick,
experiment 1's real-time factor and the scaling with the number of robots.

Usage: ``python examples/bench_step.py [--quick] [--json] [--repeats N] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import sys

from mobman.experiments.bench import add_bench_arguments, bench_command


def main(argv: list[str] | None = None) -> int:
    """Parse the flags of ``mobman bench`` and run it."""
    parser = argparse.ArgumentParser(prog="bench_step.py", description=__doc__)
    add_bench_arguments(parser)
    return bench_command(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
