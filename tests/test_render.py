"""Rendered videos: the frames show the arm and both balls where the simulation puts them, deterministically.

The checks project points of the simulated state (ball centres, points on the arm's grey links) into the
image with a pinhole camera built here from the free camera of [mujoco-docs, Visualization] (eye = lookat -
distance * forward, forward = (cos e cos a, cos e sin a, sin e), vertical field of view
``visual/global/fovy``), not with the renderer's code. Where MuJoCo's ray cast (``mj_ray``, the physics
side, not the renderer) says the rays through the 3 x 3 pixels around a point's projection first hit the
point's geom, those pixels must have its colour: red for ball 1, blue for ball 2, bright grey for the arm.
Each check is also run on frames rendered from a wrong state, where it must fail.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import imageio_ffmpeg
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jugglelib import render, sim
from jugglelib.cli import main
from jugglelib.learning import LearnConfig, RunFolder, learn
from jugglelib.policy import JugglingPolicy
from jugglelib.sim.model import BALL_NAMES, load_model, scene_qpos

ROOT = Path(__file__).resolve().parents[1]
EXPERT_FILE = ROOT / "data" / "policies" / "expert.json"
LEARNED_FILE = RunFolder(ROOT / "data" / "results" / "learn").final_policy_file
EXPERT = JugglingPolicy.load(EXPERT_FILE)
LEARNED = JugglingPolicy.load(LEARNED_FILE)
BALL_RADIUS = 0.0375  # m, scene.xml
W, H = 320, 240
VISIBLE_GROUPS = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)  # what the renderer draws (MjvOption default)


@pytest.fixture(scope="module")
def renderer():
    with render.Renderer(W, H) as r:
        yield r


@pytest.fixture(scope="module")
def juggling():
    """3 s of the learned policy juggling (seed 0), 5 frames per second."""
    return render.rollout_clip(LEARNED, seed=0, duration=3.0, fps=5.0)


# --------------------------------------------------------------------------------------------------
# An independent pinhole model of MuJoCo's free camera, ray-cast visibility, the colour tests
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Pinhole:
    eye: np.ndarray
    forward: np.ndarray
    up: np.ndarray
    right: np.ndarray
    focal: float  # px

    @classmethod
    def of(cls, camera: render.Camera, fovy: float) -> Pinhole:
        a, e = math.radians(camera.azimuth), math.radians(camera.elevation)
        forward = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
        up = np.array([-math.sin(e) * math.cos(a), -math.sin(e) * math.sin(a), math.cos(e)])
        eye = np.array(camera.lookat) - camera.distance * forward
        return cls(eye, forward, up, np.cross(forward, up), (H / 2) / math.tan(math.radians(fovy) / 2))

    def project(self, point) -> tuple[np.ndarray, float]:
        """Pixel coordinates (u right, v down) and depth (m) of a world point."""
        d = np.asarray(point) - self.eye
        x, y, z = d @ self.right, d @ self.up, d @ self.forward
        return np.array([W / 2 + self.focal * x / z, H / 2 - self.focal * y / z]), z

    def ray(self, u: float, v: float) -> np.ndarray:
        """Direction of the ray through pixel position (u, v)."""
        return self.forward + (u - W / 2) / self.focal * self.right - (v - H / 2) / self.focal * self.up


def patch(uv) -> list[tuple[int, int]]:
    u, v = int(uv[0]), int(uv[1])
    return [(u + du, v + dv) for dv in (-1, 0, 1) for du in (-1, 0, 1)]


def seen(model, data, camera: Pinhole, uv, geom: int) -> bool:
    """The rays through the centres of the 3 x 3 pixels around ``uv`` all hit ``geom`` first (mj_ray)."""
    hit = np.zeros(1, dtype=np.int32)
    for u, v in patch(uv):
        mujoco.mj_ray(model, data, camera.eye, camera.ray(u + 0.5, v + 0.5), VISIBLE_GROUPS, 1, -1, hit)
        if hit[0] != geom:
            return False
    return True


def colour_at(image, uv, test) -> bool:
    """The majority of the 3 x 3 pixels around ``uv`` pass ``test``."""
    return sum(test(image[v, u]) for u, v in patch(uv)) >= 5


def is_red(p) -> bool:
    r, g, b = (int(c) for c in p)
    return (
        r > 100 and r > 2.5 * g and r > 2.5 * b
    )  # ball_red (0.85, 0.15, 0.15); the orange funnel is r = 1.7 g


def is_blue(p) -> bool:
    r, g, b = (int(c) for c in p)
    return b > 100 and b > 1.8 * g and b > 3 * r  # ball_blue (0.15, 0.35, 0.85); the sky is b = 1.2 g


def is_arm(p) -> bool:
    r, g, b = (int(c) for c in p)
    return min(r, g, b) > 110 and max(r, g, b) - min(r, g, b) < 30  # wam_grey (0.75, 0.75, 0.78), lit


def inside(uv, margin: float) -> bool:
    return margin <= uv[0] < W - margin and margin <= uv[1] < H - margin


def in_overlay(uv) -> bool:
    """Inside the overlay's boxes: the figures at the top left, the label at the bottom left (generous)."""
    return (uv[0] < 0.45 * W and uv[1] < 0.3 * H) or (uv[0] < 0.6 * W and uv[1] > 0.85 * H)


