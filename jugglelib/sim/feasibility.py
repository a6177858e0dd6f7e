"""Dynamics and geometry of a pattern, checked before anything moves: joint torques and clearance.

:mod:`jugglelib.safety` checks the reference against boxes in joint space (range, velocity, acceleration);
it knows nothing of masses or shapes. This module adds the two checks that need the model, over the
hold, the stroke and one cycle (``0 <= t <= cycle_start_time + period``), with the funnel and a ball
seated in it:

**Torque.** The paper's controller is PD with gravity compensation [ploeger2020], and the simulation
saturates its command at the torque limits (150, 125, 40, 60) N m of the lab's model [ploeger2022]
(``assets/wam4.json``).
Two torques are computed, by MuJoCo's dynamics of the arm with the funnel's and the seated ball's mass
(of the model variant checked, :mod:`jugglelib.sim.variant`: its masses, its geometry and its PD gains and
delay, so a run on a heavier ball or other gains is screened with its own torques):

* ``command`` (checked): the torque the controller commands while the arm follows the reference,
  tau_cmd(t) = Kp (q_ref - q) + Kd (qd_ref - qd) + g(q), along the arm's simulated response (MuJoCo
  forward dynamics at the 2 ms control step, the command never clipped). This is the inverse dynamics of
  the motion the arm actually makes, M(q) qdd + c(q, qd) + g_ball(q). Where it exceeds a limit the motors
  cannot deliver what the controller asks (the simulation would clip it): the pattern is refused.
* ``exact`` (reported): the inverse dynamics of the reference itself, M(q_ref) qdd_ref + c(q_ref,
  qd_ref) + g(q_ref), the torque that would track the reference exactly. The low-gain PD never commands
  it (it lags instead), so it is reported, not checked (``benchmarks/bench_feasibility.py`` prints both
  for the shipped and learned patterns).

**Clearance.** The funnel (as its convex hull), the seated ball and the links (upper-arm tube, elbow
housing, forearm tube, wrist plate) against the table the arm is bolted to (the scene's ``stand``), the
floor, the robot's base and the launcher, along the reference, by MuJoCo's signed distance
(``mj_geomDistance`` [mujoco-docs]) at samples every ``sample_interval`` s and at both ends of every segment. Between
samples a part moves at most its travel d_k (centre displacement plus rotation angle times its bounding
radius), so the clearance over the interval is at least min(D_k, D_k+1) - d_k / 2; that bound must stay
above ``clearance_margin``. The upper arm's root sits a few centimetres from the base at every pose (the
shoulder's own housing), so that one pair is not checked: the shoulder-pitch range keeps them apart.

:func:`check` returns a :class:`FeasibilityReport` naming, for each failure, the quantity, the joint or
the pair of bodies, the value, the limit and the time.
"""

from __future__ import annotations

import functools
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import mujoco
import mujoco.rollout
import numpy as np

from jugglelib import spline
from jugglelib.policy import JugglingPolicy
from jugglelib.sim import funnel
from jugglelib.sim.model import SEAT_SITE, Controller
from jugglelib.sim.variant import NOMINAL, ModelVariant, plant, scene_spec
from jugglelib.validate import InputError, apart, float_array, positive
from jugglelib.wam import JOINT_NAMES, N_JOINTS, wam4

#: m, the clearance kept between the moving parts and the surroundings along the reference: jugglelib's
#: choice (not a published figure). The arm lags the reference (up to about 0.14 rad for the shipped
#: patterns, the report's ``tracking_error``), so its real path is not the reference's.
CLEARANCE_MARGIN = 0.02
#: s, spacing of the clearance and exact-torque samples (besides both ends of every segment)
SAMPLE_INTERVAL = 0.005

