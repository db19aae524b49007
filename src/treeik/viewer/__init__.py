"""Browser viewer: MJCF models streamed to viser, and live multi-end-effector IK by dragging.

* :mod:`treeik.viewer.scene` — geoms and body poses of any MJCF, frame axes, paths, traces;
  :class:`Viewer` for streaming a motion (the scenario runner's ``--viz``).
* :mod:`treeik.viewer.drag` — :class:`DragApp`: one gizmo per end-effector, a fixed-rate IK loop,
  a GUI, and a translucent POE ghost (``treeik drag``), wired around one state object:
  :mod:`~treeik.viewer.state` (what the threads share), :mod:`~treeik.viewer.gui` (gizmos and
  panel), :mod:`~treeik.viewer.ik_loop` (the loop thread), :mod:`~treeik.viewer.playback`
  (scenario files played live).
* :mod:`treeik.viewer.server_log` — one rate-limited line per websocket connection viser drops
  on garbage, instead of a traceback.
* :mod:`treeik.viewer.guard` — websocket handshakes only from the viewer's own page (the
  ``Origin`` rule), client GUI updates checked before viser applies them.

A websocket client speaking viser's wire format, for tests and measurements without a browser,
lives with the tests (``tests/viser_client.py``): its imports are not the package's dependencies.

Imported lazily: ``import treeik`` does not import viser.
"""

from __future__ import annotations

from typing import Any

__all__ = ["DragApp", "RobotScene", "Viewer", "open_server"]


def __getattr__(name: str) -> Any:
    if name in ("RobotScene", "Viewer", "open_server"):
        from treeik.viewer import scene

        return getattr(scene, name)
    if name == "DragApp":
        from treeik.viewer.drag import DragApp

        return DragApp
    raise AttributeError(name)