def grey_link(model, body: str) -> int:
    """The grey visual capsule of an arm link."""
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    (geom,) = [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == b
        and model.geom_group[g] == 2
        and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
    ]
    return geom


ARM_POINTS = (("upper_arm", (0.0, -0.33, 0.0)), ("forearm", (-0.045, 0.0, 0.2)))  # on the grey capsules' axes


def check_frames(
    renderer, clip: render.Clip, camera: str, shown: render.Clip | None = None
) -> dict[str, list[bool]]:
    """For every frame of ``clip`` (the simulation's state), render ``shown`` (default: the same clip) and
    test the colours at each ball centre and arm point the state leaves in view."""
    shown = clip if shown is None else shown
    model = load_model()
    data = mujoco.MjData(model)
    pinhole = Pinhole.of(render.CAMERAS[camera], renderer.model.vis.global_.fovy)
    balls = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in BALL_NAMES]
    links = [
        (mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b), grey_link(model, b), p) for b, p in ARM_POINTS
    ]
    found: dict[str, list[bool]] = {"ball": [], "arm": []}
    for f in range(len(clip)):
        image = renderer.render([(shown, f)], camera)
        data.qpos[:] = scene_qpos(model, clip.arm_q[f : f + 1], clip.balls[f : f + 1])[0]
        mujoco.mj_kinematics(model, data)
        targets = [(clip.balls[f, b], balls[b], (is_red, is_blue)[b], "ball") for b in range(2)]
        targets += [
            (data.xpos[body] + data.xmat[body].reshape(3, 3) @ np.array(local), geom, is_arm, "arm")
            for body, geom, local in links
        ]
        for point, geom, test, kind in targets:
            uv, _ = pinhole.project(point)
            if inside(uv, 2) and not in_overlay(uv) and seen(model, data, pinhole, uv, geom):
                found[kind].append(colour_at(image, uv, test))
    return found


# --------------------------------------------------------------------------------------------------
# The frames show the simulation's state
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("camera", sorted(render.CAMERAS))
def test_frames_show_the_arm_and_both_balls_where_the_simulation_puts_them(renderer, juggling, camera):
    found = check_frames(renderer, juggling, camera)
    assert len(found["ball"]) >= 8 and len(found["arm"]) >= 10, found  # enough of each was in view
    assert all(found["ball"]), found["ball"]
    assert all(found["arm"]), found["arm"]