#: the obstacles: name in the report -> geoms of the scene (by geom name, or all geoms of a body)
OBSTACLES: dict[str, tuple[str, ...]] = {
    "table": ("stand",),
    "floor": ("floor",),
    "base": ("body:base",),
    "launcher": ("launcher_tube", "launcher_arm"),
}
#: the moving parts: name in the report -> (body, geom selection): "collision"/"visual" picks that class's
#: primitive geoms of the body; the funnel is replaced by the convex hull of its wedges
MOVING: dict[str, tuple[str, str]] = {
    "upper arm": ("upper_arm", "visual"),
    "forearm": ("forearm", "visual"),
    "wrist plate": ("wrist_plate", "visual"),
    "funnel": ("funnel", "hull"),
    "seated ball": ("funnel", "ball"),
}
#: pairs never checked (see the module docstring)
EXEMPT: frozenset[tuple[str, str]] = frozenset({("upper arm", "base")})

Quantity = Literal["torque", "clearance"]


class FeasibilityError(InputError):
    """The pattern fails the torque or the clearance check; ``.report`` holds every finding."""

    def __init__(self, report: FeasibilityReport):
        self.report = report
        super().__init__(f"infeasible trajectory: {'; '.join(v.describe() for v in report.violations[:3])}")


@dataclass(frozen=True, eq=False)
class FeasibilityLimits:
    """What :func:`check` compares with: torque limits (4,) N m and the clearance margin (m); the samples of
    the clearance and the exact-tracking torque are at most ``sample_interval`` s apart."""

    torque: np.ndarray = field(default_factory=lambda: wam4().torque_limit.copy())
    clearance_margin: float = CLEARANCE_MARGIN
    sample_interval: float = SAMPLE_INTERVAL

    def __post_init__(self) -> None:
        torque = float_array(self.torque, "feasibility torque limits", shape=(N_JOINTS,))
        if np.any(torque <= 0):
            raise InputError(f"feasibility torque limits must be > 0 N m, got {torque.tolist()}")
        torque.setflags(write=False)
        object.__setattr__(self, "torque", torque)
        margin = positive(self.clearance_margin, "clearance_margin", unit="m")
        object.__setattr__(self, "clearance_margin", margin)
        interval = positive(self.sample_interval, "sample_interval", unit="s")
        object.__setattr__(self, "sample_interval", interval)


@dataclass(frozen=True)
class FeasibilityViolation:
    """One failure: a joint's torque or a pair of bodies' clearance, its value, the limit and the time (s)."""

    quantity: Quantity
    value: float  # N m (|torque|) or m (clearance, negative: penetration)
    limit: float  # N m or m
    time: float  # s
    joint: str | None = None
    bodies: tuple[str, str] | None = None

    def describe(self) -> str:
        if self.quantity == "torque":
            value, limit = apart(self.value, self.limit, 4)
            return (
                f"{self.joint} torque |{value}| N m exceeds the limit {limit} N m at "
                f"t = {self.time:.3f} s (the PD command along the arm's response)"
            )
        a, b = self.bodies
        value, limit = apart(self.value, self.limit, 4)
        return (
            f"clearance between the {a} and the {b} is {value} m, less than the margin "
            f"{limit} m at t = {self.time:.3f} s"
        )


@dataclass(frozen=True)
class FeasibilityReport:
    """Result of :func:`check`. Arrays are per joint in JOINT_NAMES order."""

    violations: tuple[FeasibilityViolation, ...]
    command_peak: np.ndarray  # (4,) N m, largest |tau_cmd| over the horizon
    command_time: np.ndarray  # (4,) s, when
    exact_peak: np.ndarray | None  # (4,) N m, largest |inverse dynamics of the reference| (None: not asked)
    exact_time: np.ndarray | None  # (4,) s
    tracking_error: float  # rad, largest |q - q_ref| of the simulated response
    clearance: float  # m, smallest clearance (bound between samples included)
    clearance_time: float  # s
    clearance_bodies: tuple[str, str]
    horizon: float  # s, the end of the first cycle
    limits: FeasibilityLimits

    @property
    def ok(self) -> bool:
        return not self.violations

    def torque_ratio(self, which: Literal["command", "exact"] = "command") -> np.ndarray:
        """Peak torque over the limit, per joint (1.0 = at the limit)."""
        peak = self.command_peak if which == "command" else self.exact_peak
        return peak / self.limits.torque

    def describe(self) -> str:
        """The report in words: the verdict, then one line per finding and the figures."""
        head = (
            "feasible: torques within the limits and clearance kept"
            if self.ok
            else f"INFEASIBLE: {len(self.violations)} finding(s)"
        )
        lines = [head] + [f"- {v.describe()}" for v in self.violations]
        j = int(np.argmax(self.torque_ratio()))
        lines.append(
            f"peak commanded torque {self.command_peak[j]:.1f} N m on {JOINT_NAMES[j]} at "
            f"t = {self.command_time[j]:.3f} s ({self.torque_ratio()[j]:.0%} of its limit); tracking lag "
            f"up to {self.tracking_error:.3f} rad"
        )
        if self.exact_peak is not None:
            k = int(np.argmax(self.torque_ratio("exact")))
            lines.append(
                f"exact tracking would need {self.exact_peak[k]:.1f} N m on {JOINT_NAMES[k]} at "
                f"t = {self.exact_time[k]:.3f} s ({self.torque_ratio('exact')[k]:.0%} of its limit; reported only)"
            )
        a, b = self.clearance_bodies
        lines.append(
            f"smallest clearance {self.clearance:.4f} m between the {a} and the {b} at t = {self.clearance_time:.3f} s"
        )
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# The model: the arm with its funnel and a seated ball, the surroundings, no balls in flight
# --------------------------------------------------------------------------------------------------


