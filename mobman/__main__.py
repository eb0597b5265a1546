"""``python -m mobman``: the command-line interface."""

from mobman.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
