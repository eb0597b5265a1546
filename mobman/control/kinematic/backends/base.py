"""The interface of a QP solver backend of :class:`mobman.control.kinematic.qp.QPController`.

A backend is bound at construction to the fixed structure of one
:class:`mobman.control.kinematic.qp_problem.QPData` (sizes, sparsity) and, every control step,
reads the data refilled in place and returns ``(x or None, status text)``; it never has to
check the solution (the controller does).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from mobman.control.kinematic.qp_problem import QPData


class QPBackend(ABC):
    """A QP solver bound to the fixed structure of one
    :class:`mobman.control.kinematic.qp_problem.QPData`.

    Attributes:
        data: the QP data the backend reads.
        options: the solver's settings (the backend's defaults overridden by the user's).
        name: the solver's name, as in the status texts.

    """

    name = "base"

    def __init__(self, data: QPData, options: dict[str, Any]) -> None:
        self.data = data
        self.options = options

    @abstractmethod
    def solve(self) -> tuple[np.ndarray | None, str]:
        """Solve the current data; return (x or None, status text)."""