def _hull_vertices() -> np.ndarray:
    """Corners (m, funnel frame) of the funnel's wedge boxes: their convex hull encloses the funnel."""
    centres, axes, half = funnel.wedge_boxes()
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return (centres[:, None, :] + (signs * half) @ axes).reshape(-1, 3)


def _selected(geom, selection: str) -> bool:
    return (
        selection in ("visual", "collision")
        and geom.classname.name == selection
        and geom.type != mujoco.mjtGeom.mjGEOM_MESH
    )


@dataclass(frozen=True)
class _Model:
    model: mujoco.MjModel
    moving: tuple[tuple[str, int], ...]  # (part, geom id)
    obstacles: tuple[tuple[str, int], ...]
    pairs: tuple[tuple[int, int], ...]  # indices into moving x obstacles
    sensors: slice  # the commanded joint torques
    controller: Controller  # the variant's PD (:attr:`jugglelib.sim.variant.Plant.controller`)


def _build(variant: ModelVariant) -> _Model:
    """The scene of ``variant`` without the balls in flight: each moving part and obstacle one set of named
    geoms, ball 1 welded at the ball seat (its mass and inertia kept), the torque limit unclipped,
    joint-torque sensors."""
    spec = scene_spec(variant)
    ball = spec.body("ball_1")
    ball_geom = ball.geoms[0]
    ball_radius, ball_mass = float(ball_geom.size[0]), float(ball_geom.mass)
    seat = np.array(spec.site(SEAT_SITE).pos, dtype=float)
    spec.delete(spec.body("ball_2"))
    spec.delete(ball)
    kept: list[str] = []
    for name, (body, selection) in MOVING.items():
        for geom in spec.body(body).geoms:
            if _selected(geom, selection):
                geom.name = f"{name}#{len(kept)}"
                kept.append(geom.name)
    for name, targets in OBSTACLES.items():
        for target in targets:
            geoms = spec.body(target[5:]).geoms if target.startswith("body:") else [spec.geom(target)]
            for geom in geoms:
                geom.name = f"{name}#{len(kept)}"
                kept.append(geom.name)
    for geom in list(spec.geoms):
        if geom.name not in kept:
            spec.delete(geom)
    body = spec.body("funnel")
    spec.add_mesh(name="funnel_hull", uservert=_hull_vertices().ravel().tolist())
    body.add_geom(name="funnel#hull", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="funnel_hull", density=0)
    seated = body.add_body(name="seated_ball", pos=seat.tolist())
    seated.mass, seated.explicitinertial = ball_mass, True
    seated.inertia = [0.4 * ball_mass * ball_radius**2] * 3  # a solid sphere, as in the scene
    seated.add_geom(name="seated ball#0", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[ball_radius, 0, 0])
    for geom in spec.geoms:
        geom.contype = geom.conaffinity = 0
        geom.density = 0
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    for joint in spec.joints:
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
    for name in JOINT_NAMES:
        spec.add_sensor(
            name=f"command_{name}",
            type=mujoco.mjtSensor.mjSENS_JOINTACTFRC,
            objtype=mujoco.mjtObj.mjOBJ_JOINT,
            objname=name,
        )
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    model = spec.compile()
    parts = {"moving": [], "obstacles": []}
    for g in range(model.ngeom):
        part = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g).split("#")[0]
        parts["moving" if part in MOVING else "obstacles"].append((part, g))
    pairs = tuple(
        (i, k)
        for i, (a, _) in enumerate(parts["moving"])
        for k, (b, _) in enumerate(parts["obstacles"])
        if (a, b) not in EXEMPT
    )
    controller = plant(variant).controller
    return _Model(
        model, tuple(parts["moving"]), tuple(parts["obstacles"]), pairs, slice(0, N_JOINTS), controller
    )


