"""Batched rollouts of juggling policies in MuJoCo: native, multi-threaded, stopped soon after a drop.

A rollout (the paper's episode) starts at ball 2's release with the arm resting at the policy's start pose
and ball 1 seated in the funnel. The policy's reference (q_ref, qd_ref) is sampled every control step
(t_k = k dt, dt = control_dt = the 2 ms physics step) and turned into actuator controls
ctrl_k = Kp q_ref(s_k) + Kd qd_ref(s_k) (+ torque noise) with s_k = max(t_k + delta - d, 0) (delta the
release-time noise, d the controller's delay, 0 s unless a model variant sets one; Kp, Kd the compiled
model's gains, :class:`jugglelib.sim.model.Controller`, the one PD law), so the whole controller
tau = clip(Kp (q_ref - q) + Kd (qd_ref - qd) + g(q)) runs inside MuJoCo's step: no Python per step.

Rollouts run on ``mujoco.batch.Batch`` (one state row per rollout, stepped by MuJoCo's thread pool) in
chunks of ``chunk_duration``; after each chunk the rollouts that dropped a ball are taken out, so a
failure costs at most one chunk. Chunking changes nothing: the batch keeps each rollout's full
integration state (warm start included) between calls, so results are bit-identical to one long call
and independent of the thread count.

Per rollout the result holds the juggling duration (the paper's episodic return, see
:mod:`jugglelib.reward`) and the number of catches before it ended; optionally the recorded arm angles,
ball and ball-seat positions at every control step (t_k, k = 0 .. up to the end of the chunk in which the
rollout stopped; NaN afterwards).

How rollouts run (noise model, model variant, cap, threads, recording, chunking) is one object,
:class:`RolloutOptions`, shared by :func:`rollouts`, :func:`rollouts_of_parameters`,
:func:`simulate_references` and :func:`simulate`; each takes ``options=`` and/or the same settings as
keywords (``rollouts(policy, 10, seed=0, max_duration=5.0)``).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import mujoco.batch
import numpy as np

from jugglelib import reward, validate
from jugglelib.policy import JugglingPolicy, PolicyError
from jugglelib.safety import UnsafeTrajectoryError, check
from jugglelib.sim import funnel
from jugglelib.sim.model import ball_seat_frame
from jugglelib.sim.noise import NoiseModel, StartNoise, draw_starts, draw_torques, generators
from jugglelib.sim.variant import NOMINAL, ModelVariant, plant
from jugglelib.validate import InputError, JugglelibError
from jugglelib.wam import JOINT_NAMES, N_JOINTS, wam4

DEFAULT_NOISE = NoiseModel()
DEFAULT_CHUNK_DURATION = 0.5  # s of simulated time between checks for dropped balls

#: a reference as a function: times t (T,) s -> (q_ref, qd_ref), each (T, 4) rad and rad/s (the robot side's
#: ``robot.backend.Reference`` is a reference sampled at the control steps)
ReferenceFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class RolloutInputError(InputError):
    """Bad input to a rollout entry point, found before any simulation started."""


class UnsafeRolloutError(UnsafeTrajectoryError):
    """The policy of one rollout fails the safety check; ``.index`` is the rollout, ``.report`` the check."""

    def __init__(self, index: int, report):
        super().__init__(report)
        self.index = index
        self.args = (f"rollout {index}: {self.args[0]}",)


class SimulationError(JugglelibError, RuntimeError):
    """MuJoCo raised a warning (an unstable or overfull simulation) in some rollouts."""


@dataclass(frozen=True)
class RolloutOptions:
    """How a batch of rollouts runs: the one definition of the settings every rollout function takes.

    ``noise``: a :class:`~jugglelib.sim.NoiseModel`, or None for deterministic rollouts (a ``seed`` is
    required with noise); ``variant``: the :class:`~jugglelib.sim.ModelVariant` simulated;
    ``max_duration`` (s): each episode's cap, a multiple of the 2 ms control step; ``nthread``: MuJoCo
    threads (None: one per core, at most one per rollout); ``record``: keep the arm, ball and seat
    trajectories; ``chunk_duration`` (s): simulated time between checks for dropped balls (results do
    not depend on it).
    """

    noise: NoiseModel | None = DEFAULT_NOISE
    variant: ModelVariant = NOMINAL
    max_duration: float = 10.0
    nthread: int | None = None
    record: bool = False
    chunk_duration: float = DEFAULT_CHUNK_DURATION

    def __post_init__(self) -> None:
        if self.noise is not None and not isinstance(self.noise, NoiseModel):
            raise RolloutInputError(
                f"noise must be a jugglelib.sim.NoiseModel or None, got {type(self.noise).__name__}"
            )
        if not isinstance(self.variant, ModelVariant):
            raise RolloutInputError(
                f"variant must be a jugglelib.sim.ModelVariant, got {type(self.variant).__name__}"
            )
        dt = wam4().control_dt
        _steps(self.max_duration, dt)
        _steps(self.chunk_duration, dt, name="chunk_duration")
        if self.nthread is not None:
            validate.integer(self.nthread, "nthread", minimum=1, error=RolloutInputError)

    @classmethod
    def of(cls, options: RolloutOptions | None, settings: dict[str, Any]) -> RolloutOptions:
        """``options`` (default: the defaults) with the keyword ``settings`` applied on top."""
        names = [field.name for field in dataclasses.fields(cls)]
        validate.fields(settings, "rollout options", names, error=RolloutInputError)
        if options is None:
            return cls(**settings)
        if not isinstance(options, cls):
            raise RolloutInputError(f"options must be a RolloutOptions, got {type(options).__name__}")
        return dataclasses.replace(options, **settings)


@dataclass(frozen=True)
class Recording:
    """Recorded trajectories at the control steps t_k = k dt; NaN after a rollout was stopped."""

    time: np.ndarray  # (T,) s
    arm_q: np.ndarray  # (N, T, 4) rad, joint angles in JOINT_NAMES order
    balls: np.ndarray  # (N, T, 2, 3) m, centres of ball 1 and ball 2 (world frame)
    seat: np.ndarray  # (N, T, 3) m, the ball seat (world frame)


@dataclass(frozen=True)
class RolloutResult:
    """Outcome of a batch of rollouts (arrays are read-only)."""

    durations: np.ndarray  # (N,) s, juggling duration (episodic return), capped at max_duration
    catches: np.ndarray  # (N,) int, catches before the episode ended
    nstep: np.ndarray  # (N,) int, physics steps simulated (a stopped rollout runs to the end of its chunk)
    dt: float  # s, control and physics step
    max_duration: float  # s, the cap
    noise: StartNoise  # the start-of-rollout noise each rollout got
    recording: Recording | None = None  # with record=True

    def __len__(self) -> int:
        return len(self.durations)

    @property
    def success(self) -> np.ndarray:
        """(N,) bool: the rollout juggled for the whole max_duration."""
        return self.durations >= self.max_duration


def initial_qpos(starts: np.ndarray, episode: StartNoise, variant: ModelVariant = NOMINAL) -> np.ndarray:
    """Initial qpos (N, nq): arm at rest at each start pose, ball 1 seated (with offset), ball 2 at release."""
    setup = plant(variant)
    model, lay, release = setup.model, setup.layout, setup.release
    data = mujoco.MjData(model)
    qpos = np.tile(model.qpos0, (len(starts), 1))
    lift = funnel.seat_lift(episode.seat_offset, radius=setup.ball_radius)
    for i, q in enumerate(starts):
        _, rotation = ball_seat_frame(model, q, data, lay=lay)
        origin = data.xpos[lay.funnel_body]  # funnel base frame
        local = np.array([episode.seat_offset[i, 0], episode.seat_offset[i, 1], lift[i]])
        qpos[i, lay.arm_qpos] = q
        b1, b2 = lay.ball_qpos
        qpos[i, b1 : b1 + 3] = origin + rotation @ local
        qpos[i, b1 + 3 : b1 + 7] = (1.0, 0.0, 0.0, 0.0)
        qpos[i, b2 : b2 + 3] = release + episode.release_offset[i]
        qpos[i, b2 + 3 : b2 + 7] = (1.0, 0.0, 0.0, 0.0)
    return qpos


def simulate(
    references: Sequence[ReferenceFunction],
    starts,
    *,
    holds,
    seed=None,
    options: RolloutOptions | None = None,
    **settings: Any,
) -> RolloutResult:
    """Roll out N references: callables t (T,) -> (q_ref, qd_ref), each (T, 4), valid for t >= 0.

    ``starts`` (N, 4) rad: start poses (the references must begin there at rest); ``holds`` (N,) s: how
    long each rests there (the bound of the release-time jitter); ``options`` and ``settings``: see
    :class:`RolloutOptions`. The inputs are not checked for safety here: use :func:`rollouts` or
    :func:`simulate_references`, which are.
    """
    options = RolloutOptions.of(options, settings)
    _check_seed(seed, options.noise)
    noise = options.noise
    n = len(references)
    if n == 0:
        raise RolloutInputError("no references: nothing to roll out")
    starts = np.asarray(starts, dtype=float)
    holds = np.asarray(holds, dtype=float)
    if starts.shape != (n, N_JOINTS) or holds.shape != (n,):
        raise RolloutInputError(
            f"starts must be ({n}, {N_JOINTS}) and holds ({n},), got {starts.shape} and {holds.shape}"
        )
    dt = wam4().control_dt
    nstep_total = _steps(options.max_duration, dt)
    chunk = _steps(options.chunk_duration, dt, name="chunk_duration")
    threads = _threads(options.nthread, n)
    setup = plant(options.variant)
    model, lay, controller = setup.model, setup.layout, setup.controller
    if model.opt.timestep != dt:
        raise RuntimeError(f"model timestep {model.opt.timestep} s differs from wam4 control_dt {dt} s")

    rngs = generators(0 if seed is None else seed, n)
    episode = draw_starts(noise, rngs, holds)
    batch = mujoco.batch.Batch(model, n, nthread=threads)
    batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
    batch.bind("qpos")[:] = initial_qpos(starts, episode, options.variant)
    batch.bind("qvel")[:] = 0.0

    durations = np.full(n, nstep_total * dt)
    catches = np.zeros(n, dtype=np.int64)
    nstep = np.zeros(n, dtype=np.int64)
    state = np.tile(np.array([reward.CAUGHT, reward.AWAY], dtype=np.int8), (n, 1))
    kept = np.full((n, nstep_total, model.nsensordata), np.nan) if options.record else None
    alive = np.arange(n)
    balls, seat = lay.sensor_balls, lay.sensor_seat
    for k0 in range(0, nstep_total, chunk):
        if alive.size == 0:
            break
        steps = min(chunk, nstep_total - k0)
        t = (k0 + np.arange(steps)) * dt
        control = np.zeros((alive.size, steps, model.nu))
        for reference, rows in _groups([references[i] for i in alive]):
            # one call per distinct reference: each rollout's clock shifted by its release delay, and
            # the reference reaching the controller late by the controller's delay
            released = t[None, :] + episode.release_delay[alive[rows], None]
            q_ref, qd_ref = reference(controller.reference_time(released).ravel())
            ctrl = controller.controls(q_ref, qd_ref)
            control[np.ix_(rows, np.arange(steps), lay.actuators)] = ctrl.reshape(len(rows), steps, N_JOINTS)
        torques = draw_torques(noise, [rngs[i] for i in alive], steps)
        if torques is not None:
            control[:, :, lay.actuators] += torques
        out = batch.rollout(steps, control, record=("sensordata",), ids=alive)["sensordata"]
        _check_warnings(batch, alive)
        nstep[alive] += steps
        if kept is not None:
            kept[alive, k0 : k0 + steps] = out

        centres = out[:, :, balls].reshape(alive.size, steps, 2, 3)
        fail = reward.first_failure(centres[..., 2])  # (alive,) step index within the chunk, or `steps`
        valid = np.arange(steps)[None, :] < fail[:, None]
        distance = np.linalg.norm(centres - out[:, :, None, seat], axis=-1)  # (alive, steps, 2)
        for b in range(2):
            count, state[alive, b] = reward.count_catches(distance[:, :, b], state[alive, b], valid)
            catches[alive] += count
        dropped = fail < steps
        durations[alive[dropped]] = (k0 + fail[dropped]) * dt
        alive = alive[~dropped]

    recording = None
    if kept is not None:
        recording = Recording(
            time=np.arange(nstep_total) * dt,
            arm_q=kept[:, :, lay.sensor_arm],
            balls=kept[:, :, balls].reshape(n, nstep_total, 2, 3),
            seat=kept[:, :, seat],
        )
    for array in (
        durations,
        catches,
        nstep,
        episode.release_offset,
        episode.release_delay,
        episode.seat_offset,
    ):
        array.setflags(write=False)
    if recording is not None:
        for array in (recording.time, recording.arm_q, recording.balls, recording.seat):
            array.setflags(write=False)
    return RolloutResult(durations, catches, nstep, dt, nstep_total * dt, episode, recording)


def rollouts(
    policies: JugglingPolicy | Sequence[JugglingPolicy],
    n: int | None = None,
    *,
    seed=None,
    options: RolloutOptions | None = None,
    **settings: Any,
) -> RolloutResult:
    """Roll out ``n`` noisy repetitions of one policy, or one rollout of each policy of a sequence.

    Every policy passes :func:`jugglelib.safety.check` before any simulation starts (an unsafe one raises
    :class:`UnsafeRolloutError` naming the rollout). ``seed`` (int, SeedSequence or Generator) is required
    with noise. ``options`` and ``settings`` (noise, variant, max_duration, nthread, record,
    chunk_duration): see :class:`RolloutOptions`.
    """
    if isinstance(policies, JugglingPolicy):
        n = validate.integer(n, "n", minimum=1, error=RolloutInputError)
        policies = [policies] * n
    else:
        if n is not None:
            raise RolloutInputError(
                "n is only for a single policy; with a sequence of policies leave it None"
            )
        if isinstance(policies, (str, bytes)) or not isinstance(policies, Sequence):
            raise RolloutInputError(
                f"policies must be a JugglingPolicy or a sequence of them, got {type(policies).__name__}"
            )
        policies = list(policies)
        if not policies:
            raise RolloutInputError("policies is empty: nothing to roll out")
    options = RolloutOptions.of(options, settings)
    _check_seed(seed, options.noise)
    checked: dict[int, None] = {}
    for i, policy in enumerate(policies):
        if not isinstance(policy, JugglingPolicy):
            raise RolloutInputError(f"rollout {i}: expected a JugglingPolicy, got {type(policy).__name__}")
        if id(policy) in checked:
            continue
        report = check(policy, raise_on_violation=False)
        if not report.ok:
            raise UnsafeRolloutError(i, report)
        checked[id(policy)] = None
    shared = {id(p): _policy_reference(p) for p in policies}  # one reference per distinct policy
    references = [shared[id(p)] for p in policies]
    return simulate(
        references,
        np.array([p.start_position for p in policies]),
        holds=np.array([p.hold for p in policies]),
        seed=seed,
        options=options,
    )


def policies_from_vectors(base: JugglingPolicy, thetas) -> list[JugglingPolicy]:
    """One policy per row of ``thetas`` (N, 21): ``base.from_vector(theta)``; errors name the row and the parameter."""
    if not isinstance(base, JugglingPolicy):
        raise RolloutInputError(f"base must be a JugglingPolicy, got {type(base).__name__}")
    try:
        thetas = np.array(thetas, dtype=float)
    except (TypeError, ValueError) as exc:
        raise RolloutInputError(f"thetas must be numbers of shape (N, {len(base.parameter_names)})") from exc
    size = len(base.parameter_names)
    if thetas.ndim != 2 or thetas.shape[1] != size or thetas.shape[0] == 0:
        raise RolloutInputError(f"thetas must have shape (N, {size}) with N >= 1, got shape {thetas.shape}")
    bad = np.argwhere(~np.isfinite(thetas))
    if bad.size:
        row, col = bad[0]
        raise RolloutInputError(
            f"rollout {row}: parameter {base.parameter_names[col]} must be finite, got {thetas[row, col]!r}"
        )
    policies = []
    for i, theta in enumerate(thetas):
        try:
            policies.append(base.from_vector(theta))
        except PolicyError as exc:
            raise RolloutInputError(f"rollout {i}: {exc}") from exc
    return policies


def rollouts_of_parameters(base: JugglingPolicy, thetas, **options: Any) -> RolloutResult:
    """One rollout per reduced parameter vector (rows of ``thetas``, (N, 21)); ``seed``, ``options`` and
    the settings as :func:`rollouts`."""
    return rollouts(policies_from_vectors(base, thetas), **options)


def simulate_references(
    q_ref,
    qd_ref,
    *,
    hold: float = 0.1,
    seed=None,
    options: RolloutOptions | None = None,
    **settings: Any,
) -> RolloutResult:
    """Rollouts of plain reference arrays sampled at t_k = k control_dt: (N, T, 4) or (T, 4) (one rollout).

    The arm starts at rest at ``q_ref[:, 0]``; ``hold`` (s) bounds the release-time jitter. Between samples
    (only reached with that jitter or a control delay) the references are interpolated linearly. The
    arrays must be finite, within the joint ranges and velocity limits of :func:`jugglelib.wam.wam4`, and
    cover ``max_duration``. ``options`` and ``settings``: see :class:`RolloutOptions`.
    """
    q_ref = _reference_array(q_ref, "q_ref")
    qd_ref = _reference_array(qd_ref, "qd_ref")
    if q_ref.shape != qd_ref.shape:
        raise RolloutInputError(
            f"q_ref and qd_ref must have the same shape, got {q_ref.shape} and {qd_ref.shape}"
        )
    options = RolloutOptions.of(options, settings)
    _check_seed(seed, options.noise)
    spec = wam4()
    needed = _steps(options.max_duration, spec.control_dt)
    if q_ref.shape[1] < needed:
        raise RolloutInputError(
            f"q_ref has {q_ref.shape[1]} samples ({q_ref.shape[1] * spec.control_dt:g} s), fewer than the "
            f"{needed} that max_duration = {options.max_duration} s needs"
        )
    _check_range(q_ref, spec.position_lower, spec.position_upper, "q_ref", "rad")
    _check_range(qd_ref, -spec.velocity_limit, spec.velocity_limit, "qd_ref", "rad/s")
    hold = validate.number(hold, "hold", minimum=0.0, unit="s", error=RolloutInputError)
    references = [_array_reference(q, qd, spec.control_dt) for q, qd in zip(q_ref, qd_ref, strict=True)]
    return simulate(references, q_ref[:, 0], holds=np.full(len(q_ref), hold), seed=seed, options=options)


# --------------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------------


def _groups(references: list[ReferenceFunction]) -> list[tuple[ReferenceFunction, np.ndarray]]:
    """The distinct references (by identity) of a list, each with the rows that use it."""
    rows: dict[int, list[int]] = {}
    for row, reference in enumerate(references):
        rows.setdefault(id(reference), []).append(row)
    return [(references[r[0]], np.array(r)) for r in rows.values()]


def _policy_reference(policy: JugglingPolicy) -> ReferenceFunction:
    def reference(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, qd, _ = policy.reference(t)
        return q, qd

    return reference


def _array_reference(q: np.ndarray, qd: np.ndarray, dt: float) -> ReferenceFunction:
    def reference(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = t / dt
        k = np.clip(np.floor(x).astype(np.intp), 0, len(q) - 2)
        w = np.clip(x - k, 0.0, 1.0)[:, None]
        return (1.0 - w) * q[k] + w * q[k + 1], (1.0 - w) * qd[k] + w * qd[k + 1]

    return reference


def _reference_array(value, name: str) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise RolloutInputError(
            f"{name} must be numbers of shape (N, T, {N_JOINTS}) or (T, {N_JOINTS})"
        ) from exc
    if array.ndim == 2:
        array = array[None]
    if array.ndim != 3 or array.shape[2] != N_JOINTS or array.shape[0] == 0 or array.shape[1] < 2:
        raise RolloutInputError(
            f"{name} must have shape (N, T, {N_JOINTS}) or (T, {N_JOINTS}) with T >= 2, got {np.shape(value)}"
        )
    bad = np.argwhere(~np.isfinite(array))
    if bad.size:
        i, k, j = bad[0]
        raise RolloutInputError(
            f"rollout {i}: {name}[{k}] of joint {JOINT_NAMES[j]} must be finite, got {array[i, k, j]!r}"
        )
    return array


def _check_range(array: np.ndarray, lower: np.ndarray, upper: np.ndarray, name: str, unit: str) -> None:
    outside = np.argwhere((array < lower) | (array > upper))
    if outside.size:
        i, k, j = outside[0]
        raise RolloutInputError(
            f"rollout {i}: {name}[{k}] of joint {JOINT_NAMES[j]} is {array[i, k, j]:.6g} {unit}, outside "
            f"[{lower[j]:.6g}, {upper[j]:.6g}] {unit}"
        )


def _check_seed(seed, noise: NoiseModel | None) -> None:
    if noise is not None and seed is None:
        raise RolloutInputError(
            "seed is required for noisy rollouts (pass noise=None for deterministic ones)"
        )
    if seed is not None:
        try:
            generators(seed, 0)
        except TypeError as exc:
            raise RolloutInputError(str(exc)) from exc


def _steps(duration, dt: float, name: str = "max_duration") -> int:
    """Number of steps of ``dt`` in ``duration`` (s), which must be a positive multiple of dt."""
    if not validate.is_number(duration):
        raise RolloutInputError(f"{name} must be a number of seconds, got {duration!r}")
    duration = float(duration)
    steps = round(duration / dt) if np.isfinite(duration) else 0
    if steps < 1 or abs(steps * dt - duration) > 1e-9 * max(1.0, duration):
        raise RolloutInputError(
            f"{name} must be a positive multiple of the {dt} s control step, got {duration!r} s"
        )
    return steps


def _threads(nthread: int | None, n: int) -> int:
    """The thread count of a checked ``nthread`` (None: one per core, at most one per rollout)."""
    if nthread is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        return max(1, min(cores, n))
    return int(nthread)


def _check_warnings(batch: mujoco.batch.Batch, ids: np.ndarray) -> None:
    counts = batch.warning[ids, :, 1]
    hit = np.argwhere(counts > 0)
    if hit.size:
        row, kind = hit[0]
        name = mujoco.mjtWarning(int(kind)).name
        raise SimulationError(
            f"rollout {ids[row]}: MuJoCo warning {name} ({len(np.unique(hit[:, 0]))} rollouts affected)"
        )
