"""The MuJoCo model of the juggling setup: loading it and reading its layout.

The model files ship inside the package (``jugglelib/assets/wam4/``: ``wam4.xml`` the arm with its funnel,
``scene.xml`` the arm, two balls, floor and launcher); README.md there derives every figure.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from jugglelib.wam import JOINT_NAMES, N_JOINTS

MODEL_DIR = Path(str(resources.files("jugglelib") / "assets" / "wam4"))
SCENE_PATH = MODEL_DIR / "scene.xml"
ROBOT_PATH = MODEL_DIR / "wam4.xml"
BALL_NAMES = ("ball_1", "ball_2")
SEAT_SITE = "ball_seat"
HOME_KEY = "home"


def load_model(path: str | Path = SCENE_PATH) -> mujoco.MjModel:
    """A freshly compiled ``mujoco.MjModel`` of the juggling scene (or of another model file of this folder)."""
    return mujoco.MjModel.from_xml_path(str(path))


@dataclass(frozen=True)
class Layout:
    """Where the scene keeps what jugglelib.sim reads and writes (indices into MjData arrays)."""

    arm_qpos: np.ndarray  # (4,) qpos addresses of the arm joints, JOINT_NAMES order
    arm_dof: np.ndarray  # (4,) dof addresses of the arm joints
    ball_qpos: np.ndarray  # (2,) qpos address of each ball's free joint (position, then quaternion)
    funnel_body: int  # body id of the funnel (its frame: origin at the apex, +z the axis)
    seat_site: int  # site id of the ball seat
    sensor_arm: slice  # sensordata: arm joint angles (4)
    sensor_balls: slice  # sensordata: ball 1 then ball 2 centre (6)
    sensor_seat: slice  # sensordata: ball seat position (3)
    actuators: np.ndarray  # (4,) actuator ids, JOINT_NAMES order


def layout(model: mujoco.MjModel) -> Layout:
    """The :class:`Layout` of a scene model; raises ValueError naming anything the scene lacks."""

    def ident(kind: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(model, kind, name)
        if i < 0:
            raise ValueError(f"model has no {kind.name[6:].lower()} named {name!r}")
        return i

    joints = [ident(mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINT_NAMES]
    balls = [ident(mujoco.mjtObj.mjOBJ_JOINT, n) for n in BALL_NAMES]

    def sensor(name: str, size: int) -> slice:
        s = ident(mujoco.mjtObj.mjOBJ_SENSOR, name)
        if model.sensor_dim[s] != size:
            raise ValueError(f"sensor {name!r} must have dimension {size}, has {model.sensor_dim[s]}")
        return slice(int(model.sensor_adr[s]), int(model.sensor_adr[s]) + size)

    arm = [sensor(n, 1) for n in JOINT_NAMES]
    ball = [sensor(n, 3) for n in BALL_NAMES]
    if [s.start for s in arm] != list(range(arm[0].start, arm[0].start + N_JOINTS)) or ball[1].start != ball[
        0
    ].stop:
        raise ValueError("the arm joint sensors and the ball sensors must be consecutive, in order")
    return Layout(
        arm_qpos=np.array([model.jnt_qposadr[j] for j in joints]),
        arm_dof=np.array([model.jnt_dofadr[j] for j in joints]),
        ball_qpos=np.array([model.jnt_qposadr[j] for j in balls]),
        funnel_body=ident(mujoco.mjtObj.mjOBJ_BODY, "funnel"),
        seat_site=ident(mujoco.mjtObj.mjOBJ_SITE, SEAT_SITE),
        sensor_arm=slice(arm[0].start, arm[-1].stop),
        sensor_balls=slice(ball[0].start, ball[1].stop),
        sensor_seat=sensor(SEAT_SITE, 3),
        actuators=np.array([ident(mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in JOINT_NAMES]),
    )


def ball_seat_frame(
    model: mujoco.MjModel, q, data: mujoco.MjData | None = None, *, lay: Layout | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """World position (m) of the ball seat and rotation (3, 3) of the funnel frame at arm pose ``q`` (rad).

    Forward kinematics only (the rest of ``data``'s state is left as it was, except the arm's qpos).
    ``lay``: the model's :func:`layout`, if already at hand.
    """
    data = mujoco.MjData(model) if data is None else data
    lay = layout(model) if lay is None else lay
    data.qpos[lay.arm_qpos] = q
    mujoco.mj_kinematics(model, data)
    return data.site_xpos[lay.seat_site].copy(), data.xmat[lay.funnel_body].reshape(3, 3).copy()


def scene_qpos(model: mujoco.MjModel, arm_q, balls, *, lay: Layout | None = None) -> np.ndarray:
    """Full scene qpos (T, nq) from arm angles ``arm_q`` (T, 4) rad and ball centres ``balls`` (T, 2, 3) m.

    The balls are upright (quaternion 1, 0, 0, 0): a recording keeps their centres only, and they are
    uniform spheres. Every other coordinate is at ``model.qpos0``. NaN inputs stay NaN. ``lay``: the
    model's :func:`layout`, if already at hand.
    """
    lay = layout(model) if lay is None else lay
    arm_q = np.asarray(arm_q, dtype=float)
    balls = np.asarray(balls, dtype=float)
    if arm_q.ndim != 2 or arm_q.shape[1] != N_JOINTS or balls.shape != (len(arm_q), 2, 3):
        raise ValueError(
            f"arm_q must have shape (T, {N_JOINTS}) and balls (T, 2, 3), got {arm_q.shape} and {balls.shape}"
        )
    qpos = np.tile(model.qpos0, (len(arm_q), 1))
    qpos[:, lay.arm_qpos] = arm_q
    for b, adr in enumerate(lay.ball_qpos):
        qpos[:, adr : adr + 3] = balls[:, b]
        qpos[:, adr + 3 : adr + 7] = (1.0, 0.0, 0.0, 0.0)
    return qpos


def release_point(model: mujoco.MjModel) -> np.ndarray:
    """Ball 2's nominal release point (m): its position in the scene's default pose (qpos0)."""
    lay = layout(model)
    adr = lay.ball_qpos[1]
    return model.qpos0[adr : adr + 3].copy()


@dataclass(frozen=True, eq=False)
class Controller:
    """The joint controller of a rollout, the one PD law of jugglelib: ctrl_k = Kp q_ref(s_k) + Kd qd_ref(s_k)
    with s_k = max(t_k - delay, 0) (:meth:`controls`, :meth:`reference_time`).

    With the actuators' bias -Kp q - Kd qd (and gain 1) MuJoCo then applies Kp (q_ref - q) + Kd (qd_ref - qd)
    before the gravity compensation is added and the sum saturated at the torque limits. The gains are
    the compiled model's (:func:`controller_of`), so an edit of the actuators' gains
    (:class:`jugglelib.sim.variant.PDGains`) changes feedback and feed-forward alike.
    """

    kp: np.ndarray  # (4,) N m / rad, JOINT_NAMES order
    kd: np.ndarray  # (4,) N m s / rad
    delay: float = 0.0  # s, how late the reference reaches the controller

    def controls(self, q_ref, qd_ref) -> np.ndarray:
        """Actuator controls (N m), same shape as ``q_ref`` (..., 4) rad and ``qd_ref`` (..., 4) rad/s."""
        return self.kp * np.asarray(q_ref, dtype=float) + self.kd * np.asarray(qd_ref, dtype=float)

    def reference_time(self, t) -> np.ndarray:
        """The reference's time s = max(t - delay, 0) (s) the controller sees at time ``t`` (s)."""
        return np.maximum(np.asarray(t, dtype=float) - self.delay, 0.0)


