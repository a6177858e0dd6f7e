"""Predicted ball flights of a juggling pattern: release, ballistic flight, landing and catch error.

A person tunes juggling by watching where the balls go; this module says where they will go without
simulating the balls, fast enough to redraw on every slider move (:mod:`jugglelib.tuning`). For every throw
of the entry stroke and of the cycle (and ball 2's drop from the launcher) it predicts

* the **release**: where and when the ball leaves the funnel, with which velocity;
* the **flight**: ballistic, x(t) = x_r + v_r (t - t_r) + g (t - t_r)^2 / 2, optionally with quadratic air
  drag (:class:`Drag`); its **apex** (height and time) and its flight time;
* the **landing**: where the ball comes down through the height of the ball seat of the funnel that
  catches it (the seat moves: the crossing of the ball's height and the seat's height over time);
* the **catch error**: how far (mm, horizontally) the ball is from the ball seat there, and how late (ms)
  the landing is against the **planned catch**, the via point where the ball's next throw begins (the
  pattern has the ball back in the funnel when it is thrown again). Within the funnel's opening less the
  ball (47.5 mm) the whole ball passes the rim: "in"; up to the opening plus the ball it meets the rim.

The throw schedule comes from the policy's time line (:meth:`jugglelib.policy.JugglingPolicy.via_points`):
after the hold, the segments alternate throw and swing, the throws alternating ball 1 and ball 2 (the
stroke's ``start -> stroke_1`` throws ball 1, ``stroke_2 -> stroke_3`` ball 2; the cycle's
``throw_1 -> catch_2`` ball 1, ``throw_2 -> catch_1`` ball 2), and each ball is caught where its next throw
begins, two segments of each ball's pattern later (:func:`throw_schedule`).

Three parts of the model (checked against the simulation by :func:`agreement`; the table, from
``python -m jugglelib flights``, is in the README):

1. **The funnel's path is the tracked one, not the reference.** The paper's PD gains let the funnel lag
   the reference in the 0.1 s throws, so the reference's ball-seat kinematics would release the ball at
   the wrong time and place. The path here is the arm alone (the scene without the balls and their
   contacts) rolled out in MuJoCo under the same PD + gravity compensation, noise off (a few ms per
   prediction). A held ball adds its mass at the ball seat (a payload body, massless while the funnel is
   empty), and a catch is an inelastic impact: the arm's joint velocities jump by
   ``M^-1 J^T m (v_ball - v_seat)`` (M the mass matrix with the ball, J the seat's Jacobian), which jolts
   the arm as the simulated catch does.
2. **Release by the funnel's geometry.** The seated ball needs the force f = m (a_seat - g) from the
   funnel. Frictionless faces at half-angle alpha from the axis can push only within the cone
   ``f . n >= tan(alpha) |f - (f . n) n|`` (n the funnel axis); the first instant that fails, the ball
   leaves the seat. (Without sideways demand this is the simple rule "the seat's acceleration along the
   axis falls below what gravity gives a free ball"; the cone adds that a tilting funnel sheds the ball
   earlier.) But the ball then still rides the moving, tilting faces: released at the seat instead, the
   releases come 30-42 ms early and 11-17 cm from the simulated ones, the apexes 3-11 cm low and the landings
   12-38 cm off (``python -m jugglelib flights --no-ride``). So from the seat on the ball moves as a free body inside the cone of positions its centre
   can take (``rho <= h tan(alpha)`` above the seat, up to where the faces end), with frictionless
   inelastic contact at the simulation's 2 ms step; the **release** is its last contact. That is the
   funnel of :mod:`jugglelib.sim.funnel` as a smooth cone instead of 36 faces.
3. **Ballistic flight**, exact without drag.

What the model leaves out: the soft contact of the simulation, the faces' flats, the balls' spin (the
agreement is within 2 cm of apex height and 2.5 cm of landing on the shipped patterns), and whether a catch
really succeeds: every earlier catch is assumed to happen at its landing, so each throw is predicted as if
the ones before it were caught.

Units: metres, seconds, kilograms; world frame of the scene (z up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import mujoco.rollout
import numpy as np

from jugglelib.policy import JugglingPolicy
from jugglelib.sim import funnel
from jugglelib.sim.model import BALL_NAMES, SEAT_SITE, release_point
from jugglelib.sim.variant import NOMINAL, ModelVariant, plant, scene_spec
from jugglelib.validate import InputError, float_array, positive

__all__ = [
    "ROOM_AIR",
    "Drag",
    "Flight",
    "FlightModel",
    "FlightPrediction",
    "Throw",
    "ballistic",
    "throw_schedule",
]

#: Time (s) after the last planned catch that the funnel's path is followed, for balls that land late.
LATE_LANDING = 0.2
#: Longest flight (s) a predicted arc is drawn for when it never comes down to the catching seat height.
MAX_FLIGHT = 2.0
#: Steps without contact after which a ball that left the seat counts as released even inside the funnel.
FREE_STEPS = 25
#: A catch is "in" when the landing lies within the funnel's opening minus the ball: the whole ball passes
#: the rim (m, from the paper's 170 mm opening and 75 mm balls, :mod:`jugglelib.sim.funnel`).
CATCH_RADIUS = funnel.OPENING_DIAMETER / 2.0 - funnel.BALL_RADIUS
#: Up to this landing error (m) the ball still meets the funnel (its rim), beyond it misses the funnel.
RIM_RADIUS = funnel.OPENING_DIAMETER / 2.0 + funnel.BALL_RADIUS

_SENSORS = (  # what the arm's rollout records at the ball seat each step, in this order
    mujoco.mjtSensor.mjSENS_FRAMEPOS,
    mujoco.mjtSensor.mjSENS_FRAMEXAXIS,
    mujoco.mjtSensor.mjSENS_FRAMEZAXIS,
    mujoco.mjtSensor.mjSENS_FRAMELINVEL,
    mujoco.mjtSensor.mjSENS_FRAMELINACC,
)
_PAYLOAD = "held_ball"


class FlightError(InputError):
    """Bad input to the flight prediction; the message names the field, the value and the limit."""


# --------------------------------------------------------------------------------------------------
# Ballistics
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Drag:
    """Quadratic air drag on a ball: a = g - k |v| v with k = rho C_d (pi r^2) / (2 m) (1/m).

    ``coefficient`` C_d (dimensionless) and ``air_density`` rho (kg/m^3) are the user's: jugglelib's
    simulation has no air (the scene sets no medium density), so the predictions that are checked against
    it run without drag. :data:`ROOM_AIR` is the panel's "air drag" box; pass the values of the lab's air
    and balls.
    """

    coefficient: float
    air_density: float

    def __post_init__(self) -> None:
        positive(self.coefficient, "drag coefficient", error=FlightError)
        positive(self.air_density, "air density", unit="kg/m^3", error=FlightError)

    def per_mass(self, radius: float, mass: float) -> float:
        """k = rho C_d pi r^2 / (2 m) (1/m) for a ball of ``radius`` (m) and ``mass`` (kg)."""
        return self.air_density * self.coefficient * math.pi * radius**2 / (2.0 * mass)


#: The panel's "air drag" box: this project's choice, not a published figure (the simulation has no air):
#: C_d 0.47, the textbook value for a smooth sphere at a thrown ball's Reynolds number (about 10^4), and
#: room air, 1.2 kg/m^3. Its effect on the predictions: ``python -m jugglelib flights --drag`` (the
#: agreement with the drag-free simulation: apexes about 1 cm lower).
ROOM_AIR = Drag(coefficient=0.47, air_density=1.2)


def ballistic(position, velocity, times, gravity, drag_per_mass: float = 0.0) -> np.ndarray:
    """Ball centre (len(times), 3) m at ``times`` (s after release, >= 0) from ``position`` and ``velocity``.

    Without drag x(t) = x0 + v0 t + g t^2 / 2, exactly. With ``drag_per_mass`` k > 0 (1/m,
    :meth:`Drag.per_mass`) the ODE x'' = g - k |x'| x' is integrated by classic Runge-Kutta on a 5 ms grid
    and interpolated to ``times`` by cubic Hermite polynomials through the grid's positions and velocities.
    """
    x0 = float_array(position, "position", shape=(3,), error=FlightError)
    v0 = float_array(velocity, "velocity", shape=(3,), error=FlightError)
    g = float_array(gravity, "gravity", shape=(3,), error=FlightError)
    t = float_array(times, "times", shape=(None,), error=FlightError)
    if np.any(t < 0.0):
        raise FlightError(f"times must be >= 0 s after the release, got {t.min()!r}")
    k = (
        0.0
        if drag_per_mass == 0.0
        else positive(drag_per_mass, "drag_per_mass", unit="1/m", error=FlightError)
    )
    return _Path(x0, v0, g, k, float(t.max(initial=0.0)))(t)


class _Path:
    """A ball's free flight from (x0, v0): positions at times after the release (see :func:`ballistic`)."""

    STEP = 0.005  # s, the Runge-Kutta grid with drag

    def __init__(self, x0: np.ndarray, v0: np.ndarray, g: np.ndarray, k: float, until: float = MAX_FLIGHT):
        self.x0, self.v0, self.g, self.k = x0, v0, g, k
        if k > 0.0:
            self.xs, self.vs = self._integrate(int(math.ceil(until / self.STEP)) + 2)

    def _integrate(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities on the grid t_i = i STEP, i < n (plain floats: fast)."""
        h, k = self.STEP, self.k
        gx, gy, gz = map(float, self.g)
        x, y, z = map(float, self.x0)
        u, v, w = map(float, self.v0)
        xs, vs = [(x, y, z)], [(u, v, w)]
        for _ in range(n - 1):
            d = k * math.sqrt(u * u + v * v + w * w)
            au1, av1, aw1 = gx - d * u, gy - d * v, gz - d * w
            u2, v2, w2 = u + 0.5 * h * au1, v + 0.5 * h * av1, w + 0.5 * h * aw1
            d = k * math.sqrt(u2 * u2 + v2 * v2 + w2 * w2)
            au2, av2, aw2 = gx - d * u2, gy - d * v2, gz - d * w2
            u3, v3, w3 = u + 0.5 * h * au2, v + 0.5 * h * av2, w + 0.5 * h * aw2
            d = k * math.sqrt(u3 * u3 + v3 * v3 + w3 * w3)
            au3, av3, aw3 = gx - d * u3, gy - d * v3, gz - d * w3
            u4, v4, w4 = u + h * au3, v + h * av3, w + h * aw3
            d = k * math.sqrt(u4 * u4 + v4 * v4 + w4 * w4)
            au4, av4, aw4 = gx - d * u4, gy - d * v4, gz - d * w4
            x += h / 6.0 * (u + 2.0 * u2 + 2.0 * u3 + u4)
            y += h / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
            z += h / 6.0 * (w + 2.0 * w2 + 2.0 * w3 + w4)
            u += h / 6.0 * (au1 + 2.0 * au2 + 2.0 * au3 + au4)
            v += h / 6.0 * (av1 + 2.0 * av2 + 2.0 * av3 + av4)
            w += h / 6.0 * (aw1 + 2.0 * aw2 + 2.0 * aw3 + aw4)
            xs.append((x, y, z))
            vs.append((u, v, w))
        return np.array(xs), np.array(vs)

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)[:, None]
        if self.k == 0.0:
            return self.x0 + self.v0 * t + 0.5 * self.g * t**2
        h = self.STEP
        i = np.minimum((t[:, 0] / h).astype(np.intp), len(self.xs) - 2)
        s = t / h - i[:, None]
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        return h00 * self.xs[i] + h10 * h * self.vs[i] + h01 * self.xs[i + 1] + h11 * h * self.vs[i + 1]


# --------------------------------------------------------------------------------------------------
# The throw schedule of a pattern
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Throw:
    """One flight of the schedule: which ball, from which via point, and where it is to be caught.

    ``leave`` and ``catch`` index the time line of ``policy.via_points(n_cycles=2)``; ``leave`` is None for
    ball 2's drop from the launcher (released at t = 0).
    """

    ball: int  # 0: ball 1, 1: ball 2
    part: str  # "launcher", "stroke" or "cycle"
    leave: int | None  # via point (time-line index) where the throw's segment begins
    catch: int  # via point (time-line index) of the planned catch: where the ball's next throw begins
    leave_time: float  # s
    catch_time: float  # s

    @property
    def ball_name(self) -> str:
        return BALL_NAMES[self.ball]


def throw_schedule(policy: JugglingPolicy) -> tuple[Throw, ...]:
    """The flights of the stroke and the first cycle, in the order they begin.

    On the time line ``names, times, _ = policy.via_points(n_cycles=2)`` (index 0 the start, 1 the end of
    the hold, then the stroke's via points and two cycles), segment i leaves via point i. After the hold
    the segments alternate throw and swing: the throws leave via points 1, 3 (the stroke) and 5, 7 (the
    cycle), ball 1 and ball 2 in turn, and a ball thrown at via point i is caught at i + 4, where its next
    throw begins. Ball 2 falls from the launcher at t = 0 and is caught at via point 3, its first throw.
    """
    _, times, _ = policy.via_points(n_cycles=2)
    throws = [Throw(1, "launcher", None, 3, 0.0, float(times[3]))]
    for leave in (1, 3, 5, 7):
        ball = 0 if leave in (1, 5) else 1
        part = "stroke" if leave < 5 else "cycle"
        throws.append(Throw(ball, part, leave, leave + 4, float(times[leave]), float(times[leave + 4])))
    return tuple(sorted(throws, key=lambda throw: throw.leave_time))


# --------------------------------------------------------------------------------------------------
# Predictions
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Flight:
    """The predicted flight of one :class:`Throw` (arrays read-only; m, s, m/s, world frame).

    The landing is where the ball comes down through the height of the (moving, tracked) ball seat; the
    catch error compares it with where the seat is then (horizontal distance, m) and with when the
    catch was planned (:attr:`catch_delay`, s).
    """

    throw: Throw
    released: bool  # False: the funnel never let the ball go before its planned catch
    release_time: float
    release_position: np.ndarray  # (3,)
    release_velocity: np.ndarray  # (3,)
    apex_time: float
    apex: np.ndarray  # (3,)
    landing_time: float | None  # None: the ball does not come down to the funnel within the prediction
    landing: np.ndarray | None  # (3,) the ball centre at the landing
    seat_at_landing: np.ndarray | None  # (3,) the ball seat at the landing
    planned_catch: np.ndarray  # (3,) the ball seat at the planned catch time
    arc_times: np.ndarray  # (n,) s, samples of the flight for drawing, release to landing
    arc: np.ndarray  # (n, 3)

    @property
    def flight_time(self) -> float | None:
        """s from release to landing."""
        return None if self.landing_time is None else self.landing_time - self.release_time

    @property
    def catch_error(self) -> float | None:
        """Horizontal distance (m) of the ball from the ball seat as it comes down through the seat's height."""
        if self.landing is None:
            return None
        return float(np.hypot(*(self.landing - self.seat_at_landing)[:2]))

    @property
    def catch_delay(self) -> float | None:
        """Landing time minus planned catch time (s): > 0 the ball comes after its next throw began."""
        return None if self.landing_time is None else self.landing_time - self.throw.catch_time

    @property
    def verdict(self) -> str:
        """'in' (the whole ball within the opening), 'rim' (it meets the rim), 'out' or 'no release'."""
        if not self.released:
            return "no release"
        error = self.catch_error
        if error is None or error > RIM_RADIUS:
            return "out"
        return "in" if error <= CATCH_RADIUS else "rim"

    def describe(self) -> str:
        """One line: the throw, apex, flight time and catch error in mm and ms."""
        label = f"{self.throw.part} {self.throw.ball_name.replace('_', ' ')}"
        if not self.released:
            return f"{label}: not released before its planned catch"
        apex = f"apex {self.apex[2]:.2f} m"
        if self.landing is None:
            return f"{label}: released at {self.release_time:.3f} s, {apex}, never comes down to the funnel"
        return (
            f"{label}: {apex}, flight {self.flight_time:.3f} s, catch error {self.catch_error * 1000:.0f} mm "
            f"{self.catch_delay * 1000:+.0f} ms ({self.verdict})"
        )


@dataclass(frozen=True)
class FlightPrediction:
    """Every flight of the stroke and the first cycle, and the tracked ball-seat path they were made on."""

    flights: tuple[Flight, ...]
    seat_times: np.ndarray  # (T,) s
    seat_path: np.ndarray  # (T, 3) m, the ball seat of the tracked arm (held balls and catches included)


@dataclass
class _Ball:
    """Where a ball is during a prediction: 'held' (seated), 'riding' (on the faces) or 'flying'."""

    state: str
    step: int = 0  # flying: the release step; riding: the step of the last contact with the faces
    position: np.ndarray | None = None  # riding: now
    velocity: np.ndarray | None = None
    contact: tuple[np.ndarray, np.ndarray] | None = None  # riding: (position, velocity) at the last contact
    path: _Path | None = None  # flying: the free flight from the release


@dataclass
class _Record:
    """What a prediction found for one throw."""

    release: tuple[int, np.ndarray, np.ndarray, _Path] | None = None  # (step, position, velocity, flight)
    landing: tuple[float, np.ndarray, np.ndarray] | None = None  # (time, ball, seat)


class FlightModel:
    """The arm of the scene, alone, for fast predictions: :meth:`predict` maps a policy to its flights.

    ``variant``: the model variant predicted (:mod:`jugglelib.sim.variant`: its balls, launcher, inertials
    and PD, the controller of :attr:`jugglelib.sim.variant.Plant.controller`). Built once (the scene
    compiled without its balls, with the ball seat's sensors and a payload body for a held ball; about
    50 ms) and reused; not thread-safe (one :class:`mujoco.MjData`).
    """

    WINDOW = 0.2  # s of arm motion rolled out at a time (the rest is redone after an event)

    def __init__(self, variant: ModelVariant = NOMINAL, *, ride: bool = True):
        self.ride = bool(
            ride
        )  # False: released where it leaves the seat (the ablation of the agreement table)
        self.variant = variant
        self.controller = plant(variant).controller
        spec = scene_spec(variant)
        scene = spec.compile()
        ball = mujoco.mj_name2id(scene, mujoco.mjtObj.mjOBJ_BODY, BALL_NAMES[0])
        self.ball_mass = float(scene.body_mass[ball])
        self.ball_radius = float(scene.geom_size[scene.body_geomadr[ball], 0])
        self.launcher = release_point(scene)
        for name in BALL_NAMES:
            spec.delete(spec.body(name))
        for sensor in list(spec.sensors):  # the scene's own sensors: replaced by the seat's below
            spec.delete(sensor)
        for geom in list(spec.geoms):  # no contacts, and no mass (the bodies' inertials are explicit)
            spec.delete(geom)
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        seat = spec.site(SEAT_SITE)
        payload = seat.parent.add_body(name=_PAYLOAD, pos=seat.pos, quat=seat.quat)
        payload.mass, payload.ipos, payload.explicitinertial = 0.0, [0.0, 0.0, 0.0], True
        for sensor in _SENSORS:
            spec.add_sensor(type=sensor, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=SEAT_SITE)
        self.model = spec.compile()
        if self.model.nq != 4 or self.model.nu != 4:
            raise ValueError("the scene without its balls must be the 4 arm joints and their 4 actuators")
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        self.gravity = np.array(self.model.opt.gravity, dtype=float)
        self._payload = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, _PAYLOAD)
        self._seat = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, SEAT_SITE)
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        alpha = funnel.half_angle()
        #: The ball-centre cone: sin, cos of the faces' half-angle and the height above the seat (m) where
        #: the faces end. A centre at height h above the seat, rho from the axis, touches no face while
        #: rho <= h tan(alpha); its contact point lies R sin(alpha) below it, so the faces (ending at the
        #: rim) hold it up to h = rim - seat + R sin(alpha).
        self.cone = (
            math.sin(alpha),
            math.cos(alpha),
            funnel.rim_height() - funnel.SEAT_HEIGHT + self.ball_radius * math.sin(alpha),
        )

    # ---- the arm ---------------------------------------------------------------------------------

    def _roll(self, state: np.ndarray, control: np.ndarray, held: int):
        """Roll the arm from ``state`` under ``control`` (steps, 4) with ``held`` balls seated.

        Returns (states, sensordata): ``sensordata[i]`` at the start's time + i dt, ``states[i]`` at + (i + 1) dt.
        """
        self._set_payload(held)
        states, sensors = mujoco.rollout.rollout(self.model, self.data, state[None], control[None])
        return states[0], sensors[0]

    def _set_payload(self, balls: int) -> None:
        mass = balls * self.ball_mass
        self.model.body_mass[self._payload] = mass
        self.model.body_inertia[self._payload] = 0.4 * mass * self.ball_radius**2  # solid sphere

    def _catch_impulse(self, state: np.ndarray, ball_velocity: np.ndarray, held: int) -> np.ndarray:
        """The arm's state right after catching a ball moving at ``ball_velocity`` (inelastic impact).

        Momentum: (M + m J^T J) qd+ = M qd- + m J^T v_ball, i.e. qd+ = qd- + M'^-1 m J^T (v_ball - J qd-)
        with M' the mass matrix including the caught ball (the payload) and J the seat's Jacobian.
        """
        model, data = self.model, self.data
        self._set_payload(held)
        mujoco.mj_setState(model, data, state, self._spec)
        mujoco.mj_forward(model, data)
        jac = np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jac, None, self._seat)
        mass = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, mass)
        relative = ball_velocity - jac @ data.qvel
        data.qvel[:] = data.qvel + np.linalg.solve(mass, self.ball_mass * jac.T @ relative)
        out = np.empty_like(state)
        mujoco.mj_getState(model, data, out, self._spec)
        return out

    # ---- the ball and the funnel -----------------------------------------------------------------

    def _first_shed(self, sensors: np.ndarray, start: int, stop: int) -> int | None:
        """First step in [start, stop) at which the faces cannot hold the seated ball (the cone rule):
        f . n < tan(alpha) |f - (f . n) n| with f / m = a_seat - g and n the funnel axis."""
        sin_a, cos_a, _ = self.cone
        need = sensors[start:stop, 12:15] - self.gravity
        axis = sensors[start:stop, 6:9]
        along = np.einsum("ij,ij->i", need, axis)
        across = np.linalg.norm(need - along[:, None] * axis, axis=1)
        shed = np.flatnonzero(along * cos_a < sin_a * across)
        return None if shed.size == 0 else start + int(shed[0])

    def _ride(self, sensors: np.ndarray, ball: _Ball, start: int):
        """A riding ``ball`` on the moving faces through the piece, from its state at sensors[0] (step ``start``).

        Semi-implicit Euler at the simulation's step (v += g dt, x += v dt); where the centre has left the
        cone of allowed positions it goes back onto the cone (or the seat) and loses its velocity into the
        face relative to the face's own (frictionless, inelastic). Returns (positions, velocities, contacts,
        free): at each step of the piece the state and the last contact so far (step, position, velocity),
        and the piece step at which the ball is free (above the faces, or out of contact for
        ``FREE_STEPS``; its last contact then is the release), None while it is still in the funnel.
        (Plain floats: a few microseconds a step.)
        """
        last = (ball.step, *ball.contact)
        if not self.ride:
            return np.array([ball.position]), np.array([ball.velocity]), [last], 0
        sin_a, cos_a, top = self.cone
        tan_a = sin_a / cos_a
        dt = self.dt
        gx, gy, gz = (float(c) * dt for c in self.gravity)
        rows = sensors[:, 0:9].tolist()
        x, y, z = map(float, ball.position)
        u, v, w = map(float, ball.velocity)
        xs, vs, contacts = [(x, y, z)], [(u, v, w)], [last]
        for k in range(len(rows) - 1):
            u, v, w = u + gx, v + gy, w + gz
            x, y, z = x + u * dt, y + v * dt, z + w * dt
            px, py, pz, ax, ay, az, nx, ny, nz = rows[k + 1]
            bx, by, bz = ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax  # y axis = z x x
            dx, dy, dz = x - px, y - py, z - pz
            lx, ly, h = dx * ax + dy * ay + dz * az, dx * bx + dy * by + dz * bz, dx * nx + dy * ny + dz * nz
            rho = math.hypot(lx, ly)
            if h > top or (rho <= h * tan_a and start + k + 1 - last[0] >= FREE_STEPS):
                return np.array(xs), np.array(vs), contacts, k
            if rho > h * tan_a:  # into a face: back onto the cone's surface, or onto the seat
                s = rho * sin_a + h * cos_a
                if s <= 0.0:
                    ox = oy = oz = 0.0
                else:
                    ox, oy, oz = lx * (s * sin_a / rho), ly * (s * sin_a / rho), s * cos_a
                tx = px + ox * ax + oy * bx + oz * nx
                ty = py + ox * ay + oy * by + oz * ny
                tz = pz + ox * az + oy * bz + oz * nz
                qx, qy, qz, cx, cy, cz, mx, my, mz = rows[k]  # the same point of the funnel a step before
                ex, ey, ez = my * cz - mz * cy, mz * cx - mx * cz, mx * cy - my * cx
                fx = (tx - (qx + ox * cx + oy * ex + oz * mx)) / dt
                fy = (ty - (qy + ox * cy + oy * ey + oz * my)) / dt
                fz = (tz - (qz + ox * cz + oy * ez + oz * mz)) / dt
                sx, sy, sz = tx - x, ty - y, tz - z
                norm = math.sqrt(sx * sx + sy * sy + sz * sz)
                if norm > 0.0:
                    sx, sy, sz = sx / norm, sy / norm, sz / norm
                    into = (u - fx) * sx + (v - fy) * sy + (w - fz) * sz
                    if into < 0.0:
                        u, v, w = u - into * sx, v - into * sy, w - into * sz
                x, y, z = tx, ty, tz
                last = (start + k + 1, np.array([x, y, z]), np.array([u, v, w]))
            xs.append((x, y, z))
            vs.append((u, v, w))
            contacts.append(last)
        return np.array(xs), np.array(vs), contacts, None

    def _impact(self, sensors: np.ndarray, since: int, ball: _Ball):
        """(piece step, time before it, ball, seat, ball velocity) where a ball in flight for ``since``
        steps at sensors[0] comes down through the seat's height; None if not within the piece."""
        dt = self.dt
        t = (since + np.arange(len(sensors))) * dt
        centres = ball.path(np.maximum(t, 0.0))
        z = centres[:, 2]
        below = np.flatnonzero(z[1:] <= sensors[1:, 2]) + 1
        below = below[(t[below] > 0) & (z[below] < z[below - 1])]  # falling through
        if below.size == 0:
            return None
        i = int(below[0])
        gap_before, gap = z[i - 1] - sensors[i - 1, 2], z[i] - sensors[i, 2]
        w = gap_before / (gap_before - gap)  # the crossing, between steps i - 1 and i
        landing = centres[i - 1] + w * (centres[i] - centres[i - 1])
        seat = sensors[i - 1, 0:3] + w * (sensors[i, 0:3] - sensors[i - 1, 0:3])
        return i, (1.0 - w) * dt, landing, seat, (centres[i] - centres[i - 1]) / dt

    # ---- the prediction --------------------------------------------------------------------------

    def predict(self, policy: JugglingPolicy, *, drag: Drag | None = None) -> FlightPrediction:
        """Every flight of :func:`throw_schedule` for ``policy``; see the module docstring for the model.

        Event by event: the arm is rolled out with the balls it holds as payload; a held ball whose throw
        has begun is shed by the first failure of the cone rule (the arm loses the payload: re-rolled from
        there) and rides the faces until it is free (the release); a flying ball lands where it comes down
        through the seat's height and is caught there, whatever the catch error (the impact on the arm:
        re-rolled from there).
        """
        if not isinstance(policy, JugglingPolicy):
            raise FlightError(f"policy must be a JugglingPolicy, got {type(policy).__name__}")
        if drag is not None and not isinstance(drag, Drag):
            raise FlightError(f"drag must be a jugglelib.sim.flight.Drag or None, got {type(drag).__name__}")
        k_drag = 0.0 if drag is None else drag.per_mass(self.ball_radius, self.ball_mass)
        schedule = throw_schedule(policy)
        dt = self.dt
        horizon = int(math.ceil((max(t.catch_time for t in schedule) + LATE_LANDING) / dt))
        window = int(round(self.WINDOW / dt))
        times = self.controller.reference_time(np.arange(horizon + window + 1) * dt)
        q_ref, qd_ref, _ = policy.reference(times)
        control = self.controller.controls(q_ref, qd_ref)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = policy.start_position
        state = np.empty(mujoco.mj_stateSize(self.model, self._spec))
        mujoco.mj_getState(self.model, self.data, state, self._spec)

        launcher = next(i for i, throw in enumerate(schedule) if throw.leave is None)
        records = {i: _Record() for i in range(len(schedule))}
        drop = _Path(self.launcher.copy(), np.zeros(3), self.gravity, k_drag)
        records[launcher].release = (0, self.launcher.copy(), np.zeros(3), drop)
        balls = {0: _Ball("held"), 1: _Ball("flying", 0, path=drop)}
        current = {1: launcher}  # ball -> the throw it is on
        pending = [i for i, throw in enumerate(schedule) if throw.leave is not None]
        seat = np.full((horizon + window + 1, 3), np.nan)
        k = 0
        while k < horizon:
            steps = min(window, horizon - k)
            held = sum(b.state == "held" for b in balls.values())
            states, sensors = self._roll(state, control[k : k + steps + 1], held)
            seat[k : k + steps + 1] = sensors[:, 0:3]
            cursor = 0  # events that leave the arm alone (a release, no throw) are taken in the same piece
            while True:
                event, rides = self._next_event(sensors, k, cursor, steps, balls, pending, schedule, k_drag)
                step = steps if event is None else event[0]
                for number, (xs, vs, contacts, _) in rides.items():  # the riding balls, at the event
                    ball = balls[number]
                    ball.position, ball.velocity = xs[step - cursor], vs[step - cursor]
                    ball.step, *contact = contacts[step - cursor]
                    ball.contact = tuple(contact)
                if event is None:
                    state, k = states[steps - 1], k + steps
                    break
                _, kind, number, what = event
                ball = balls[number]
                if kind == "release":  # from its last contact, maybe some steps before it was seen free
                    x_r, v_r = ball.contact
                    ball.state, ball.path = "flying", _Path(x_r.copy(), v_r.copy(), self.gravity, k_drag)
                    records[current[number]].release = (ball.step, x_r.copy(), v_r.copy(), ball.path)
                    cursor = step
                    continue
                if kind == "stuck":
                    pending.remove(what)
                    cursor = step
                    continue
                if step > 0:
                    state = states[step - 1]
                if kind == "shed":  # it rides from the seat, moving with it
                    ball.state, ball.step = "riding", k + step
                    ball.position, ball.velocity = sensors[step, 0:3].copy(), sensors[step, 9:12].copy()
                    ball.contact = (ball.position.copy(), ball.velocity.copy())
                    current[number] = what
                    pending.remove(what)
                else:  # "catch"
                    _, early, landing, seat_there, velocity = what
                    records[current.pop(number)].landing = ((k + step) * dt - early, landing, seat_there)
                    ball.state = "held"
                    held = sum(b.state == "held" for b in balls.values())
                    state = self._catch_impulse(state, velocity, held)
                seat[k + step + 1 :] = np.nan
                k += step
                break
        flights = tuple(
            self._flight(throw, records[i], seat[:horizon], k_drag) for i, throw in enumerate(schedule)
        )
        return FlightPrediction(flights, _frozen(np.arange(horizon) * dt), _frozen(seat[:horizon]))

    def _next_event(self, sensors, k, cursor, steps, balls, pending, schedule, k_drag):
        """The earliest event in piece steps [cursor, steps] and the rides of the riding balls from cursor.

        An event is (step, kind, ball, details) with kind 'catch', 'release', 'shed' or 'stuck'.
        """
        dt = self.dt
        piece = sensors[cursor : steps + 1]
        events, rides = [], {}
        for number, ball in balls.items():
            if ball.state == "flying":
                hit = self._impact(piece, k + cursor - ball.step, ball)
                if hit is not None:
                    events.append((cursor + hit[0], "catch", number, hit))
            elif ball.state == "riding":
                rides[number] = self._ride(piece, ball, k + cursor)
                if rides[number][3] is not None:
                    events.append((cursor + rides[number][3], "release", number, None))
        for i in pending:
            throw = schedule[i]
            first = max(cursor, int(round(throw.leave_time / dt)) - k)
            last = int(round(throw.catch_time / dt)) - k
            if balls[throw.ball].state != "held" or first > steps:
                continue
            shed = self._first_shed(sensors, first, min(last, steps) + 1)
            if shed is not None:
                events.append((shed, "shed", throw.ball, i))
            elif last <= steps:  # never shed before its planned catch: no throw
                events.append((max(last, first), "stuck", throw.ball, i))
        return (min(events, key=lambda event: event[0]) if events else None), rides

    def _flight(self, throw: Throw, record: _Record, seat: np.ndarray, k_drag: float) -> Flight:
        planned = seat[min(int(round(throw.catch_time / self.dt)), len(seat) - 1)]
        nowhere = _frozen(np.full(3, np.nan))
        if record.release is None:
            return Flight(
                throw, False, math.nan, nowhere, nowhere, math.nan, nowhere, None, None, None,
                _frozen(planned), _frozen(np.zeros(0)), _frozen(np.zeros((0, 3))),
            )  # fmt: skip
        k_r, x_r, v_r, path = record.release
        t_r = k_r * self.dt
        end = record.landing[0] - t_r if record.landing is not None else MAX_FLIGHT
        arc_t = np.linspace(0.0, end, 60)
        arc = path(arc_t)
        if k_drag == 0.0:
            t_apex = max(v_r[2], 0.0) / -self.gravity[2]
        else:  # on the 2 ms grid
            grid = np.arange(0.0, end, self.dt)
            t_apex = float(grid[int(np.argmax(path(grid)[:, 2]))])
        landing = record.landing
        return Flight(
            throw=throw,
            released=True,
            release_time=t_r,
            release_position=_frozen(x_r),
            release_velocity=_frozen(v_r),
            apex_time=t_r + t_apex,
            apex=_frozen(path(np.array([t_apex]))[0]),
            landing_time=None if landing is None else landing[0],
            landing=None if landing is None else _frozen(landing[1]),
            seat_at_landing=None if landing is None else _frozen(landing[2]),
            planned_catch=_frozen(planned),
            arc_times=_frozen(t_r + arc_t),
            arc=_frozen(arc),
        )


