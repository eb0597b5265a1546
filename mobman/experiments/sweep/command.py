"""The command line: ``mobman sweep`` and ``python -m mobman.experiments.sweep``."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mobman.boundary import boundary, exit_code
from mobman.errors import MobmanError
from mobman.experiments.sweep.campaign import run_sweep

__all__ = ["add_sweep_arguments", "main", "sweep_command"]

def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``mobman sweep`` to ``parser``."""
    parser.add_argument("sweep", type=Path, help="sweep file (TOML: base, [set], [axes], "
                        "[[zip]], repeats)")
    parser.add_argument("--out", type=Path, required=True,
                        help="campaign folder; reuse it to resume (finished runs are skipped)")
    parser.add_argument("--workers", type=int, default=None,
                        help="local worker processes (default: all cores; 1 = in process), "
                        "or the workers of --dask local (default 2)")
    parser.add_argument("--dask", metavar="ADDRESS|local", default=None,
                        help="run on Dask: 'local' starts a loopback LocalCluster, else the "
                        "scheduler address (needs mobman[cluster])")
    parser.add_argument("--retry-failed", action="store_true",
                        help="run again the runs recorded as failed")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-plots", action="store_true", help="no aggregate box plots")


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def sweep_command(args: argparse.Namespace) -> int:
    """Run ``mobman sweep``; 0 when every run succeeded, 1 when some failed, 2 on errors.

    SIGTERM is handled like Ctrl-C: queued runs are cancelled, results.csv is written, and
    the process exits once the runs in the local workers end (each writes its DONE marker).
    Start again with the same ``--out`` to resume.
    """
    previous = signal.getsignal(signal.SIGTERM)
    with contextlib.suppress(ValueError):  # not in the main thread
        signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        with boundary("mobman sweep"):
            result = run_sweep(args.sweep, args.out, workers=args.workers, dask=args.dask,
                               progress=not args.no_progress,
                               retry_failed=args.retry_failed, plots=not args.no_plots)
    except MobmanError as exc:
        print(f"mobman sweep: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return exit_code(exc)
    except KeyboardInterrupt:
        print(f"mobman sweep: interrupted; run again with --out {args.out} to resume",
              file=sys.stderr)
        return 130
    finally:
        with contextlib.suppress(ValueError, TypeError):
            signal.signal(signal.SIGTERM, previous)
    ran = len(result.records) - result.n_skipped
    print(f"{len(result.records)} runs: {result.n_ok} ok, {result.n_failed} failed "
          f"({result.n_skipped} already done, {ran} run now in {result.wall_time_s:.1f} s); "
          f"results in {result.results_csv}")
    for rec in result.records:
        if not rec.ok:
            print(f"  failed {rec.run_id}: {rec.error}", file=sys.stderr)
    return 0 if result.n_failed == 0 else 1


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mobman.experiments.sweep SWEEP.toml --out DIR``: the same as ``mobman sweep``."""
    from mobman.experiments import sweep  # the package's summary line describes the command

    parser = argparse.ArgumentParser(prog="mobman sweep",
                                     description=sweep.__doc__.splitlines()[0])
    add_sweep_arguments(parser)
    return sweep_command(parser.parse_args(argv))