def controller_of(model: mujoco.MjModel) -> Controller:
    """The PD of a compiled model: Kp, Kd read from its arm actuators' bias (-Kp q - Kd qd), no delay.

    Raises ValueError when an arm actuator's gain is not 1 (the controls would not be N m).
    """
    actuators = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name) for name in JOINT_NAMES]
    if min(actuators) < 0:
        raise ValueError(f"the model lacks an actuator of the joints {JOINT_NAMES}")
    if not np.all(model.actuator_gainprm[actuators, 0] == 1.0):
        raise ValueError("the arm's actuators must keep gain 1 (ctrl in N m)")
    kp, kd = -model.actuator_biasprm[actuators, 1], -model.actuator_biasprm[actuators, 2]
    for array in (kp, kd):
        array.setflags(write=False)
    return Controller(kp=kp, kd=kd)


@functools.cache
def nominal_controller() -> Controller:
    """The PD of the nominal scene (:func:`controller_of` of :func:`load_model`): Kp = (200, 300, 100,
    100) N m/rad, Kd = (7, 15, 5, 2.5) N m s/rad, the lab's gains [ploeger2022] (``assets/wam4/README.md``)."""
    return controller_of(load_model())


def controls(q_ref, qd_ref, controller: Controller | None = None) -> np.ndarray:
    """Actuator controls of the native PD, ctrl = Kp q_ref + Kd qd_ref (N m): :meth:`Controller.controls`
    of ``controller`` (default: :func:`nominal_controller`)."""
    return (nominal_controller() if controller is None else controller).controls(q_ref, qd_ref)