_BUILD_LOCK = threading.Lock()
_LOCAL = threading.local()


@functools.cache
def _built(variant: ModelVariant) -> _Model:
    return _build(variant)


def _shared(variant: ModelVariant = NOMINAL) -> tuple[_Model, mujoco.MjData]:
    """The compiled model of ``variant`` (built once per process and variant) and this thread's MjData."""
    if not isinstance(variant, ModelVariant):
        raise TypeError(f"variant must be a jugglelib.sim.ModelVariant, got {type(variant).__name__}")
    with _BUILD_LOCK:
        built = _built(variant)
    datas = getattr(_LOCAL, "data", None)
    if datas is None:
        datas = _LOCAL.data = {}
    if variant not in datas:
        datas[variant] = mujoco.MjData(built.model)
    return built, datas[variant]


# --------------------------------------------------------------------------------------------------
# Samples of the reference
# --------------------------------------------------------------------------------------------------


def horizon(policy: JugglingPolicy, until: float | None = None) -> float:
    """End (s) of the checked stretch: the hold, the stroke and one cycle, or ``until`` (the end of the
    motion that will run, e.g. a rollout's duration) if that comes first: what never runs is not checked."""
    end = policy.cycle_start_time + policy.period
    return end if until is None else min(end, float(until))


def segment_samples(
    policy: JugglingPolicy, interval: float, until: float | None = None
) -> tuple[np.ndarray, ...]:
    """Times (s) and reference q, qd, qdd (n, 4) at samples at most ``interval`` s apart in every segment
    of the hold, the stroke and one cycle up to :func:`horizon` (``until``), both ends of each segment
    included (each end evaluated on its own segment: the acceleration jumps there)."""
    seg = policy.segments
    end = horizon(policy, until)
    times, q, qd, qdd = [], [], [], []
    for s in range(len(seg.labels)):
        duration = min(float(seg.durations[s]), end - float(seg.start_times[s]))
        if duration <= 0:
            continue
        tau = np.linspace(0.0, duration, max(2, math.ceil(duration / interval) + 1))
        values = spline.evaluate(seg.coefficients[s][None, :, :], tau[:, None])
        times.append(seg.start_times[s] + tau)
        for out, value in zip((q, qd, qdd), values, strict=True):
            out.append(value)
    return tuple(np.concatenate(x) for x in (times, q, qd, qdd))


# --------------------------------------------------------------------------------------------------
# The checks
# --------------------------------------------------------------------------------------------------