def test_the_colour_checks_fail_on_frames_of_a_wrong_state(renderer, juggling):
    """The same checks on frames showing the balls 0.25 m off and the arm turned 0.6 rad: they must fail."""
    wrong = dataclasses.replace(
        juggling,
        balls=juggling.balls + np.array([0.0, 0.25, 0.0]),
        arm_q=juggling.arm_q + np.array([0.6, 0.0, 0.0, 0.0]),
    )
    found = check_frames(renderer, juggling, "side", shown=wrong)
    assert np.mean(found["ball"]) < 0.2 and np.mean(found["arm"]) < 0.5, found


def test_a_ball_that_is_not_observed_is_not_drawn(renderer, juggling):
    f = len(juggling) - 1
    balls = np.array(juggling.balls)
    balls[:, 1] = np.nan
    hidden = dataclasses.replace(juggling, balls=balls)
    blue = lambda image: sum(is_blue(p) for p in image.reshape(-1, 3))  # noqa: E731
    assert blue(renderer.render([(juggling, f)], "wide")) > 0
    assert blue(renderer.render([(hidden, f)], "wide")) == 0


def test_a_dropped_ball_hits_the_floor_or_leaves_the_frame_as_the_simulation_says(renderer):
    clip = render.rollout_clip(EXPERT, seed=0, duration=4.0, fps=10.0)  # the expert drops ball 1 at 1.5 s
    assert clip.duration < 2.0 and clip.time[-1] == pytest.approx(clip.duration + 1.0, abs=0.1)
    dropped = int(np.argmin(clip.balls[-1, :, 2]))
    assert clip.balls[-1, dropped, 2] == pytest.approx(BALL_RADIUS, abs=0.003)  # the simulation: on the floor
    test = (is_red, is_blue)[dropped]
    model = load_model()
    data = mujoco.MjData(model)
    geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, BALL_NAMES[dropped])
    outcomes = set()
    for camera in render.CAMERAS:
        pinhole = Pinhole.of(render.CAMERAS[camera], renderer.model.vis.global_.fovy)
        for f in np.flatnonzero(clip.time > clip.duration + 0.3):  # falling or on the floor
            image = renderer.render([(clip, f)], camera)
            data.qpos[:] = scene_qpos(model, clip.arm_q[f : f + 1], clip.balls[f : f + 1])[0]
            mujoco.mj_kinematics(model, data)
            uv, depth = pinhole.project(clip.balls[f, dropped])
            radius = pinhole.focal * BALL_RADIUS / depth  # px
            if inside(uv, radius + 1) and seen(model, data, pinhole, uv, geom):
                assert colour_at(image, uv, test), (camera, f)
                outcomes.add("in view")
            elif not inside(uv, -radius - 1):
                assert not any(test(p) for p in image.reshape(-1, 3)), (camera, f)
                outcomes.add("out of frame")
    assert outcomes == {"in view", "out of frame"}  # the wide camera sees it on the floor, the arm camera not
    assert "(dropped)" in clip.overlay(len(clip) - 1)[1]


# --------------------------------------------------------------------------------------------------
# Determinism and the overlay's figures
# --------------------------------------------------------------------------------------------------


def test_frames_are_deterministic_for_a_seed(juggling):
    again = render.rollout_clip(LEARNED, seed=0, duration=3.0, fps=5.0)
    other = render.rollout_clip(LEARNED, seed=1, duration=3.0, fps=5.0)
    frames = []
    for clip in (juggling, again, other):
        with render.Renderer(W, H) as r:
            frames.append(np.array([r.render([(clip, f)], "arm") for f in range(0, len(clip), 3)]))
    assert np.array_equal(frames[0], frames[1])
    assert not np.array_equal(frames[0], frames[2])


@settings(max_examples=8)
@given(seed=st.integers(0, 10_000), learned=st.booleans())
def test_the_overlay_counts_the_simulations_catches(seed, learned):
    policy = LEARNED if learned else EXPERT
    result = sim.rollouts(policy, 1, seed=seed, max_duration=4.0, record=True, chunk_duration=4.0)
    clip = render.clip_from_result(result, 0, fps=30.0)
    assert np.all(np.diff(clip.catches) >= 0)
    assert clip.juggling[-1] == pytest.approx(min(clip.time[-1], result.durations[0]))
    if result.durations[0] < 4.0:  # dropped: the clip runs past the drop, every catch is on screen
        assert clip.catches[-1] == result.catches[0]
    else:  # juggled to the cap: the last frame is at most 1/30 s before it
        assert result.catches[0] - 1 <= clip.catches[-1] <= result.catches[0]


