"""The MuJoCo twin behind the robot protocol (``python -m jugglelib serve --sim``).

It steps the scene of :mod:`jugglelib.sim` (arm, funnel, two balls) every control step dt = 2 ms with the
sim's own control convention: ctrl = Kp q_ref + Kd qd_ref (:func:`jugglelib.sim.model.controls`), so
MuJoCo applies tau = clip(Kp (q_ref - q) + Kd (qd_ref - qd) + g(q)) natively. By default it is paced to
the wall clock (``speed = 1``: one simulated second per second, holding the arm between jobs, like the
robot); ``speed = inf`` runs as fast as it can and freezes time between jobs (tests, benchmarks).

A juggling rollout starts like the real one after an operator reset: the twin places ball 1 on the ball
seat and ball 2 at the launcher (:func:`jugglelib.sim.rollout.initial_qpos`) with the environment noise
of :mod:`jugglelib.sim.noise` (launcher release position and time, seating, torque noise). The arm follows
the server's reference exactly as sent, as a lab's controller would; the launcher's timing jitter delta
moves ball 2's release instead: held at the release point until t = delta, or already falling freely
since -delta (the balls' ``release_time`` in the result; noise-free rollouts release at t = 0 and are
bit-identical to :func:`jugglelib.sim.rollouts`). The arm, which the server has checked to be within the
start tolerance, is put exactly at the start pose at rest and the simulation state is reset, so a rollout
is a function of its trajectory and of its noise, drawn from ``SeedSequence([seed, episode, index,
attempt, hash])``: re-running a key gives the same rollout, a repeated attempt a fresh draw. Ball
observations are the balls' centres every ``ball_every`` steps (all visible; the real tracker loses a
ball inside the funnel, which :mod:`jugglelib.tracking` deals with).
"""

from __future__ import annotations

import math
import threading
import time

import mujoco
import numpy as np

from jugglelib import validate
from jugglelib.robot.backend import (
    AbortSignal,
    JointState,
    Reference,
    RobotBackend,
    RobotFault,
    RunLog,
    tracking_abort_reason,
)
from jugglelib.robot.protocol import RolloutKey
from jugglelib.sim.model import HOME_KEY, layout, load_model
from jugglelib.sim.noise import NoiseModel, draw_starts, draw_torques
from jugglelib.sim.rollout import DEFAULT_NOISE, initial_qpos
from jugglelib.sim.variant import NOMINAL, ModelVariant, plant
from jugglelib.wam import N_JOINTS, wam4

_PACE_SLACK = 0.001  # s: sleep only when this far ahead of the wall clock