def _commanded_torques(
    built: _Model, data: mujoco.MjData, policies: Sequence[JugglingPolicy], until: float | None = None
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per policy: times (n,), commanded torques (n, 4) and tracking errors (n, 4) of the simulated response
    from rest at the start pose, every control step up to the horizon (one native rollout call)."""
    model, dt = built.model, float(built.model.opt.timestep)
    steps = [int(math.ceil(horizon(p, until) / dt - 1e-9)) + 1 for p in policies]
    n = max(steps)
    controls_batch = np.empty((len(policies), n, model.nu))
    references = []
    controller = built.controller
    for i, policy in enumerate(policies):
        t = np.arange(n) * dt
        q_ref, qd_ref, _ = policy.reference(controller.reference_time(t))
        controls_batch[i] = controller.controls(q_ref, qd_ref)
        references.append(q_ref)
    size = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    initial = np.zeros((len(policies), size))
    mujoco.mj_resetData(model, data)
    for i, policy in enumerate(policies):
        data.qpos[:] = policy.start_position
        data.qvel[:] = 0.0
        mujoco.mj_getState(model, data, initial[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state, sensors = mujoco.rollout.rollout(model, data, initial, controls_batch)
    # state row k is the state after step k, whose command used the state before it (row k - 1)
    out = []
    for i, count in enumerate(steps):
        q_before = np.vstack([policies[i].start_position, state[i, : count - 1, 1 : 1 + model.nq]])
        out.append(
            (
                np.arange(count) * dt,
                sensors[i, :count, built.sensors],
                q_before - references[i][:count],
            )
        )
    return out


def _quat_matrix(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    out = np.empty(9)
    mujoco.mju_quat2Mat(out, quat)
    return out.reshape(3, 3)


def _axis_rotations(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations by ``angle`` (n,) rad about the unit ``axis`` (Rodrigues' formula)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def geom_poses(model: mujoco.MjModel, q: np.ndarray, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions (n, G, 3) and rotations (n, G, 3, 3) of ``geoms`` at the arm poses ``q`` (n, 4).

    MuJoCo's forward kinematics for a tree of bodies with at most one hinge each, vectorised over the
    poses: X_body = X_parent T(pos, quat) R(axis, q) (the hinge through its anchor), X_geom = X_body T(pos,
    quat). Equal to ``mj_kinematics`` (a test compares them); MuJoCo has no batched kinematics.
    """
    n = len(q)
    xpos = np.zeros((model.nbody, n, 3))
    xmat = np.broadcast_to(np.eye(3), (model.nbody, n, 3, 3)).copy()
    for b in range(1, model.nbody):
        parent = model.body_parentid[b]
        xpos[b] = xpos[parent] + xmat[parent] @ model.body_pos[b]
        xmat[b] = xmat[parent] @ _quat_matrix(model.body_quat[b])
        if model.body_jntnum[b]:
            j = model.body_jntadr[b]
            anchor = model.jnt_pos[j]
            rotation = _axis_rotations(model.jnt_axis[j], q[:, model.jnt_qposadr[j]])
            xpos[b] += np.einsum("nij,nj->ni", xmat[b], anchor - rotation @ anchor)
            xmat[b] = xmat[b] @ rotation
    bodies = model.geom_bodyid[geoms]
    local = np.stack([_quat_matrix(model.geom_quat[g]) for g in geoms])
    positions = xpos[bodies] + np.einsum("gnij,gj->gni", xmat[bodies], model.geom_pos[geoms])
    rotations = np.einsum("gnij,gjk->gnik", xmat[bodies], local)
    return positions.transpose(1, 0, 2), rotations.transpose(1, 0, 2, 3)


def _exact_torques(model: mujoco.MjModel, data: mujoco.MjData, q, qd, qdd) -> np.ndarray:
    """Inverse dynamics M(q) qdd + c(q, qd) + g(q) (n, 4) N m at each sample: the torque of exact tracking
    (MuJoCo's recursive Newton-Euler, ``mj_rne``)."""
    out = np.empty_like(q)
    result = np.empty(model.nv)
    for k in range(len(q)):
        data.qpos[:], data.qvel[:], data.qacc[:] = q[k], qd[k], qdd[k]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_comVel(model, data)
        mujoco.mj_rne(model, data, 1, result)
        out[k] = result
    return out


def _travel(xpos: np.ndarray, xmat: np.ndarray, rbound: np.ndarray) -> np.ndarray:
    """(n - 1, M) m: how far any point of each moving geom can move between consecutive samples (chord of
    its centre plus its rotation angle times its bounding radius; trace(R_k^T R_k+1) = 1 + 2 cos(angle))."""
    shift = np.linalg.norm(np.diff(xpos, axis=0), axis=-1)
    trace = np.sum(xmat[:-1] * xmat[1:], axis=(-2, -1))
    return shift + np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)) * rbound