def test_clip_from_result_needs_a_recording_and_a_valid_rollout():
    result = sim.rollouts(EXPERT, 1, seed=0, max_duration=0.2)
    with pytest.raises(render.RenderInputError, match="record=True"):
        render.clip_from_result(result)
    recorded = sim.rollouts(EXPERT, 2, seed=0, max_duration=0.2, record=True)
    with pytest.raises(render.RenderInputError, match=r"rollout must be an integer >= 0 and <= 1, got 2"):
        render.clip_from_result(recorded, 2)
    with pytest.raises(render.RenderInputError, match="fps"):
        render.clip_from_result(recorded, 0, fps=0.0)


def test_a_logged_rollout_shows_the_logged_pose_and_observations():
    """A session-style log (joint angles every step, balls every 5th step, a gap) of a simulated rollout."""
    result = sim.rollouts(EXPERT, 1, seed=3, max_duration=4.0, record=True, chunk_duration=4.0)
    rec = result.recording
    t = rec.time
    position = np.array(rec.balls[0, ::5])
    ball_t = t[::5]
    gap = (ball_t > 0.5) & (ball_t < 0.7)
    position[gap, 1] = np.nan  # ball 2 unseen for 0.2 s
    data = {
        "t": t,
        "q": rec.arm_q[0],
        "ball_t": ball_t,
        "ball_position": position,
        "meta": {"reward": float(result.durations[0]), "tracked_reward": None},
    }
    logged = render.clip_from_log(data, fps=20.0, label="log")
    simulated = render.clip_from_result(result, 0, fps=20.0, after_drop=10.0)
    n = len(logged)
    assert n == len(t[::25])  # every frame (one per 25 steps of 2 ms) from t = 0 to the end of the log
    assert np.array_equal(logged.arm_q, simulated.arm_q[:n])
    unseen = (logged.time > 0.5) & (logged.time < 0.7)
    assert np.all(np.isnan(logged.balls[unseen, 1])) and np.all(np.isfinite(logged.balls[~unseen]))
    assert np.allclose(logged.balls[~unseen], simulated.balls[:n][~unseen], atol=0.05)
    assert logged.catches[-1] == result.catches[0]
    assert logged.juggling[-1] == pytest.approx(result.durations[0])
    with pytest.raises(render.RenderInputError, match="ball_t"):
        render.clip_from_log({"t": t, "q": rec.arm_q[0]})


# --------------------------------------------------------------------------------------------------
# Video files
# --------------------------------------------------------------------------------------------------


def read_video(path: Path):
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    frames = [np.frombuffer(f, dtype=np.uint8).reshape(meta["size"][1], meta["size"][0], 3) for f in reader]
    return meta, frames


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_videos_hold_the_rendered_frames(tmp_path, renderer, juggling, suffix):
    frames = list(render.render_frames(renderer, [juggling]))
    video = render.write_video(frames, tmp_path / f"clip{suffix}", fps=5.0)
    meta, decoded = read_video(video.path)
    assert (video.frames, video.width, video.height) == (len(juggling), W, H)
    assert len(decoded) == len(frames) and tuple(meta["size"]) == (W, H)
    error = np.mean(
        [np.abs(d.astype(int) - f.astype(int)).mean() for d, f in zip(decoded, frames, strict=True)]
    )
    assert error < 6.0  # lossy (H.264) or a 256-colour palette (GIF), but the same pictures
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"clip{suffix}"]  # no temporary file left