def _frozen(array) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


# --------------------------------------------------------------------------------------------------
# The check against the simulation
# --------------------------------------------------------------------------------------------------

#: Goals of the check (m): the predicted apex within 5 cm of the simulated ball's, the landing within 3 cm.
APEX_GOAL, LANDING_GOAL = 0.05, 0.03


@dataclass(frozen=True)
class Agreement:
    """A predicted flight against the same flight of the simulated ball (noise off); m, s.

    The simulated release is the first step of the ball's free flight (its position's second difference
    is exactly g, as in MuJoCo's Euler step without contact) after the throw's segment begins; its apex is
    the top of that free flight; its landing is where that free flight (continued ballistically past the
    funnel's first touch) comes down through the predicted seat height at the predicted landing time.
    """

    flight: Flight
    release_time: float  # s, simulated
    release_position: np.ndarray  # (3,)
    apex: np.ndarray  # (3,)
    landing: np.ndarray | None  # (3,)

    @property
    def release_error(self) -> tuple[float, float]:
        """(predicted - simulated release time (s), distance of the release points (m))."""
        return (
            self.flight.release_time - self.release_time,
            float(np.linalg.norm(self.flight.release_position - self.release_position)),
        )

    @property
    def apex_error(self) -> float:
        """Predicted minus simulated apex height (m)."""
        return float(self.flight.apex[2] - self.apex[2])

    @property
    def landing_error(self) -> float | None:
        """Distance (m) of the predicted landing from the simulated ball at the same height."""
        if self.landing is None or self.flight.landing is None:
            return None
        return float(np.linalg.norm(self.flight.landing - self.landing))

    @property
    def within_goals(self) -> bool:
        landing = self.landing_error
        return abs(self.apex_error) <= APEX_GOAL and landing is not None and landing <= LANDING_GOAL