def _clearances(
    built: _Model, data: mujoco.MjData, q: np.ndarray, xpos: np.ndarray, xmat: np.ndarray, threshold: float
) -> np.ndarray:
    """(n, P) lower bounds (m) of the clearance of every checked pair from each sample to the next.

    The obstacles do not move. A pair whose bounding spheres stay farther apart than ``threshold`` plus the
    motion between samples gets that sphere bound, which is below the true distance; the others get
    MuJoCo's signed distance (``mj_geomDistance``). From each sample to the next the distance drops by at
    most half the moving part's travel (:func:`_travel`) below the smaller of the two samples' distances.
    """
    model = built.model
    rbound = model.geom_rbound[[g for _, g in built.moving]]
    travel = _travel(xpos, xmat, rbound)  # (n - 1, M)
    step = np.maximum(np.vstack([travel, travel[-1:]]), np.vstack([travel[:1], travel]))
    mujoco.mj_kinematics(model, data)  # the obstacles' poses (they are fixed)
    distances = np.empty((len(q), len(built.pairs)))
    fromto = np.empty(6)
    for p, (i, k) in enumerate(built.pairs):
        a, b = built.moving[i][1], built.obstacles[k][1]
        centre = data.geom_xpos[b]
        if model.geom_type[b] == mujoco.mjtGeom.mjGEOM_PLANE:
            bound = (xpos[:, i] - centre) @ data.geom_xmat[b].reshape(3, 3)[:, 2] - rbound[i]
        else:
            bound = np.linalg.norm(xpos[:, i] - centre, axis=-1) - rbound[i] - model.geom_rbound[b]
        distances[:, p] = bound
        for s in np.flatnonzero(bound - step[:, i] < threshold):
            data.qpos[:] = q[s]
            mujoco.mj_kinematics(model, data)
            distances[s, p] = mujoco.mj_geomDistance(model, data, a, b, threshold + 1.0, fromto)
    moving = np.array([i for i, _ in built.pairs])
    half = np.vstack([travel, np.zeros((1, travel.shape[1]))])[:, moving] / 2.0
    return np.minimum(distances, np.vstack([distances[1:], distances[-1:]])) - half


def check_many(
    policies: Sequence[JugglingPolicy],
    limits: FeasibilityLimits | None = None,
    *,
    exact: bool = True,
    until: float | None = None,
    variant: ModelVariant = NOMINAL,
) -> list[FeasibilityReport]:
    """:func:`check` of several policies on the model ``variant``; the torque simulations run in one
    native call."""
    limits = FeasibilityLimits() if limits is None else limits
    if not isinstance(limits, FeasibilityLimits):
        raise TypeError(f"limits must be a FeasibilityLimits, got {type(limits).__name__}")
    for i, policy in enumerate(policies):
        if not isinstance(policy, JugglingPolicy):
            raise TypeError(f"policies[{i}] must be a JugglingPolicy, got {type(policy).__name__}")
    if not policies:
        return []
    built, data = _shared(variant)
    if until is not None:
        until = positive(until, "until", unit="s")
    commands = _commanded_torques(built, data, policies, until)
    return [
        _report(built, data, policy, limits, command, exact, until)
        for policy, command in zip(policies, commands, strict=True)
    ]


def screen(
    policies: Sequence[JugglingPolicy | None],
    reasons: Sequence[str],
    limits: FeasibilityLimits | None = None,
    *,
    variant: ModelVariant = NOMINAL,
) -> tuple[list[JugglingPolicy | None], list[str]]:
    """The screening of sampled parameters (learning, pattern search) on the model ``variant`` the
    rollouts will run on: each policy that fails the torque or clearance check becomes None with its
    report's first findings as the reason; None entries stay."""
    kept = [i for i, policy in enumerate(policies) if policy is not None]
    screened, why = list(policies), list(reasons)
    reports = check_many([policies[i] for i in kept], limits, exact=False, variant=variant)
    for i, report in zip(kept, reports, strict=True):
        if not report.ok:
            screened[i], why[i] = None, str(FeasibilityError(report))
    return screened, why


