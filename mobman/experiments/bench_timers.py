"""The timers of ``mobman bench``: repeated timings of a call, their statistics, the clock.

Every timing is ``{"median", "q1", "q3", "min", "max", "n"}`` (:func:`summarize`).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["CLOCKS", "clock_name", "map_timing", "set_clock", "summarize", "time_pair_us",
           "time_us"]

#: Clock of :func:`time_us`: wall time by default; ``--clock cpu`` (process time) is steadier
#: on a machine shared with other jobs.
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
_clock = CLOCKS["wall"]


def set_clock(name: str) -> None:
    """Make ``CLOCKS[name]`` the clock of :func:`time_us` from now on."""
    global _clock
    _clock = CLOCKS[name]


def clock_name() -> str:
    """The key in :data:`CLOCKS` of the clock :func:`time_us` uses."""
    return next(k for k, v in CLOCKS.items() if v is _clock)


def summarize(samples: Sequence[float]) -> dict[str, float]:
    """Median, quartiles, min, max and count of timing samples."""
    s = sorted(float(x) for x in samples)
    if not s:
        raise ValueError("no samples")
    if len(s) == 1:
        q1 = q3 = s[0]
    else:
        q1, _, q3 = statistics.quantiles(s, n=4, method="inclusive")
    return {"median": statistics.median(s), "q1": q1, "q3": q3, "min": s[0], "max": s[-1],
            "n": len(s)}


def map_timing(st: dict[str, Any], fn: Callable[[float], float]) -> dict[str, Any]:
    """The timing ``st`` with ``fn`` applied to every statistic but the count ``n`` (a share
    per robot, a sum of two timings, a change of unit).
    """
    return {k: (fn(val) if k != "n" else val) for k, val in st.items()}


def time_us(fn: Callable[[], Any], number: int, repeats: int, warmup: int = 1) -> dict:
    """Time ``fn`` [us per call]: ``repeats`` samples of ``number`` calls after warm-up."""
    perf = _clock
    for _ in range(warmup):
        for _ in range(number):
            fn()
    samples = []
    for _ in range(repeats):
        t0 = perf()
        for _ in range(number):
            fn()
        samples.append((perf() - t0) / number * 1e6)
    return summarize(samples)


def time_pair_us(fn_a: Callable[[], Any], fn_b: Callable[[], Any], number: int, repeats: int,
                 warmup: int = 1) -> tuple[dict, dict, dict]:
    """Time two calls with their samples interleaved [us per call], so that both see the same
    state of a shared machine: ``repeats`` pairs of samples of ``number`` calls each, in the
    order a b, b a, a b, ... after warm-up. Returns the timings of a and of b and the
    statistics of the pairs' ratios ``b / a`` (each pair's two samples taken back to back).
    """
    perf = _clock
    for _ in range(warmup):
        for _ in range(number):
            fn_a()
        for _ in range(number):
            fn_b()
    sa, sb = [], []
    for k in range(repeats):
        for fn, out in ((fn_a, sa), (fn_b, sb)) if k % 2 == 0 else ((fn_b, sb), (fn_a, sa)):
            t0 = perf()
            for _ in range(number):
                fn()
            out.append((perf() - t0) / number * 1e6)
    return summarize(sa), summarize(sb), summarize([b / a for a, b in zip(sa, sb, strict=True)])
