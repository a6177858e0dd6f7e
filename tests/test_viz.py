"""The meshcat view: geoms -> meshcat objects, poses from MuJoCo, the server's lifetime, animations.

``no_leaks`` (used by every test here and by test_tuning / test_browser) fails a test that leaves a
process behind: a child of the test process, or a jugglelib meshcat server started anywhere meanwhile.
"""

import base64
import contextlib
import os
import re
import socket
import subprocess
import sys
import textwrap
import time

import mujoco
import numpy as np
import pytest
import umsgpack
from hypothesis import given, settings
from hypothesis import strategies as st

from jugglelib import sim, viz
from jugglelib.sim.model import ball_seat_frame, layout
from jugglelib.wam import JOINT_NAMES, wam4

# --------------------------------------------------------------------------------------------------
# Leak guard
# --------------------------------------------------------------------------------------------------


def _processes() -> dict[int, tuple[int, str, str]]:
    """pid -> (parent pid, state, command line) of every process visible in /proc."""
    table = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as handle:
                fields = handle.read().rsplit(")", 1)[1].split()
            with open(f"/proc/{entry}/cmdline", "rb") as handle:
                cmdline = handle.read().replace(b"\0", b" ").decode("utf-8", "replace")
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        table[int(entry)] = (int(fields[1]), fields[0], cmdline)
    return table


def _running(table) -> set[int]:
    return {pid for pid, (_, state, _) in table.items() if state != "Z"}


