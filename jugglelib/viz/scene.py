"""The scene in meshcat: the arm at a pose, paths, markers, rollout animations (:class:`Scene`).

Units: metres, radians, seconds. World frame as in the model (z up).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from jugglelib import validate
from jugglelib.sim.model import scene_qpos
from jugglelib.viz.geoms import (
    DEFAULT_GROUPS,
    SceneInputError,
    _hex,
    _material,
    _name,
    body_poses,
    geom_visuals,
)
from jugglelib.viz.server import (
    Animation,
    AnimationClip,
    AnimationTrack,
    MeshcatError,
    MeshcatServer,
    SetAnimation,
    _Window,
    meshcat,
    mg,
)

#: Vertical field of view (degrees) of meshcat's default camera (its viewer builds PerspectiveCamera(75, ...)).
VIEWER_FOV = 75.0


class Scene:
    """The model drawn in meshcat: ``show(qpos)``, paths, markers and ``animate(recording)``.

    ``server``: ``True`` (default) starts a :class:`MeshcatServer` owned (and closed) by this scene; a
    :class:`MeshcatServer` reuses one; ``None`` keeps the scene offline: everything is computed and kept
    in :attr:`poses`, :attr:`visible`, :attr:`paths`, :attr:`markers` but nothing is sent (for tests and
    headless use). ``model`` defaults to :func:`jugglelib.sim.load_model`.
    """

    root = "jugglelib"

    def __init__(
        self,
        model: mujoco.MjModel | None = None,
        *,
        server: MeshcatServer | bool | None = True,
        groups: tuple[int, ...] = DEFAULT_GROUPS,
        timeout: float = 10.0,
    ):
        if model is None:
            from jugglelib.sim import load_model

            model = load_model()
        if not isinstance(model, mujoco.MjModel):
            raise TypeError(f"model must be a mujoco.MjModel, got {type(model).__name__}")
        self.model = model
        self.data = mujoco.MjData(model)
        self.geoms, self.skipped = geom_visuals(model, groups)
        self.body_names = tuple(_name(model, mujoco.mjtObj.mjOBJ_BODY, b, "body") for b in range(model.nbody))
        drawn = {g.body for g in self.geoms}
        self.drawn_bodies = tuple(b for b in self.body_names if b in drawn)
        self.poses: dict[str, np.ndarray] = {}
        self.visible: dict[str, bool] = dict.fromkeys(self.drawn_bodies, True)
        self.paths: dict[str, np.ndarray] = {}
        self.markers: dict[str, np.ndarray] = {}
        self.points: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}  # name -> (points, rgba, size)
        self.camera: tuple[np.ndarray, np.ndarray] | None = None  # (target, offset) last set
        self.animation: dict[str, Any] | None = None  # summary of the animation last sent
        self.commands_sent = 0
        self._owns_server = server is True
        if server is True:
            server = MeshcatServer()
        elif server is False:
            server = None
        if server is not None and not isinstance(server, MeshcatServer):
            raise TypeError(f"server must be True, None or a MeshcatServer, got {type(server).__name__}")
        self.server = server
        self._window = _Window(server, timeout) if server is not None else None
        self._vis = meshcat.Visualizer(window=self._window) if self._window is not None else None
        try:
            self._draw_model()
            self.show(model.qpos0)
        except BaseException:
            self.close()
            raise

    # ---- meshcat plumbing -----------------------------------------------------------------------

    @property
    def online(self) -> bool:
        return self._vis is not None

    @property
    def url(self) -> str | None:
        """The page that shows the scene (None when offline)."""
        return self.server.web_url if self.server is not None else None

    def _node(self, path: str):
        return self._vis[path]

    def _send(self, path: str, method: str, *args, **kwargs) -> None:
        if self._vis is not None:
            getattr(self._node(path), method)(*args, **kwargs)
            self.commands_sent += 1

    def _draw_model(self) -> None:
        for visual in self.geoms:
            base = f"{self.root}/bodies/{visual.body}/{visual.name}"
            self._send(base, "set_transform", visual.local)
            material = _material(visual.rgba)
            for k, (geometry, pose) in enumerate(visual.parts):
                path = f"{base}/{k}"
                self._send(path, "set_object", geometry, material)
                self._send(path, "set_transform", pose)
        self._setup_view()

    def _setup_view(self) -> None:
        """Plain background, no grid or axes; the camera as the model's free camera (azimuth, elevation)."""
        self._send("/Grid", "set_property", "visible", False)
        self._send("/Axes", "set_property", "visible", False)
        self._send("/Background", "set_property", "top_color", [0.97, 0.97, 0.97])
        self._send("/Background", "set_property", "bottom_color", [0.85, 0.86, 0.88])
        distance = 1.2 * float(self.model.stat.extent)  # a little closer than MuJoCo's free camera (1.5)
        self.look_at(
            self.model.stat.center, distance, self.model.vis.global_.azimuth, self.model.vis.global_.elevation
        )

    def look_at(self, target, distance: float, azimuth: float, elevation: float) -> None:
        """Camera ``distance`` m from ``target`` (m), seen from ``azimuth`` and ``elevation`` (degrees, as
        MuJoCo's free camera: elevation < 0 looks down)."""
        target = validate.float_array(target, "camera target", shape=(3,), error=SceneInputError)
        distance = validate.positive(distance, "camera distance", unit="m", error=SceneInputError)
        a = np.deg2rad(validate.number(azimuth, "azimuth", unit="degrees", error=SceneInputError))
        e = np.deg2rad(
            validate.number(
                elevation, "elevation", minimum=-90, maximum=90, unit="degrees", error=SceneInputError
            )
        )
        forward = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        self.set_camera(target, -distance * forward)

    def frame(self, points, azimuth: float, elevation: float, *, margin: float = 1.0) -> None:
        """Look at ``points`` (n, 3) m from ``azimuth``/``elevation`` (degrees) so that all of them are in view:
        the camera aims at the centre of their bounding box, as far away as its half-diagonal r needs in
        the viewer's vertical field of view (``VIEWER_FOV``): distance = margin r / sin(fov / 2)."""
        points = validate.float_array(points, "points to frame", shape=(None, 3), error=SceneInputError)
        if len(points) == 0:
            raise SceneInputError("frame needs at least one point")
        lo, hi = points.min(axis=0), points.max(axis=0)
        radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.05)
        distance = margin * radius / np.sin(np.deg2rad(VIEWER_FOV) / 2.0)
        self.look_at(0.5 * (lo + hi), distance, azimuth, elevation)

    def set_camera(self, target, offset) -> None:
        """Point the camera at ``target`` (m, world) from ``target + offset`` (m).

        meshcat's orbit controls always turn about the viewer's origin, so the scene is drawn shifted by
        ``-target`` (everything lives under one root node) and the camera placed at ``offset``.
        """
        target, offset = np.asarray(target, dtype=float), np.asarray(offset, dtype=float)
        shift = np.eye(4)
        shift[:3, 3] = -target
        self.target = target
        self.camera = (target, offset)
        self._send(self.root, "set_transform", shift)
        # the camera node is y-up inside meshcat's z-up world: (x, y, z)_world -> (x, z, -y)
        position = [float(offset[0]), float(offset[2]), float(-offset[1])]
        self._send("/Cameras/default/rotated/<object>", "set_property", "position", position)

    # ---- what the scene shows -------------------------------------------------------------------

    def show(self, qpos, *, hidden=()) -> dict[str, np.ndarray]:
        """Draw the model at ``qpos`` (nq,); bodies named in ``hidden`` are made invisible, the others visible.

        Only the poses and visibilities that changed are sent. Returns the body poses (4 x 4, world).
        """
        hidden = set(hidden)
        unknown = hidden - set(self.body_names)
        if unknown:
            raise SceneInputError(f"hidden names bodies the model lacks: {sorted(unknown)}")
        self._stop_animation()
        poses = body_poses(self.model, self.data, qpos)
        for b, name in enumerate(self.body_names):
            if name not in self.visible:
                continue
            if name not in self.poses or not np.array_equal(self.poses[name], poses[b]):
                self.poses[name] = poses[b]
                self._send(f"{self.root}/bodies/{name}", "set_transform", poses[b])
            show = name not in hidden
            if self.visible[name] != show:
                self.visible[name] = show
                self._send(f"{self.root}/bodies/{name}", "set_property", "visible", show)
        return dict(self.poses)

    def set_path(self, name: str, points, rgba=(0.1, 0.6, 0.2, 1.0)) -> None:
        """A polyline through ``points`` (n, 3) m, e.g. the end-effector path; replaces one of the same name."""
        points = validate.float_array(points, f"path {name!r}", shape=(None, 3), error=SceneInputError)
        if len(points) < 2:
            raise SceneInputError(f"path {name!r} needs at least 2 points, got {len(points)}")
        self.paths[name] = points
        geometry = mg.PointsGeometry(points.T.astype(np.float32))
        material = mg.LineBasicMaterial(color=_hex(np.asarray(rgba)), linewidth=2)
        self._send(f"{self.root}/paths/{name}", "set_object", mg.Line(geometry, material))

    def set_points(self, name: str, points, rgba, *, size: float = 0.02) -> None:
        """Dots of ``size`` (m, drawn in world units) at ``points`` (n, 3) m, coloured per point by ``rgba``
        (n, 4) (alpha ignored); replaces a set of the same name. One object, so one command however many dots."""
        size = validate.positive(size, f"size of {name!r}", unit="m", error=SceneInputError)
        if np.size(points) == 0:  # nothing to draw: the object goes (the name stays, empty)
            self.points[name] = (np.zeros((0, 3)), np.zeros((0, 4)), size)
            self._send(f"{self.root}/points/{name}", "delete")
            return
        points = validate.float_array(points, f"points {name!r}", shape=(None, 3), error=SceneInputError)
        rgba = validate.float_array(
            rgba, f"colours of {name!r}", shape=(len(points), 4), error=SceneInputError
        )
        self.points[name] = (points, rgba, size)
        geometry = mg.PointsGeometry(points.T.astype(np.float32), color=rgba[:, :3].T.astype(np.float32))
        self._send(
            f"{self.root}/points/{name}", "set_object", mg.Points(geometry, mg.PointsMaterial(size=size))
        )

    def delete(self, name: str) -> None:
        """Remove a path ("paths/NAME"), a set of points ("points/NAME") or a marker ("markers/NAME")."""
        kind, _, key = name.partition("/")
        store = {"paths": self.paths, "points": self.points, "markers": self.markers}.get(kind)
        if store is None or not key:
            raise SceneInputError(f"delete takes 'paths/NAME', 'points/NAME' or 'markers/NAME', got {name!r}")
        store.pop(key, None)
        store.pop(key + "#style", None)
        self._send(f"{self.root}/{name}", "delete")

    def set_marker(self, name: str, position, *, radius: float = 0.02, rgba=(0.1, 0.6, 0.2, 1.0)) -> None:
        """A small sphere (radius m) at ``position`` (3,) m; calling again with a new colour/size redraws it."""
        position = validate.float_array(
            position, f"marker {name!r} position", shape=(3,), error=SceneInputError
        )
        style = (float(radius), *map(float, rgba))
        path = f"{self.root}/markers/{name}"
        if self.markers.get(name + "#style") is None or tuple(self.markers[name + "#style"]) != style:
            self.markers[name + "#style"] = np.array(style)
            self._send(path, "set_object", mg.Sphere(radius), _material(np.asarray(rgba, dtype=float)))
        pose = np.eye(4)
        pose[:3, 3] = position
        if name not in self.markers or not np.array_equal(self.markers[name], position):
            self.markers[name] = position
            self._send(path, "set_transform", pose)

    # ---- animation ------------------------------------------------------------------------------

    def animate_qpos(self, time_s, qpos, *, fps: float = 50.0, play: bool = True) -> dict[str, Any]:
        """Play the trajectory ``qpos`` (T, nq) sampled at ``time_s`` (T,) s as a meshcat animation at ``fps``.

        Frames are taken at the samples nearest to multiples of 1/fps (no interpolation); NaN rows (a
        rollout that stopped) end the animation. Returns a summary (frames, duration, fps).
        """
        qpos = validate.float_array(
            qpos, "qpos", shape=(None, self.model.nq), finite=False, error=SceneInputError
        )
        time_s = validate.float_array(
            time_s, "time_s", shape=(len(qpos),), finite=False, error=SceneInputError
        )
        fps = validate.positive(fps, "fps", unit="frames per second", error=SceneInputError)
        valid = np.all(np.isfinite(qpos), axis=1) & np.isfinite(time_s)
        n_valid = int(np.argmin(valid)) if not valid.all() else len(valid)
        if n_valid < 1:
            raise SceneInputError("the trajectory has no finite sample to animate")
        time_s, qpos = time_s[:n_valid], qpos[:n_valid]
        wanted = np.arange(time_s[0], time_s[-1] + 0.5 / fps, 1.0 / fps)
        rows = np.rint(np.interp(wanted, time_s, np.arange(n_valid))).astype(np.intp)  # nearest sample
        moving = [b for b, name in enumerate(self.body_names) if name in self.visible]
        positions = np.empty((len(rows), len(moving), 3))
        quaternions = np.empty((len(rows), len(moving), 4))
        for f, row in enumerate(rows):
            self.data.qpos[:] = qpos[row]
            mujoco.mj_kinematics(self.model, self.data)
            positions[f] = self.data.xpos[moving]
            quaternions[f] = self.data.xquat[moving][:, [1, 2, 3, 0]]  # three.js order (x, y, z, w)
        frames = list(range(len(rows)))
        clips = {}
        for k, b in enumerate(moving):
            name = self.body_names[b]
            tracks = {
                "position": AnimationTrack("position", "vector3", frames, positions[:, k].tolist()),
                "quaternion": AnimationTrack("quaternion", "quaternion", frames, quaternions[:, k].tolist()),
            }
            path = meshcat.path.Path(("meshcat", self.root, "bodies", name))
            clips[path] = AnimationClip(tracks=tracks, fps=fps)
        for name in self.visible:
            if not self.visible[name]:
                self.visible[name] = True
                self._send(f"{self.root}/bodies/{name}", "set_property", "visible", True)
        if self._window is not None:
            self._window.send(SetAnimation(Animation(clips=clips), play=play, repetitions=1))
            self.commands_sent += 1
        last = qpos[rows[-1]]
        self.poses = {
            name: pose
            for name, pose in zip(self.body_names, body_poses(self.model, self.data, last), strict=True)
            if name in self.visible
        }
        self.animation = {
            "frames": len(rows),
            "fps": float(fps),
            "duration": float(time_s[rows[-1]] - time_s[0]),
            "positions": positions,
            "bodies": tuple(self.body_names[b] for b in moving),
        }
        return self.animation

    def recording_qpos(self, recording, rollout: int = 0) -> np.ndarray:
        """qpos (T, nq) of rollout ``rollout`` of a :class:`jugglelib.sim.Recording`: the recorded arm angles
        and ball centres (orientation not recorded: upright); NaN after the rollout stopped."""
        n = recording.arm_q.shape[0]
        rollout = validate.integer(rollout, "rollout", minimum=0, maximum=n - 1, error=SceneInputError)
        return scene_qpos(self.model, recording.arm_q[rollout], recording.balls[rollout])

    def animate(
        self, recording, rollout: int = 0, *, fps: float = 50.0, play: bool = True, start: float = 0.0
    ) -> dict[str, Any]:
        """Play rollout ``rollout`` of a :class:`jugglelib.sim.Recording` from ``start`` (s) at real speed:
        frame f shows the recording at start + f / fps and the viewer shows ``fps`` frames a second."""
        qpos = self.recording_qpos(recording, rollout)
        start = validate.number(start, "start", minimum=0.0, unit="s", error=SceneInputError)
        keep = np.asarray(recording.time) >= start - 1e-9
        return self.animate_qpos(np.asarray(recording.time)[keep], qpos[keep], fps=fps, play=play)

    def show_recording(self, recording, rollout: int, t: float) -> float:
        """Draw rollout ``rollout`` of ``recording`` at the recorded step nearest to ``t`` (s, clipped to the
        part recorded); returns that step's time."""
        qpos = self.recording_qpos(recording, rollout)
        valid = np.flatnonzero(np.all(np.isfinite(qpos), axis=1))
        if valid.size == 0:
            raise SceneInputError("the recording has no finite sample to show")
        t = validate.number(t, "t", unit="s", error=SceneInputError)
        times = np.asarray(recording.time)[valid]
        row = valid[int(np.argmin(np.abs(times - t)))]
        self.show(qpos[row])
        return float(recording.time[row])

    def _stop_animation(self) -> None:
        """Remove a loaded animation, so that poses sent next are not overridden by its playback."""
        if self.animation is not None:
            self.animation = None
            if self._window is not None:
                self._window.send(SetAnimation(Animation(), play=False))
                self.commands_sent += 1
            self.poses = {}  # the viewer's poses are the animation's: resend all

    # ---- output ---------------------------------------------------------------------------------

    def static_html(self) -> str:
        """A standalone HTML page of the current scene (needs a server; about 0.9 MB, the viewer included)."""
        if self._window is None:
            raise MeshcatError("an offline scene has no static HTML: create the Scene with a server")
        return self._window.get_scene()

    def iframe(self, height: int = 420) -> str:
        """HTML of an iframe showing the live scene (for a notebook cell or an ipywidgets.HTML)."""
        if self.url is None:
            return "<div><i>meshcat view offline (no server)</i></div>"
        return (
            f'<div style="height:{int(height)}px;width:100%;resize:both;overflow:hidden">'
            f'<iframe src="{self.url}" style="width:100%;height:100%;border:none"></iframe></div>'
        )

    def close(self) -> None:
        """Close the connection, and the server if this scene started it (idempotent)."""
        if self._window is not None:
            self._window.close()
            self._window = None
            self._vis = None
        if self._owns_server and self.server is not None:
            self.server.close()

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        where = self.url or "offline"
        return f"<Scene {len(self.geoms)} geoms on {len(self.drawn_bodies)} bodies, {where}>"