def test_a_failed_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "clip.mp4"
    target.write_bytes(b"old")
    frames = [np.zeros((32, 32, 3), np.uint8), np.zeros((16, 32, 3), np.uint8)]
    with pytest.raises(render.RenderInputError, match=r"frame 1 has shape \(16, 32, 3\)"):
        render.write_video(frames, target, fps=10.0)
    assert target.read_bytes() == b"old" and sorted(tmp_path.iterdir()) == [target]
    with pytest.raises(
        render.RenderInputError, match=r"suffix of .*clip.avi must be one of \['.mp4', '.gif'\]"
    ):
        render.write_video(frames, tmp_path / "clip.avi", fps=10.0)
    with pytest.raises(render.RenderInputError, match="no frames"):
        render.write_video([], target, fps=10.0)


def test_bad_sizes_and_cameras_are_refused_by_name():
    with pytest.raises(render.RenderInputError, match="width must be even"):
        render.Renderer(33, 24)
    with pytest.raises(render.RenderInputError, match=r"height must be an integer >= 16 and <= 3840, got 8"):
        render.Renderer(32, 8)
    with pytest.raises(
        render.RenderInputError, match=r"camera must be one of \['arm', 'wide', 'side'\], got 'top'"
    ):
        render.render_policy(EXPERT, "x.mp4", camera="top")
    with pytest.raises(render.RenderInputError, match="duration must be a multiple of the 0.002 s"):
        render.rollout_clip(EXPERT, duration=0.001)


# --------------------------------------------------------------------------------------------------
# Learning runs, the command line, the tuning panel
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "learn"
    learn(
        LearnConfig(policy=str(EXPERT_FILE), episodes=2, rollouts=4, max_duration=0.5, seed=0),
        out,
        figures=False,
    )
    return out


def test_the_learning_video_shows_each_episodes_mean_policy(run_folder, tmp_path):
    from jugglelib.asktell import EREPS

    means = render.episode_means(run_folder, [1, 2])
    returns, _ = RunFolder(run_folder).load_episodes(2)
    t = np.linspace(0.0, 2.0, 50)
    assert np.array_equal(means[0].policy.reference(t)[0], EXPERT.from_vector(EXPERT.mean).reference(t)[0])
    learner = EREPS.load(RunFolder(run_folder).learner_file(0))
    assert np.array_equal(means[1].policy.reference(t)[0], EXPERT.from_vector(learner.mean).reference(t)[0])
    assert [m.mean_return for m in means] == pytest.approx(returns.mean(axis=1))
    grid = render.render_learning(
        run_folder, tmp_path / "grid.gif", episodes=[1, 2], width=64, height=48, fps=10
    )
    sequence = render.render_learning(
        run_folder, tmp_path / "seq.mp4", episodes=[1, 2], width=64, height=48, fps=10, layout="sequence"
    )
    lengths = [len(c) for c in grid.clips]
    assert grid.frames == max(lengths) and sequence.frames == sum(lengths)
    assert grid.clips[1].label == f"episode 2: mean return {returns[1].mean():.2f} s"
    with pytest.raises(render.RenderInputError, match=r"episode must be an integer >= 1 and <= 2, got 3"):
        render.episode_means(run_folder, [1, 3])


def test_the_render_command_makes_videos_of_policies_and_runs(run_folder, tmp_path, capsys):
    out = tmp_path / "expert.mp4"
    options = ["--duration", "0.5", "--size", "64x48", "--fps", "10", "--no-progress"]
    assert main(["render", str(EXPERT_FILE), "--out", str(out), *options]) == 0
    assert f"wrote {out}: 5 frames, 0.50 s at 10 fps, 64x48, camera arm" in capsys.readouterr().out
    assert (
        main(["render", str(run_folder), "--out", str(tmp_path / "run.gif"), "--episodes", "2", *options])
        == 0
    )
    assert "episode 2: mean return" in capsys.readouterr().out
    assert main(["render", str(EXPERT_FILE), "--out", str(tmp_path / "x.mov"), *options]) == 2
    assert "suffix" in capsys.readouterr().err
    assert main(["render", str(EXPERT_FILE), "--out", str(out), "--episodes", "2", *options]) == 2
    assert "--episodes and --layout are for a learning run folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["render", str(EXPERT_FILE), "--out", str(out), "--size", "64"])
    assert "expected WIDTHxHEIGHT" in capsys.readouterr().err