def _descendants(table, root: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for pid, (ppid, _, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    found, todo = set(), [root]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


# Every process started from this test session inherits this variable: a meshcat server that outlives its
# parent (re-parented, so no longer a descendant) is still recognised as ours, and servers of other
# sessions on the same machine are not.
SESSION = f"{os.getpid()}-{time.time_ns()}"
os.environ["JUGGLELIB_TEST_SESSION"] = SESSION


def _ours(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/environ", "rb") as handle:
            return f"JUGGLELIB_TEST_SESSION={SESSION}".encode() in handle.read().split(b"\0")
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return False


def _suspects(table) -> set[int]:
    """Running descendants of this process, and meshcat servers started from this session anywhere."""
    tagged = {pid for pid, (_, _, cmd) in table.items() if viz.server._SERVER_TAG in cmd and _ours(pid)}
    return (_descendants(table, os.getpid()) | tagged) & _running(table)


@contextlib.contextmanager
def leak_guard(grace: float = 8.0):
    """Fail if the block leaves new processes (children or meshcat servers) or unclosed servers behind."""
    before = _suspects(_processes())
    yield
    deadline = time.monotonic() + grace
    while True:
        table = _processes()
        new = _suspects(table) - before
        if not new or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert not new, f"leaked processes: {[table[p][2][:120] for p in new]}"
    assert viz.live_servers() == (), f"unclosed meshcat servers: {viz.live_servers()}"


@pytest.fixture
def no_leaks():
    with leak_guard():
        yield


pytestmark = pytest.mark.usefixtures("no_leaks")


def port_is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@pytest.fixture(scope="module")
def model():
    return sim.load_model()


# --------------------------------------------------------------------------------------------------
# Geoms -> meshcat objects
# --------------------------------------------------------------------------------------------------

PRIMITIVES = """
<mujoco>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0 0 0" width="8" height="8"/>
    <material name="checker" texture="grid"/>
    <material name="green" rgba="0 1 0 1"/>
    <mesh name="tetra" vertex="0 0 0  1 0 0  0 1 0  0 0 1"/>
    <hfield name="terrain" nrow="2" ncol="2" size="1 1 0.1 0.1"/>
  </asset>
  <worldbody>
    <geom name="plane" type="plane" size="0 0 1" material="checker"/>
    <geom name="hfield" type="hfield" hfield="terrain"/>
    <body name="b" pos="0 0 1">
      <freejoint/>
      <geom name="sphere" type="sphere" size="0.1" material="green"/>
      <geom name="own_colour" type="sphere" size="0.1" material="green" rgba="1 0 0 0.5" pos="0.3 0 0"/>
      <geom name="capsule" type="capsule" size="0.05 0.2" pos="0 0.3 0"/>
      <geom name="cylinder" type="cylinder" size="0.05 0.2" pos="0 -0.3 0"/>
      <geom name="ellipsoid" type="ellipsoid" size="0.1 0.2 0.3" pos="0 0 0.5"/>
      <geom name="box" type="box" size="0.1 0.2 0.3" pos="0 0 -0.5"/>
      <geom name="mesh" type="mesh" mesh="tetra" pos="0.5 0.5 0"/>
      <geom name="invisible" type="sphere" size="0.1" rgba="1 1 1 0"/>
      <geom name="collision_only" type="sphere" size="0.1" group="3"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def primitives():
    return mujoco.MjModel.from_xml_string(PRIMITIVES)


def test_every_visible_geom_is_drawn_with_its_type(primitives):
    visuals, skipped = viz.geom_visuals(primitives)
    by_name = {v.name: v for v in visuals}
    assert set(by_name) == {
        "plane",
        "sphere",
        "own_colour",
        "capsule",
        "cylinder",
        "ellipsoid",
        "box",
        "mesh",
    }
    assert skipped == ("hfield",)  # meshcat cannot show it: reported, not silently dropped
    kinds = {name: [type(g).__name__ for g, _ in v.parts] for name, v in by_name.items()}
    assert kinds["capsule"] == ["Cylinder", "Sphere", "Sphere"]
    assert kinds["mesh"] == ["TriangularMeshGeometry"]
    box = by_name["box"].parts[0][0]
    assert box.lengths == pytest.approx([0.2, 0.4, 0.6])
    cylinder, pose = by_name["cylinder"].parts[0]
    assert cylinder.height == pytest.approx(0.4) and cylinder.radiusTop == pytest.approx(0.05)
    # three.js cylinders run along y: the part's pose turns y into the geom's z axis
    assert pose[:3, :3] @ np.array([0.0, 1.0, 0.0]) == pytest.approx([0.0, 0.0, 1.0])
    capsule_caps = [p[:3, 3] for _, p in by_name["capsule"].parts[1:]]
    assert sorted(c[2] for c in capsule_caps) == pytest.approx([-0.2, 0.2])
    ellipsoid_pose = by_name["ellipsoid"].parts[0][1]
    assert np.diag(ellipsoid_pose)[:3] == pytest.approx([0.1, 0.2, 0.3])
    tetra = by_name["mesh"].parts[0][0]
    assert tetra.vertices.shape == (4, 3) and tetra.faces.shape[1] == 3
    assert tetra.faces.max() < 4  # indices into this mesh's own vertices


def test_geom_colours_follow_mujoco_rules(primitives):
    by_name = {v.name: v for v in viz.geom_visuals(primitives)[0]}
    assert by_name["sphere"].rgba == pytest.approx([0, 1, 0, 1])  # the material's colour
    assert by_name["own_colour"].rgba == pytest.approx([1, 0, 0, 0.5])  # an explicit rgba wins
    # a textured material: the material rgba (white) times the texture's mean (half black, half white)
    assert by_name["plane"].rgba[:3] == pytest.approx([0.5, 0.5, 0.5], abs=0.02)


def test_scene_geoms_cover_the_arm_funnel_and_balls(model):
    visuals, skipped = viz.geom_visuals(model)
    assert skipped == ()
    bodies = {v.body for v in visuals}
    assert {"shoulder_yaw", "upper_arm", "forearm", "funnel", "ball_1", "ball_2"} <= bodies
    drawn = [g for g in range(model.ngeom) if model.geom_group[g] in viz.DEFAULT_GROUPS]
    assert len(visuals) == len(drawn)
    colours = {v.name: v.rgba for v in visuals}
    assert colours["ball_1"] == pytest.approx([0.85, 0.15, 0.15, 1.0], abs=1e-6)
    assert colours["ball_2"] == pytest.approx([0.15, 0.35, 0.85, 1.0], abs=1e-6)
    funnel = [v for v in visuals if v.body == "funnel"]
    assert len(funnel) == 36  # the wedges, drawn from the model's meshes
    assert all(v.rgba == pytest.approx([0.95, 0.55, 0.15, 1.0], abs=1e-6) for v in funnel)


# --------------------------------------------------------------------------------------------------
# Kinematics through MuJoCo
# --------------------------------------------------------------------------------------------------


def test_body_poses_are_mujocos_forward_kinematics(model):
    data = mujoco.MjData(model)
    qpos = model.key_qpos[0].copy()
    poses = viz.body_poses(model, data, qpos)
    reference = mujoco.MjData(model)
    reference.qpos[:] = qpos
    mujoco.mj_forward(model, reference)
    assert poses[:, :3, 3] == pytest.approx(reference.xpos)
    assert poses[:, :3, :3] == pytest.approx(reference.xmat.reshape(-1, 3, 3))
    with pytest.raises(viz.SceneInputError, match=r"qpos has shape \(4,\), expected \(18,\)"):
        viz.body_poses(model, data, qpos[:4])
    with pytest.raises(ValueError, match="finite"):
        viz.body_poses(model, data, np.full(model.nq, np.nan))


def test_site_path_matches_the_ball_seat_and_the_seated_ball(model):
    home = model.key_qpos[0][:4]
    (path,) = viz.site_path(model, JOINT_NAMES, [home])
    seat, _ = ball_seat_frame(model, home)
    assert path == pytest.approx(seat)
    adr = layout(model).ball_qpos[0]
    assert path == pytest.approx(model.qpos0[adr : adr + 3], abs=1e-5)  # scene.xml seats ball 1 there
    with pytest.raises(ValueError, match="no site named 'nose'"):
        viz.site_path(model, JOINT_NAMES, [home], site="nose")
    with pytest.raises(ValueError, match="no joint named 'wrist'"):
        viz.site_path(model, ["wrist"], [[0.0]])


@settings(max_examples=20)
@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4))
def test_site_path_keeps_the_seat_at_its_distance_from_the_shoulder(model, q):
    """The ball seat is rigidly attached: its distance from the shoulder (fixed point of yaw and pitch)
    depends on the elbow only; the shoulder joints rotate it about the shoulder centre."""
    shoulder = mujoco.MjData(model)
    mujoco.mj_kinematics(model, shoulder)
    centre = shoulder.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "shoulder_pitch")]
    q = np.array(q)
    moved = q.copy()
    moved[:3] = 0.0
    a, b = viz.site_path(model, JOINT_NAMES, [q, moved])
    assert np.linalg.norm(a - centre) == pytest.approx(np.linalg.norm(b - centre), abs=1e-9)


# --------------------------------------------------------------------------------------------------
# The server
# --------------------------------------------------------------------------------------------------


def test_server_stops_on_close_and_frees_its_ports():
    with viz.MeshcatServer() as server:
        assert server.alive and server in viz.live_servers()
        zmq_port, web_port = server.ports
        assert not port_is_free(web_port)
    assert not server.alive
    assert viz.live_servers() == ()
    assert port_is_free(zmq_port) and port_is_free(web_port)
    server.close()  # idempotent


def test_server_exits_when_its_parent_dies():
    """A killed kernel must not leave a server behind: the server watches its parent."""
    code = textwrap.dedent(
        """
        import os, signal
        from jugglelib.viz import MeshcatServer
        server = MeshcatServer()
        print(server.pid, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)  # no atexit, no finaliser
        """
    )
    child = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    pid = int(child.stdout.split()[0])
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and pid in _running(_processes()):
        time.sleep(0.05)
    assert pid not in _running(_processes())


def test_import_is_silent_and_close_does_not_raise():
    """meshcat's DeprecationWarning is silenced at import; Scene.close works (meshcat's close raises)."""
    code = "import jugglelib.viz as v; s = v.Scene(server=True); s.close(); s.close(); print(s.server.alive)"
    done = subprocess.run(
        [sys.executable, "-W", "error::DeprecationWarning", "-c", code],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"


def _scene_commands(html: str) -> list[dict]:
    """The meshcat commands embedded in a static scene page (base64 msgpack, as the server writes them)."""
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [umsgpack.unpackb(base64.b64decode(blob)) for blob in blobs]


def test_online_scene_sends_the_model_and_the_poses_to_the_server(model):
    with viz.Scene(model) as scene:
        qpos = model.key_qpos[0].copy()
        scene.show(qpos, hidden=["ball_2"])
        commands = _scene_commands(scene.static_html())
    objects = {c["path"] for c in commands if c["type"] == "set_object"}
    for visual in scene.geoms:
        assert f"/meshcat/jugglelib/bodies/{visual.body}/{visual.name}/0" in objects
    transforms = {
        c["path"]: np.array(c["matrix"]).reshape(4, 4).T for c in commands if c["type"] == "set_transform"
    }
    for body in scene.drawn_bodies:
        assert transforms[f"/meshcat/jugglelib/bodies/{body}"] == pytest.approx(scene.poses[body])
    funnel = transforms["/meshcat/jugglelib/bodies/funnel"]
    reference = mujoco.MjData(model)
    reference.qpos[:] = qpos
    mujoco.mj_kinematics(model, reference)
    assert funnel[:3, 3] == pytest.approx(
        reference.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "funnel")]
    )
    hidden = [
        c for c in commands if c["type"] == "set_property" and c["path"] == "/meshcat/jugglelib/bodies/ball_2"
    ]
    assert hidden and hidden[-1]["value"] is False


def test_offline_scene_records_without_a_server(model):
    scene = viz.Scene(model, server=None)
    assert not scene.online and scene.url is None and scene.commands_sent == 0
    scene.show(model.key_qpos[0], hidden=["ball_1"])
    assert scene.visible["ball_1"] is False and scene.visible["ball_2"] is True
    scene.show(model.key_qpos[0])
    assert scene.visible["ball_1"] is True
    with pytest.raises(ValueError, match="wrist"):
        scene.show(model.key_qpos[0], hidden=["wrist"])
    with pytest.raises(viz.MeshcatError, match="offline"):
        scene.static_html()
    with pytest.raises(ValueError, match="path 'p'"):
        scene.set_path("p", np.zeros((1, 3)))
    with pytest.raises(TypeError, match="MjModel"):
        viz.Scene("scene.xml", server=None)


def test_show_sends_only_what_changed(model):
    with viz.Scene(model) as scene:
        qpos = model.key_qpos[0].copy()
        scene.show(qpos)
        sent = scene.commands_sent
        scene.show(qpos)
        assert scene.commands_sent == sent
        qpos[3] += 0.2  # the elbow: forearm, wrist plate and funnel move, nothing else
        scene.show(qpos)
        assert scene.commands_sent - sent == 3


# --------------------------------------------------------------------------------------------------
# Animation
# --------------------------------------------------------------------------------------------------


def test_animate_qpos_samples_frames_at_fps(model):
    scene = viz.Scene(model, server=None)
    dt = wam4().control_dt
    t = np.arange(1000) * dt  # 2 s at 500 Hz
    qpos = np.tile(model.key_qpos[0], (len(t), 1))
    qpos[:, 1] += 0.3 * np.sin(t)
    qpos[700:] = np.nan  # a rollout that stopped after 1.4 s
    summary = scene.animate_qpos(t, qpos, fps=25.0)
    assert summary["frames"] == 36  # 0 .. 1.4 s at 25 frames per second
    assert summary["duration"] == pytest.approx(1.398)  # the last frame is the last sample
    funnel = summary["bodies"].index("funnel")
    data = mujoco.MjData(model)
    for frame in (0, 10, 35):
        expected = viz.body_poses(model, data, qpos[min(frame * 20, 699)])
        assert summary["positions"][frame, funnel] == pytest.approx(expected[model.body("funnel").id, :3, 3])
    with pytest.raises(ValueError, match="fps"):
        scene.animate_qpos(t, qpos, fps=0.0)
    with pytest.raises(ValueError, match="no finite sample"):
        scene.animate_qpos(t, np.full_like(qpos, np.nan))


def test_animate_recording_plays_the_recorded_balls(model):
    from jugglelib.policy import JugglingPolicy
    from jugglelib.tuning import DEFAULT_POLICY_DIR

    policy = JugglingPolicy.load(DEFAULT_POLICY_DIR / "expert.json")
    result = sim.rollouts(policy, 1, noise=None, max_duration=1.0, record=True)
    with viz.Scene(model) as scene:
        summary = scene.animate(result.recording, 0, fps=50.0)
        commands = _scene_commands(scene.static_html())
    stride = round(1.0 / (50.0 * result.dt))
    ball_2 = summary["bodies"].index("ball_2")
    recorded = result.recording.balls[0, :, 1]
    valid = int(np.isfinite(recorded[:, 0]).sum())
    every = recorded[:valid:stride]
    assert summary["positions"][: len(every), ball_2] == pytest.approx(every)
    assert summary["positions"][-1, ball_2] == pytest.approx(recorded[valid - 1])  # ends on the last sample
    (animation,) = [c for c in commands if c["type"] == "set_animation"]
    paths = {a["path"] for a in animation["animations"]}
    assert "/meshcat/jugglelib/bodies/ball_2" in paths and "/meshcat/jugglelib/bodies/forearm" in paths
    with pytest.raises(viz.SceneInputError, match=r"rollout must be an integer >= 0 and <= 0"):
        viz.Scene(model, server=None).animate(result.recording, 1)


def test_the_leak_guard_catches_a_server_left_running():
    with pytest.raises(AssertionError, match="leaked processes"):
        with leak_guard(grace=0.5):
            server = viz.MeshcatServer()
    server.close()


def test_an_unreferenced_server_is_stopped_by_the_garbage_collector():
    import gc

    server = viz.MeshcatServer()
    pid = server.pid
    del server
    gc.collect()
    assert pid not in _running(_processes())