class SimBackend(RobotBackend):
    """The MuJoCo twin of the WAM (see the module docstring).

    ``speed``: simulated seconds per wall-clock second (``math.inf``: unpaced); ``seed``: root of the
    rollout noise; ``noise``: a :class:`jugglelib.sim.NoiseModel` or None (deterministic);
    ``initial_q``: the pose the arm holds at start (default: the scene's home keyframe, the juggling
    start pose); ``variant``: the :class:`jugglelib.sim.ModelVariant` simulated, all of it: the model's
    edits (masses, inertials, friction, contacts, the balls), its PD gains and control delay (the
    controller of :func:`jugglelib.sim.variant.plant`) and its release point; ``ball_every``: ball
    observations every this many control steps; ``ball_sink``: an
    object told the balls as they move during rollouts (``start(balls)``, ``sample(t, balls)``, ``end()``;
    :class:`jugglelib.tracking.live.LiveTwin` streams them as NatNet frames).
    """

    kind = "sim"

    def __init__(
        self,
        *,
        speed: float = 1.0,
        seed: int = 0,
        noise: NoiseModel | None = DEFAULT_NOISE,
        variant: ModelVariant = NOMINAL,
        initial_q=None,
        ball_every: int = 1,
        robot_id: str = "wam4-mujoco-twin",
        ball_sink=None,
    ):
        if not (validate.is_number(speed) and speed == math.inf):
            speed = validate.positive(speed, "speed (simulated s per wall s; inf for unpaced)")
        speed = float(speed)
        seed = validate.integer(seed, "seed", minimum=0)
        ball_every = validate.integer(ball_every, "ball_every (control steps)", minimum=1)
        if noise is not None and not isinstance(noise, NoiseModel):
            raise TypeError(f"noise must be a jugglelib.sim.NoiseModel or None, got {type(noise).__name__}")
        self.speed = speed
        self.steps_when_idle = math.isfinite(speed)
        self.robot_id = robot_id
        self._seed = int(seed)
        self._noise = noise
        self._ball_every = ball_every
        self._ball_sink = ball_sink
        self._spec = wam4()
        self.control_dt = self._spec.control_dt
        if not isinstance(variant, ModelVariant):
            raise TypeError(f"variant must be a jugglelib.sim.ModelVariant, got {type(variant).__name__}")
        self.variant = variant
        setup = plant(variant)  # its controller (gains, delay) and its compiled model
        self._controller = setup.controller
        # plant() caches its model and jugglelib.sim steps it too: shared, which is safe since stepping only
        # reads an MjModel (each stepper has its own MjData); the nominal twin keeps its own, as before
        self._model = load_model() if variant == NOMINAL else setup.model
        if self._model.opt.timestep != self.control_dt:
            raise RuntimeError(
                f"model timestep {self._model.opt.timestep} s differs from control_dt {self.control_dt} s"
            )
        self._data = mujoco.MjData(self._model)
        self._layout = layout(self._model)
        ball2 = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_JOINT, "ball_2")
        self._ball2_qpos = int(self._model.jnt_qposadr[ball2])
        self._ball2_dof = int(self._model.jnt_dofadr[ball2])
        self._lock = threading.Lock()
        self._clock = 0.0  # s, robot time: advances with every simulated step
        self._fault: str | None = None
        self._warnings = np.zeros(len(self._data.warning), dtype=np.int64)
        key = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_KEY, HOME_KEY)
        mujoco.mj_resetDataKeyframe(self._model, self._data, key)
        if initial_q is not None:
            q = validate.float_array(initial_q, "initial_q (rad)", shape=(N_JOINTS,))
            self._data.qpos[self._layout.arm_qpos] = q
        mujoco.mj_forward(self._model, self._data)
        self._hold_q = self._arm_q().copy()
        self._hold_requested = False  # a hold came during the run in progress
        self._running = False
        self._snapshot = JointState(0.0, self._arm_q().copy(), self._arm_qd().copy())

    # ---- state --------------------------------------------------------------------------------------

    def _arm_q(self) -> np.ndarray:
        return self._data.qpos[self._layout.arm_qpos]

    def _arm_qd(self) -> np.ndarray:
        return self._data.qvel[self._layout.arm_dof]

    def _publish(self) -> None:
        snapshot = JointState(self._clock, self._arm_q().copy(), self._arm_qd().copy())
        with self._lock:
            self._snapshot = snapshot

    def state(self) -> JointState:
        with self._lock:
            return self._snapshot

    @property
    def fault(self) -> str | None:
        return self._fault

    def hold(self) -> None:
        """Hold where the arm is: at once between runs; during a run, the run aborts at its next step. A
        run never clears a hold it has not seen (a hold before it starts applies to the idle arm)."""
        with self._lock:
            if self._running:
                self._hold_requested = True
            else:
                self._hold_q = self._snapshot.q.copy()

    # ---- stepping -----------------------------------------------------------------------------------

    def _step(self, ctrl: np.ndarray) -> None:
        self._data.ctrl[self._layout.actuators] = ctrl
        mujoco.mj_step(self._model, self._data)
        self._clock += self.control_dt

    def _check_warnings(self) -> None:
        counts = np.array([w.number for w in self._data.warning], dtype=np.int64)
        new = np.flatnonzero(counts > self._warnings)
        self._warnings = counts
        if new.size and self._fault is None:
            self._fault = (
                f"MuJoCo warning {mujoco.mjtWarning(int(new[0])).name}: the simulation became unstable"
            )
            raise RobotFault(self._fault)

    def _hold_target(self) -> np.ndarray:
        with self._lock:
            return self._hold_q

    def idle(self, seconds: float) -> None:
        """Paced: hold the arm for ``seconds`` of wall time (simulated in real time). Unpaced: time stands still."""
        if not self.steps_when_idle or self._fault is not None:
            time.sleep(seconds)
            return
        steps = max(1, int(round(seconds * self.speed / self.control_dt)))
        wall0 = time.monotonic()
        for k in range(steps):
            self._step(self._controller.controls(self._hold_target(), np.zeros(N_JOINTS)))
            self._publish()
            self._pace(wall0, k + 1)
        try:
            self._check_warnings()
        except RobotFault:
            pass  # latched in self._fault; the server reports it

    def _pace(self, wall0: float, steps_done: int) -> None:
        if not self.steps_when_idle:
            return
        ahead = wall0 + steps_done * self.control_dt / self.speed - time.monotonic()
        if ahead > _PACE_SLACK:
            time.sleep(ahead)

    # ---- runs ---------------------------------------------------------------------------------------

    def _rollout_noise(self, key: RolloutKey, hold: float):
        sequence = np.random.SeedSequence(
            [self._seed, key.episode, key.index, key.attempt, int(key.trajectory_hash[:16], 16)]
        )
        rng = np.random.default_rng(sequence)
        episode = draw_starts(self._noise, [rng], [hold])
        return episode, rng

    def _balls_now(self, balls) -> np.ndarray:
        """(2, 3) m, the balls' centres now."""
        return np.array([self._data.qpos[balls[0] : balls[0] + 3], self._data.qpos[balls[1] : balls[1] + 3]])

    def _start_rollout(self, reference: Reference, key: RolloutKey) -> tuple[int, float, np.ndarray | None]:
        """Reset to the start of a rollout. Returns how many steps ball 2 is still held at the launcher,
        its release time (s, run clock) and the torque noise (n, 4) or None."""
        # the hold before the stroke bounds the release-time jitter, as in jugglelib.sim
        moving = np.flatnonzero(np.any(np.abs(reference.qd) > 0.0, axis=1))
        hold = float(moving[0] * reference.dt) if moving.size else 0.0
        episode, rng = self._rollout_noise(key, hold)
        mujoco.mj_resetData(self._model, self._data)
        self._warnings[:] = 0
        self._data.qpos[:] = initial_qpos(reference.q[:1], episode, self.variant)[0]
        self._data.qvel[:] = 0.0
        delay = float(episode.release_delay[0])
        held = 0
        if delay > 0:  # the launcher lets go late: ball 2 waits at the release point
            held = int(round(delay / self.control_dt))
        elif delay < 0:  # it let go early: ball 2 is already falling freely at t = 0
            gravity = float(self._model.opt.gravity[2])
            self._data.qpos[self._ball2_qpos + 2] += 0.5 * gravity * delay**2
            self._data.qvel[self._ball2_dof + 2] = -gravity * delay
        mujoco.mj_forward(self._model, self._data)
        torques = draw_torques(self._noise, [rng], reference.n)
        release_time = held * self.control_dt if delay >= 0 else delay
        return held, release_time, None if torques is None else torques[0]

    def run(
        self,
        reference: Reference,
        *,
        abort: AbortSignal,
        tracking_limit: float,
        rollout: RolloutKey | None = None,
    ) -> RunLog:
        with self._lock:
            self._running = True  # from now on a hold aborts this run
        try:
            return self._run(reference, abort, tracking_limit, rollout)
        finally:
            with self._lock:
                self._running = self._hold_requested = False

    def _run(
        self, reference: Reference, abort: AbortSignal, tracking_limit: float, rollout: RolloutKey | None
    ) -> RunLog:
        if self._fault is not None:
            raise RobotFault(self._fault)
        held, release_time, torques = 0, None, None
        if rollout is not None:
            held, release_time, torques = self._start_rollout(reference, rollout)
        q_ref, qd_ref = reference.q, reference.qd
        ball2, release = self._ball2_qpos, self._data.qpos[self._ball2_qpos : self._ball2_qpos + 3].copy()
        if self._controller.delay > 0:  # the reference reaches the controller late, as in jugglelib.sim
            ctrl = self._controller.controls(
                *reference.function(self._controller.reference_time(reference.time))
            )
        else:
            ctrl = self._controller.controls(q_ref, qd_ref)
        if torques is not None:
            ctrl = ctrl + torques
        n = reference.n
        q_log = np.empty((n, N_JOINTS))
        qd_log = np.empty((n, N_JOINTS))
        balls = self._layout.ball_qpos
        ball_steps = np.arange(0, n, self._ball_every) if rollout is not None else np.arange(0)
        ball_log = np.empty((len(ball_steps), 2, 3))
        aborted = None
        sink = self._ball_sink if rollout is not None else None
        if sink is not None:
            sink.start(self._balls_now(balls))
        wall0 = time.monotonic()
        done = 0
        for k in range(n):
            if (
                held and k <= held
            ):  # ball 2 still in the launcher: at rest at the release point until t = held dt
                self._data.qpos[ball2 : ball2 + 3] = release
                self._data.qvel[self._ball2_dof : self._ball2_dof + 6] = 0.0
            q, qd = self._arm_q(), self._arm_qd()
            q_log[k], qd_log[k] = q, qd
            if rollout is not None and k % self._ball_every == 0:
                row = k // self._ball_every
                ball_log[row, 0] = self._data.qpos[balls[0] : balls[0] + 3]
                ball_log[row, 1] = self._data.qpos[balls[1] : balls[1] + 3]
            if sink is not None:
                sink.sample(k * reference.dt, self._balls_now(balls))
            done = k + 1
            error = q - q_ref[k]
            if np.max(np.abs(error)) > tracking_limit:
                aborted = tracking_abort_reason(error, k * reference.dt, tracking_limit)
                break
            if abort.is_set() or self._hold_requested:
                aborted = abort.reason or "hold requested"
                break
            self._step(ctrl[k])
            if k % 50 == 49:
                self._check_warnings()
            self._publish()
            self._pace(wall0, k + 1)
        if sink is not None:
            sink.end()
        self._check_warnings()
        with self._lock:
            self._hold_q = self._arm_q().copy() if aborted else q_ref[done - 1].copy()
        self._publish()
        t = np.arange(done) * reference.dt
        kept = ball_steps < done
        return RunLog(
            t=t,
            q=q_log[:done],
            qd=qd_log[:done],
            q_ref=np.array(q_ref[:done]),
            qd_ref=np.array(qd_ref[:done]),
            aborted=aborted,
            ball_t=t[ball_steps[kept]] if rollout is not None else None,
            ball_position=ball_log[kept] if rollout is not None else None,
            release_time=release_time,
        )
