"""What mobman's two viewer pages (the live view and the replay file) share with meshcat.

- :func:`require_meshcat` imports meshcat quietly; :func:`viewer_root` finds its built viewer
  (``index.html``, ``main.min.js``) without importing its ZMQ server.
- :data:`ROOT` is the scene node everything mobman draws hangs from; :data:`CAMERA_TARGET`
  and :data:`CAMERA_OFFSET` are the helper nodes the camera script reads.
- :func:`camera_js` is the script both pages include: the camera orbits a target node that
  follows the formation.

Only the standard library is imported here; meshcat is imported inside the functions.
"""

from __future__ import annotations

from mobman.errors import VizError

ROOT = "/mobman"
CAMERA_FOV_DEG = 45.0
CAMERA_TARGET = f"{ROOT}/camera/target"
CAMERA_OFFSET = f"{ROOT}/camera/offset"

# meshcat rotates its scene root by -90 deg about x (three.js is y-up) and cancels that
# in /Cameras/default/rotated, so the camera and its orbit target live in three.js world
# coordinates. This script (put in both viewer pages) keeps the orbit target on the node
# CAMERA_TARGET, the camera starting at CAMERA_OFFSET from it, and the user's orbit as is.
CAMERA_JS = """
function mobmanFollowCamera(viewer, THREE) {
  var cam = viewer.camera;
  cam.fov = %(fov)s;
  cam.updateProjectionMatrix();
  var target = viewer.scene_tree.find(%(target)s).object;
  var offset = viewer.scene_tree.find(%(offset)s).object;
  var p = new THREE.Vector3(), o = new THREE.Vector3(), last = null;
  function step() {
    requestAnimationFrame(step);
    if (offset.position.lengthSq() === 0) return;
    target.getWorldPosition(p);
    if (last === null) {
      offset.getWorldPosition(o);
      viewer.controls.target.copy(p);
      cam.position.copy(p).add(o);
      last = p.clone();
    } else if (!p.equals(last)) {
      var d = p.clone().sub(last);
      viewer.controls.target.add(d);
      cam.position.add(d);
      last.copy(p);
    } else {
      return;
    }
    viewer.render();  // now, not next frame (controls.update runs inside)
  }
  step();
}
"""


def camera_js() -> str:
    """Return :data:`CAMERA_JS` filled in; it defines ``mobmanFollowCamera(viewer, THREE)``."""
    import json

    def segments(path: str) -> str:
        return json.dumps(path.strip("/").split("/"))

    return CAMERA_JS % {"fov": CAMERA_FOV_DEG, "target": segments(CAMERA_TARGET),
                        "offset": segments(CAMERA_OFFSET)}


def require_meshcat() -> None:
    """Import meshcat once, hiding the DeprecationWarning its ZMQ server module emits.

    Raises:
        VizError: meshcat is not installed.
    """
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, module="meshcat")
        warnings.filterwarnings("ignore", message=".*zmq.eventloop.ioloop is deprecated.*")
        try:
            import meshcat  # noqa: F401
        except ImportError as err:
            raise VizError("the visualisation needs meshcat (pip install meshcat)") from err


def viewer_root() -> str:
    """Directory of meshcat's built viewer (``index.html``, ``main.min.js``).

    Found without importing ``meshcat.servers.zmqserver`` (which pulls in ZMQ's event loop).
    """
    import importlib.util
    import os

    spec = importlib.util.find_spec("meshcat")
    if spec is None or not spec.submodule_search_locations:
        raise VizError("the meshcat package is not installed (pip install meshcat)")
    root = os.path.join(list(spec.submodule_search_locations)[0], "viewer", "dist")
    if not os.path.isfile(os.path.join(root, "main.min.js")):
        raise VizError(f"meshcat's viewer files are missing from {root}")
    return root


__all__ = ["CAMERA_FOV_DEG", "CAMERA_JS", "CAMERA_OFFSET", "CAMERA_TARGET", "ROOT", "camera_js",
           "require_meshcat", "viewer_root"]
