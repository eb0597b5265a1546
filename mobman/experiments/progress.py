"""Progress of a long run or campaign: a bar on a terminal, plain lines in a log.

On a terminal (stderr is a TTY) one line is redrawn in place on stderr. When the output is piped
(a log file, CI, a cluster job) a line is printed on stdout every ~10 % of the work or every
10 s of wall time, whichever comes first, so that a log shows the run is alive.
"""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]

#: with piped output: a line at every further tenth of the work, or after this long [s]
LINE_EVERY_FRACTION = 0.1
LINE_EVERY_S = 10.0


class Progress:
    """Shows ``fraction`` done with a ``detail`` text; ``enabled=False`` shows nothing."""

    def __init__(self, enabled: bool, label: str = "mobman") -> None:
        self.enabled = enabled
        self.tty = enabled and sys.stderr.isatty()
        self.label = label
        self.start = time.monotonic()
        self._next_fraction = LINE_EVERY_FRACTION
        self._last_line = self.start
        self._drawn = False

    def show(self, fraction: float, detail: str) -> None:
        """Report that ``fraction`` (0..1) of the work is done."""
        if not self.enabled:
            return
        fraction = min(max(fraction, 0.0), 1.0)
        now = time.monotonic()
        if self.tty:
            bar = "#" * int(30 * fraction)
            sys.stderr.write(f"\r[{bar:<30}] {100 * fraction:5.1f}%  {detail}")
            sys.stderr.flush()
            self._drawn = True
        elif fraction + 1e-12 >= self._next_fraction or now - self._last_line >= LINE_EVERY_S:
            print(f"{self.label}: {100 * fraction:5.1f}% {detail}", flush=True)
            while self._next_fraction <= fraction + 1e-12:
                self._next_fraction += LINE_EVERY_FRACTION
            self._last_line = now

    def elapsed(self) -> float:
        """Wall time since the start [s]."""
        return time.monotonic() - self.start

    def close(self) -> None:
        """End the bar's line (on a terminal)."""
        if self._drawn:
            sys.stderr.write("\n")
            sys.stderr.flush()