def test_the_tuning_panel_exports_the_rollout_it_shows(tmp_path):
    from jugglelib import tuning, viz

    panel = tuning.TuningPanel(
        EXPERT, scene=viz.Scene(load_model(), server=None), n_rollouts=2, max_duration=1.0
    )
    assert panel.export(tmp_path / "none.mp4") is None and "press Simulate first" in panel.messages["sim"]
    panel.simulate()
    panel.replay.value = 1
    path = panel.export(tmp_path / "rollout.gif", width=64, height=48, fps=10.0)
    assert path == tmp_path / "rollout.gif" and path.stat().st_size > 0
    assert f"video of rollout 1: {path}" in panel.messages["sim"]
    _, frames = read_video(path)
    assert len(frames) == len(render.clip_from_result(panel.last_result, 1, fps=10.0))


# --------------------------------------------------------------------------------------------------
# OpenGL: chosen by itself, overridable, a clear message without it
# --------------------------------------------------------------------------------------------------


def test_the_backend_is_chosen_by_itself_and_overridden_by_mujoco_gl(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.setattr(render.gl, "_egl_devices", lambda: 1)
    monkeypatch.setattr(render.gl, "_has_osmesa", lambda: True)
    assert render.gl_backend() == "egl"
    monkeypatch.setattr(render.gl, "_egl_devices", lambda: 0)
    assert render.gl_backend() == "osmesa"
    monkeypatch.setenv("MUJOCO_GL", "GLFW")
    assert render.gl_backend() == "glfw"
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.setattr(render.gl, "_has_osmesa", lambda: False)
    with pytest.raises(
        render.GLUnavailableError, match=r"apt-get install libegl1 .*apt-get install libosmesa6"
    ):
        render.gl_backend()


def _run(code: str, **env) -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")} | env
    return subprocess.run(
        [sys.executable, "-c", code],
        env=environment,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


FRAME = (
    "import mujoco, numpy as np\n"
    "from jugglelib import render\n"
    "from jugglelib.policy import JugglingPolicy\n"
    "clip = render.rollout_clip(JugglingPolicy.load({policy!r}), seed=0, duration=0.2, fps=10)\n"
    "with render.Renderer(64, 48) as r:\n"
    "    frame = r.render([(clip, 1)])\n"
    "print(render.gl_backend(), frame.shape, int(frame.sum()))\n"
)


def test_rendering_works_without_mujoco_gl_even_after_mujoco_was_imported():
    done = _run(FRAME.format(policy=str(EXPERT_FILE)))
    assert done.returncode == 0, done.stderr
    backend, shape = done.stdout.split()[0], done.stdout.split(maxsplit=1)[1]
    assert backend in ("egl", "osmesa") and shape.startswith("(48, 64, 3)")


@pytest.mark.skipif(not render.gl._has_osmesa(), reason="libOSMesa is not installed")
def test_mujoco_gl_osmesa_is_honoured():
    done = _run(FRAME.format(policy=str(EXPERT_FILE)), MUJOCO_GL="osmesa")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("osmesa (48, 64, 3)")


def test_without_a_working_context_the_command_names_what_to_install(tmp_path):
    # EGL asked for, but PyOpenGL pinned to another platform: mujoco.egl cannot load, as without libEGL
    done = subprocess.run(
        [sys.executable, "-m", "jugglelib", "render", str(EXPERT_FILE), "--out", str(tmp_path / "x.mp4")],
        env={k: v for k, v in os.environ.items()} | {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "osmesa"},
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 1
    assert "cannot make an offscreen OpenGL context with egl" in done.stderr
    assert "apt-get install libegl1" in done.stderr and "libosmesa6" in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "x.mp4").exists()
