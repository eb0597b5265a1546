"""Visualisation on meshcat: a live viewer and self-contained HTML replays (paper Fig. 6).

- :class:`LiveViewer` serves meshcat's viewer on loopback and draws the team as it moves.
- :func:`write_replay` writes one HTML file that plays a whole run offline.
- :class:`FormationScene` is what both draw: robots, desired (pink) / actual (yellow) /
  coincident (orange) prism triangles and edges, the carried plate, obstacles, trails,
  laser rays; both mark collisions in red (:mod:`mobman.viz.collisions`).

The scene's parts: :mod:`mobman.viz.transforms` (node motions), :mod:`mobman.viz.geometry`
(meshcat objects), :mod:`mobman.viz.inputs` (checked inputs), :mod:`mobman.viz.viewer_page`
(what both pages share); the live view's server: :mod:`mobman.viz.server` and its request
checks :mod:`mobman.viz.host_guard`. The run figures are in :mod:`mobman.viz.figures`.

meshcat (and tornado) are imported only when a viewer or a replay is made, never by
``import mobman`` or ``import mobman.viz``.
"""

from mobman.viz.live import LiveViewer
from mobman.viz.replay import ReplayInfo, write_replay, write_replay_info
from mobman.viz.scene import (
    COLOR_ACTUAL,
    COLOR_DESIRED,
    COLOR_MATCH,
    FormationScene,
    VizError,
    coincident,
    prism_triples,
    triangle_halves,
)

__all__ = [
    "COLOR_ACTUAL",
    "COLOR_DESIRED",
    "COLOR_MATCH",
    "FormationScene",
    "LiveViewer",
    "ReplayInfo",
    "VizError",
    "coincident",
    "prism_triples",
    "triangle_halves",
    "write_replay",
    "write_replay_info",
]