def refusal(
    policy: JugglingPolicy, limits: FeasibilityLimits | None = None, *, variant: ModelVariant = NOMINAL
) -> str | None:
    """Why ``policy`` fails the torque or clearance check on ``variant`` (the first findings, one line),
    or None if it passes: the hook for a caller that only needs the verdict (the tuning panel's search)."""
    report = check(policy, limits, exact=False, variant=variant)
    return None if report.ok else str(FeasibilityError(report))


def check(
    policy: JugglingPolicy,
    limits: FeasibilityLimits | None = None,
    *,
    exact: bool = True,
    raise_on_violation: bool = False,
    until: float | None = None,
    variant: ModelVariant = NOMINAL,
) -> FeasibilityReport:
    """Torque and clearance of ``policy`` over the hold, the stroke and one cycle (see the module docstring),
    or up to ``until`` s if that comes first (the robot server passes the rollout's duration), on the model
    ``variant`` (its masses, geometry and PD: the torques a run on that variant commands).

    ``exact`` also computes the inverse dynamics of the reference (reported, not checked). With
    ``raise_on_violation``, a failure raises :class:`FeasibilityError` instead of returning.
    """
    report = check_many([policy], limits, exact=exact, until=until, variant=variant)[0]
    if raise_on_violation and not report.ok:
        raise FeasibilityError(report)
    return report


def _report(
    built: _Model,
    data: mujoco.MjData,
    policy: JugglingPolicy,
    limits: FeasibilityLimits,
    command: tuple[np.ndarray, np.ndarray, np.ndarray],
    exact: bool,
    until: float | None,
) -> FeasibilityReport:
    t_cmd, tau_cmd, error = command
    violations: list[FeasibilityViolation] = []
    peak_index = np.argmax(np.abs(tau_cmd), axis=0)
    command_peak = np.abs(tau_cmd[peak_index, np.arange(N_JOINTS)])
    for j, name in enumerate(JOINT_NAMES):
        over = np.flatnonzero(np.abs(tau_cmd[:, j]) > limits.torque[j])
        if over.size:
            first = int(over[0])
            violations.append(
                FeasibilityViolation(
                    "torque",
                    float(abs(tau_cmd[first, j])),
                    float(limits.torque[j]),
                    float(t_cmd[first]),
                    name,
                )
            )
    times, q, qd, qdd = segment_samples(policy, limits.sample_interval, until)
    xpos, xmat = geom_poses(built.model, q, np.array([g for _, g in built.moving]))
    exact_peak = exact_time = None
    if exact:
        tau = _exact_torques(built.model, data, q, qd, qdd)
        index = np.argmax(np.abs(tau), axis=0)
        exact_peak, exact_time = np.abs(tau[index, np.arange(N_JOINTS)]), times[index]
    between = _clearances(built, data, q, xpos, xmat, limits.clearance_margin)
    s, p = np.unravel_index(int(np.argmin(between)), between.shape)
    i, k = built.pairs[p]
    bodies = (built.moving[i][0], built.obstacles[k][0])
    first_per_pair: dict[tuple[str, str], FeasibilityViolation] = {}
    for s_bad, p_bad in zip(*np.nonzero(between < limits.clearance_margin), strict=True):
        i_bad, k_bad = built.pairs[p_bad]
        pair = (built.moving[i_bad][0], built.obstacles[k_bad][0])
        if pair not in first_per_pair or times[s_bad] < first_per_pair[pair].time:
            first_per_pair[pair] = FeasibilityViolation(
                "clearance",
                float(between[s_bad, p_bad]),
                limits.clearance_margin,
                float(times[s_bad]),
                bodies=pair,
            )
    violations += sorted(first_per_pair.values(), key=lambda v: v.time)
    return FeasibilityReport(
        violations=tuple(violations),
        command_peak=command_peak,
        command_time=t_cmd[peak_index],
        exact_peak=exact_peak,
        exact_time=exact_time,
        tracking_error=float(np.max(np.abs(error))),
        clearance=float(between[s, p]),
        clearance_time=float(times[s]),
        clearance_bodies=bodies,
        horizon=horizon(policy, until),
        limits=limits,
    )
