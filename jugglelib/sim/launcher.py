"""Where the launcher drops ball 2: straight above the ball seat of the expert's funnel as ball 2 arrives.

The lab's demo releases ball 2 at (0.88, -0.1, 2.7) m for its own model ([ploeger2022], ``main.py``; keys:
docs/references.md), and the paper gives only the launcher's height [ploeger2020, Sec. 5.1]. A lab mounts its
launcher so that the ball falls into the funnel, so the scene calibrates the horizontal position of the
release against the expert initialisation (``data/policies/expert.json``), without noise:

    t*  solves  z_r - g t*^2 / 2 = z_seat(t*)              (1)  ball 2's free fall meets the seat height
    (x_r, y_r) = (x_seat(t*), y_seat(t*))                   (2)  the release lies straight above that seat

with z_r = 2.7 m the demo's release height (kept), g from the model, and the seat (m, world frame) from a
noise-free rollout of the expert in which ball 2 is a ghost (no contacts): the funnel's path as ball 2
arrives, before ball 2 has pushed it. Nothing in that rollout depends on where ball 2 is, so (2) is a
fixed point: recomputing it with the calibrated scene gives the same point.

At the demo's (0.88, -0.1) the expert's funnel met ball 2 about (8, 8) mm off centre while moving at
about 0.6 m/s; learned policies inherited the offset and dropped ball 2 in up to 7% of noisy rollouts
right after its first catch (assets/wam4/README.md, "Launcher calibration").

``python -m jugglelib launcher [POLICY]`` prints the point and the MJCF line of ``scene.xml``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import mujoco.rollout
import numpy as np

from jugglelib.policy import JugglingPolicy
from jugglelib.sim.model import controls, layout, load_model, release_point
from jugglelib.sim.noise import StartNoise
from jugglelib.sim.rollout import initial_qpos

EXPERT = Path(__file__).resolve().parents[2] / "data" / "policies" / "expert.json"  # the checkout's
LOOK_AHEAD = 1.0  # s of rollout searched for t*; ball 2 falls 1.6 m from 2.7 m in about 0.57 s


@dataclass(frozen=True)
class CatchPoint:
    """The solution of (1)-(2): time t* (s), the ball seat (m, world) at t*, and the release height z_r (m)."""

    time: float
    seat: np.ndarray
    height: float

    @property
    def release(self) -> np.ndarray:
        """The calibrated release point (m): (x_seat(t*), y_seat(t*), z_r)."""
        return np.array([self.seat[0], self.seat[1], self.height])


def release_height() -> float:
    """z_r (m): the height of ball 2's release in the scene (the lab demo's 2.7 m, [ploeger2022])."""
    return float(release_point(load_model())[2])


def seat_path(policy: JugglingPolicy, duration: float = LOOK_AHEAD) -> tuple[np.ndarray, np.ndarray]:
    """Times t_k = k dt (s) and the ball seat (T, 3) (m, world) of a noise-free rollout, ball 2 a ghost.

    The arm starts at rest at the policy's start pose with ball 1 seated, as in :mod:`jugglelib.sim`, and
    tracks ``policy.reference`` with the native PD; ball 2 has its contacts switched off.
    """
    model = load_model()
    ghost = model.geom("ball_2")
    ghost.contype[0], ghost.conaffinity[0] = 0, 0
    lay = layout(model)
    dt = model.opt.timestep
    time = np.arange(int(round(duration / dt))) * dt
    q_ref, qd_ref, _ = policy.reference(time)
    control = np.zeros((1, time.size, model.nu))
    control[0][:, lay.actuators] = controls(q_ref, qd_ref)
    data = mujoco.MjData(model)
    still = StartNoise(
        release_offset=np.zeros((1, 3)), release_delay=np.zeros(1), seat_offset=np.zeros((1, 2))
    )
    data.qpos[:] = initial_qpos(np.array([policy.start_position]), still)[0]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, state, spec)
    _, sensordata = mujoco.rollout.rollout(model, data, state[None], control)
    return time, sensordata[0][:, lay.sensor_seat]


def catch_point(policy: JugglingPolicy) -> CatchPoint:
    """Solve (1) for t* on the 2 ms grid of :func:`seat_path` (linear interpolation between steps)."""
    gravity = -float(load_model().opt.gravity[2])
    height = release_height()
    time, seat = seat_path(policy)
    gap = height - 0.5 * gravity * time**2 - seat[:, 2]  # ball 2's free fall above the seat
    below = np.flatnonzero(gap <= 0.0)
    if below.size == 0 or below[0] == 0:
        raise ValueError(
            f"ball 2 falling from z = {height} m never meets the ball seat within {LOOK_AHEAD} s"
        )
    k = int(below[0])
    w = gap[k - 1] / (gap[k - 1] - gap[k])  # in (0, 1]
    return CatchPoint(
        time=float(time[k - 1] + w * (time[k] - time[k - 1])),
        seat=(1.0 - w) * seat[k - 1] + w * seat[k],
        height=height,
    )