def agreement(
    policy: JugglingPolicy, model: FlightModel | None = None, *, drag: Drag | None = None
) -> tuple[Agreement, ...]:
    """Each predicted flight of ``policy`` against a noise-free simulated rollout (on the model's variant).

    A flight is compared only where the simulation went as the prediction assumes: every flight that
    landed before its release was caught in the simulated funnel (the ball within 2 cm of the seat,
    :data:`jugglelib.reward.CATCH_DISTANCE`, within 0.3 s of its predicted landing). A dropped ball is
    not thrown again, and the arm moves differently once a catch did not happen.
    """
    from jugglelib.reward import CATCH_DISTANCE
    from jugglelib.sim.rollout import rollouts

    model = FlightModel() if model is None else model
    prediction = model.predict(policy, drag=drag)
    dt, g = model.dt, model.gravity
    duration = dt * math.ceil(prediction.seat_times[-1] / dt)
    options = {"noise": None, "variant": model.variant, "max_duration": duration, "record": True}
    recording = rollouts(policy, 1, **options).recording
    balls, seats = recording.balls[0], recording.seat[0]
    second = (balls[2:] - 2.0 * balls[1:-1] + balls[:-2]) / dt**2
    free = np.all(np.abs(second - g) < 1e-6, axis=-1)  # (T - 2, 2): x[j], x[j+1], x[j+2] on one parabola
    distance = np.linalg.norm(balls - seats[:, None], axis=-1)

    def caught(flight: Flight) -> bool:
        k = int(round(flight.landing_time / dt))
        window = distance[max(k - 25, 0) : k + 150, flight.throw.ball]
        return bool(np.any(window < CATCH_DISTANCE))

    rows = []
    for flight in prediction.flights:
        if not flight.released or flight.landing is None:
            continue
        before = [
            f
            for f in prediction.flights
            if f.landing_time is not None and f.landing_time < flight.release_time
        ]
        if not all(caught(f) for f in before):
            continue
        k0 = int(round(flight.throw.leave_time / dt))
        run = np.flatnonzero(free[k0:, flight.throw.ball])
        if run.size == 0:
            continue
        start = k0 + int(run[0])
        rest = free[start:, flight.throw.ball]
        stop = start + (int(np.argmin(rest)) if not rest.all() else len(rest))
        path = balls[start : stop + 2, flight.throw.ball]  # the free flight (two steps per parabola)
        last, velocity = path[-1], (path[-1] - path[-2]) / dt
        extension = ballistic(last, velocity, np.arange(1, int(MAX_FLIGHT / dt)) * dt, g)
        track = np.vstack([path, extension])
        times = (start + np.arange(len(track))) * dt
        height = np.interp(times, prediction.seat_times, prediction.seat_path[:, 2])
        top = int(np.argmax(track[:, 2]))
        cross = np.flatnonzero(track[top:, 2] <= height[top:])
        landing = None
        if cross.size and cross[0] > 0:
            i = top + int(cross[0])
            gap = track[i - 1 : i + 1, 2] - height[i - 1 : i + 1]
            landing = _frozen(track[i - 1] + gap[0] / (gap[0] - gap[1]) * (track[i] - track[i - 1]))
        rows.append(Agreement(flight, start * dt, _frozen(path[0]), _frozen(track[top]), landing))
    return tuple(rows)


def agreement_table(paths, model: FlightModel | None = None, *, drag: Drag | None = None) -> str:
    """The agreement of every pattern in ``paths`` as a markdown table (one row per compared flight)."""
    model = FlightModel() if model is None else model
    lines = [
        "| pattern | flight | release: time, place | apex height | landing | within goals |",
        "|---|---|---|---|---|---|",
    ]
    for path in paths:
        policy = JugglingPolicy.load(path)
        for row in agreement(policy, model, drag=drag):
            late, distance = row.release_error
            throw = row.flight.throw
            lines.append(
                f"| {policy.name or path.stem} | {throw.part} {throw.ball_name.replace('_', ' ')} | "
                f"{late * 1000:+.0f} ms, {distance * 1000:.0f} mm | {row.apex_error * 100:+.1f} cm | "
                f"{row.landing_error * 100:.1f} cm | {'yes' if row.within_goals else 'no'} |"
            )
    return "\n".join(lines)
