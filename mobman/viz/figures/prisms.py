"""The prisms of an n-robot formation (section 5): their robots, the structure variables each
adds to ``r``, a triangle's planar pose (section 4) and whether desired and actual coincide.
"""

from __future__ import annotations

import numpy as np

from mobman.errors import MobmanError
from mobman.viz.figures.style import COINCIDE_TOLERANCE_M
from mobman.viz.scene import coincident, prism_triples

__all__ = ["default_prisms", "prism_variable_names", "triangle_pose", "triangles_coincide"]


def default_prisms(n_robots: int) -> list[tuple[int, int, int]]:
    """Robot index triples (0-based) of the prisms of an n-robot formation (section 5).

    Prism 0 is robots (0, 1, 2); prism j >= 1 is robots (j, j + 1, j + 2)
    (:func:`mobman.viz.scene.prism_triples`).
    """
    if n_robots < 3:
        raise MobmanError(f"a formation needs at least 3 robots, got {n_robots}")
    return prism_triples(n_robots)


def prism_variable_names(j: int) -> list[str]:
    """Names of the structure variables a prism adds to ``r``.

    Prism 0 (the leader) owns the nine variables of section 4; prism j >= 1 adds robot
    R_{j+3} (1-based) with ``q{j+1}``, ``beta{j+1}`` and ``z{j+3}``.
    """
    if j < 0:
        raise MobmanError(f"prism index must be >= 0, got {j}")
    if j == 0:
        return ["x", "y", "psi", "p", "q", "beta", "z1", "z2", "z3"]
    return [f"q{j + 1}", f"beta{j + 1}", f"z{j + 3}"]


def triangle_pose(h_triangle: np.ndarray) -> np.ndarray:
    """Planar pose of a triangle (h_a, h_b, h_c): centroid and orientation (section 4).

    ``psi = atan2(x_a - x_F, y_a - y_F)`` is measured from the world +Y axis toward +X.

    Args:
        h_triangle: vertex positions [m], (N, 3, 3) (or (N, 3, 2)).

    Returns:
        (N, 3) array of x_F [m], y_F [m], psi_F [rad].

    """
    centroid = h_triangle[:, :, 0:2].mean(axis=1)
    d = h_triangle[:, 0, 0:2] - centroid
    return np.column_stack([centroid, np.arctan2(d[:, 0], d[:, 1])])


def triangles_coincide(h_triangle: np.ndarray, h_triangle_desired: np.ndarray,
                       tolerance_m: float = COINCIDE_TOLERANCE_M) -> np.ndarray:
    """Whether every vertex of the actual triangle is within ``tolerance_m`` of the desired.

    The per-vertex test is the replay's (:func:`mobman.viz.scene.coincident`).

    Args:
        h_triangle: actual vertices [m], (..., 3, 3).
        h_triangle_desired: desired vertices [m], same shape.
        tolerance_m: largest per-vertex Euclidean distance [m].

    Returns:
        Boolean array of shape ``h_triangle.shape[:-2]``; non-finite vertices never coincide.

    """
    with np.errstate(invalid="ignore"):
        return np.all(coincident(h_triangle, h_triangle_desired, tolerance_m), axis=-1)
