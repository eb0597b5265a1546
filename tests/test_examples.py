"""The example scripts a user copies run as documented."""

from __future__ import annotations

import re
import subprocess
import sys

from conftest import EXAMPLES


def test_own_plant_example_keeps_the_formation() -> None:
    """examples/own_plant.py: the controller on a plant the script writes (kinematic unicycles
    with a first-order servo lag) keeps experiment 1's formation within 3 cm / 0.03 rad after the
    transient.
    """
    out = subprocess.run(
        [sys.executable, str(EXAMPLES / "own_plant.py"), "--duration", "24"],
        capture_output=True, text=True, timeout=300, check=True,
    ).stdout
    m = re.search(r"after ([\d.]+) s: ([\d.]+) mm, ([\d.]+) mrad", out)
    assert m, out
    assert float(m.group(1)) == 12.0
    assert float(m.group(2)) < 30.0 and float(m.group(3)) < 30.0, out
    assert "kinematic fallbacks: {'R1': 0, 'R2': 0, 'R3': 0}" in out
