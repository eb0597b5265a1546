"""``python -m mobman.experiments.sweep SWEEP.toml --out DIR``: the same as ``mobman sweep``."""

import sys

from mobman.experiments.sweep.command import main

if __name__ == "__main__":
    sys.exit(main())
