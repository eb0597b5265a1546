"""Experiments: scenario files (:mod:`mobman.experiments.scenario`), their feasibility
checks, building and running them (:mod:`mobman.experiments.runner`), run folders, sweeps
and the benchmark.
"""

__all__: list[str] = []  # the modules are the interface; pdoc lists them one by one
