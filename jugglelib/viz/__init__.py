"""A meshcat view of the MuJoCo juggling scene: the arm at a pose, the end-effector path, rollout animations.

One module per concern:

=============================  ======================================================================
:mod:`~jugglelib.viz.server`   meshcat itself: its import, its server process, the window (its quirks, wrapped)
:mod:`~jugglelib.viz.geoms`    the model's geoms as meshcat objects, poses by MuJoCo's forward kinematics
:mod:`~jugglelib.viz.scene`    the :class:`Scene`: show a pose, paths, markers, animate a recording
=============================  ======================================================================

The names below are the package's interface; import them from :mod:`jugglelib.viz`.
"""

from jugglelib.viz.geoms import (
    DEFAULT_GROUPS,
    GeomVisual,
    SceneInputError,
    body_poses,
    geom_rgba,
    geom_visuals,
    joint_qpos_addresses,
    site_path,
)
from jugglelib.viz.scene import VIEWER_FOV, Scene
from jugglelib.viz.server import MeshcatError, MeshcatServer, live_servers

__all__ = [
    "DEFAULT_GROUPS",
    "VIEWER_FOV",
    "GeomVisual",
    "MeshcatError",
    "MeshcatServer",
    "Scene",
    "SceneInputError",
    "body_poses",
    "geom_rgba",
    "geom_visuals",
    "joint_qpos_addresses",
    "live_servers",
    "site_path",
]
