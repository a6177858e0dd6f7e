"""Model variants: edits of the simulated setup applied before it runs, for robustness studies.

The nominal setup is the model of ``assets/wam4/`` (its README derives every figure) with the controller of
:mod:`jugglelib.sim.rollout`. A :class:`ModelVariant` is a name and a tuple of :class:`Edit` s; each edit
changes the model before it is compiled (:meth:`Edit.edit_model`, on a ``mujoco.MjSpec``), the
controller (:meth:`Edit.edit_controller`), or both. What a rollout runs on, the compiled model with its
layout and the controller, is a :class:`Plant`; :func:`plant` builds it once per variant and keeps it
(the simulation's model cache is keyed on the variant).

========================  ===========================================  ======================================
edit (``kind``)           fields                                        changes
========================  ===========================================  ======================================
:class:`BallMass`         ``mass`` (kg, each ball; nominal 0.067)       the balls' geoms (and inertias)
:class:`BallRadius`       ``radius`` (m, each ball; nominal 0.0375)     the balls' size (inertia, seating)
:class:`PDGains`          ``kp_scale``, ``kd_scale`` (per joint or one)  the actuators' PD terms (and so ctrl)
:class:`ControlDelay`     ``delay`` (s)                                 the controller: q_ref(t - delay)
:class:`InertialReading`  ``reading`` ("a" nominal, "b" the lab's)      the arm's and funnel's inertials
:class:`FunnelFriction`   ``mu`` (1), ``condim`` (3, 4 or 6)            the ball-funnel contact
:class:`LauncherBias`     ``offset`` (m, x y z)                         ball 2's release point
:class:`JointFriction`    ``damping`` (N m s/rad), ``coulomb`` (N m)    the joints' passive forces
========================  ===========================================  ======================================

The study's named variants, built from these edits, are one table: :mod:`jugglelib.sim.catalogue`.

The controller reads its gains from the compiled model (ctrl = Kp q_ref + Kd qd_ref with the actuators'
bias -Kp q - Kd qd), so an edit of the actuators' gains changes feedback and feed-forward alike. A control
delay is not a model edit: the reference reaches the joint controller ``delay`` seconds late (the PD itself
runs on fresh joint readings, as in the WAM's own 500 Hz loop); any delay >= 0 s works, the references
are continuous in time. Ball 1 is seated by the compiled model's ball radius (:attr:`Plant.ball_radius`)
and ball 2 released at the compiled model's release point, so edits of the balls' size or of ball 2's
body position are seen by the initial state.

A variant is a research setting: pass it to the rollouts (``variant=``), to
:class:`jugglelib.learning.LearnConfig`, the experiments and the pattern search, or as a JSON file to the
command line (``python -m jugglelib learn --variant FILE``)::

    {"name": "pd_gains_-20%", "edits": [{"kind": "pd_gains", "kp_scale": 0.8, "kd_scale": 0.8}]}

A new edit subclasses :class:`Edit` as a frozen dataclass with a ``kind`` and its fields (units in the
docstring; numbers or tuples, so that a variant stays hashable); defining the class registers it, so
variant files and run folders can name it.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import Any, ClassVar

import mujoco
import numpy as np

from jugglelib import validate
from jugglelib.io import read_json
from jugglelib.kinds import Kinds
from jugglelib.sim.model import (
    BALL_NAMES,
    SCENE_PATH,
    Controller,
    Layout,
    controller_of,
    layout,
    release_point,
)
from jugglelib.validate import InputError
from jugglelib.wam import JOINT_NAMES, N_JOINTS

__all__ = [
    "ARM_BODIES",
    "EDITS",
    "LAB_INERTIALS",
    "NOMINAL",
    "BallMass",
    "BallRadius",
    "ControlDelay",
    "Controller",
    "Edit",
    "FunnelFriction",
    "InertialReading",
    "JointFriction",
    "LauncherBias",
    "ModelVariant",
    "PDGains",
    "Plant",
    "VariantError",
    "plant",
    "scene_spec",
]


class VariantError(InputError):
    """A model variant that cannot be read or applied (unknown edit, bad field)."""


#: every edit class by its ``kind``, filled in as the classes are defined
EDITS: Kinds[Edit] = Kinds("model edit", VariantError)


@dataclasses.dataclass(frozen=True)
class Edit:
    """One change of the simulated setup; subclasses override one or both hooks."""

    kind: ClassVar[str]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        EDITS.register(cls)

    def edit_model(self, spec: mujoco.MjSpec) -> None:
        """Change the model's specification in place before it is compiled (default: nothing)."""

    def edit_controller(self, controller: Controller) -> Controller:
        """The controller with this edit (default: unchanged)."""
        return controller

    def to_dict(self) -> dict[str, Any]:
        return EDITS.to_dict(self)


def _per_joint(value: Any, name: str) -> tuple[float, ...]:
    """A factor per joint (JOINT_NAMES order) from one number or four, each finite and > 0."""
    values = [value] * N_JOINTS if validate.is_number(value) else value
    array = validate.float_array(values, name, shape=(N_JOINTS,), error=VariantError)
    return tuple(
        validate.positive(x, f"{name}[{j}]", error=VariantError) for j, x in enumerate(array.tolist())
    )


@dataclasses.dataclass(frozen=True)
class BallMass(Edit):
    """Both balls weigh ``mass`` kg (nominal 0.067 kg, the model's: 37.5 g of sand [ploeger2020, Sec. 5.1] in
    a hard shell, see ``assets/wam4/README.md``; +-20 % is 0.0536 and 0.0804 kg). Their inertias follow."""

    kind: ClassVar[str] = "ball_mass"
    mass: float

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "mass", validate.positive(self.mass, "ball_mass.mass", unit="kg", error=VariantError)
        )

    def edit_model(self, spec: mujoco.MjSpec) -> None:
        for name in BALL_NAMES:
            spec.geom(name).mass = self.mass


@dataclasses.dataclass(frozen=True)
class PDGains(Edit):
    """The PD gains scaled: Kp_j * ``kp_scale``, Kd_j * ``kd_scale`` (one number for every joint, or one per
    joint in JOINT_NAMES order); nominal Kp = (200, 300, 100, 100) N m/rad, Kd = (7, 15, 5, 2.5) N m s/rad
    (``assets/wam4.json``). Feedback and feed-forward change together (see the module docstring)."""

    kind: ClassVar[str] = "pd_gains"
    kp_scale: float | tuple[float, ...] = 1.0
    kd_scale: float | tuple[float, ...] = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp_scale", _per_joint(self.kp_scale, "pd_gains.kp_scale"))
        object.__setattr__(self, "kd_scale", _per_joint(self.kd_scale, "pd_gains.kd_scale"))

    def edit_model(self, spec: mujoco.MjSpec) -> None:
        for name, kp, kd in zip(JOINT_NAMES, self.kp_scale, self.kd_scale, strict=True):
            actuator = spec.actuator(name)
            bias = np.array(actuator.biasprm, dtype=float)
            bias[1] *= kp
            bias[2] *= kd
            actuator.biasprm = bias


@dataclasses.dataclass(frozen=True)
class ControlDelay(Edit):
    """The reference reaches the joint controller ``delay`` s late: ctrl_k uses q_ref(t_k - delay)
    (the robustness study's 2, 5 and 10 ms). The arm holds its start pose until then."""

    kind: ClassVar[str] = "control_delay"
    delay: float

    def __post_init__(self) -> None:
        delay = validate.number(self.delay, "control_delay.delay", minimum=0.0, unit="s", error=VariantError)
        object.__setattr__(self, "delay", delay)

    def edit_controller(self, controller: Controller) -> Controller:
        return dataclasses.replace(controller, delay=controller.delay + self.delay)


@dataclasses.dataclass(frozen=True)
class BallRadius(Edit):
    """Both balls have radius ``radius`` m (nominal 0.0375 m: the 75 mm ball [ploeger2020, Sec. 5.1];
    +-5 mm is 0.0325 and 0.0425 m). The mass stays (0.067 kg unless :class:`BallMass` changes it), the
    inertia follows the solid sphere, I = 2/5 m r^2 (kg m^2), and ball 1 is seated for the new radius
    (:func:`jugglelib.sim.funnel.seat_lift`): a bigger ball sits higher in the funnel."""

    kind: ClassVar[str] = "ball_radius"
    radius: float

    def __post_init__(self) -> None:
        radius = validate.number(
            self.radius, "ball_radius.radius", above=0.0, maximum=0.06, unit="m", error=VariantError
        )
        object.__setattr__(self, "radius", radius)

    def edit_model(self, spec: mujoco.MjSpec) -> None:
        for name in BALL_NAMES:
            size = np.array(spec.geom(name).size, dtype=float)
            size[0] = self.radius
            spec.geom(name).size = size


#: the bodies that carry the arm's and the funnel's inertials, base to tip
ARM_BODIES = ("shoulder_yaw", "shoulder_pitch", "upper_arm", "forearm", "funnel")

#: Reading (b) of the inertials: the lab's public MuJoCo model [ploeger2022] (github Drenderer/juggling_rewards,
#: ``robot_description/one_arm.xml``, commit 1f9e307e5d29bd687071ae0e33a485070698fd69), copied as it stands:
#: per body, mass (kg), centre of mass in the body frame (m) and ``fullinertia`` (Ixx, Iyy, Izz, Ixy, Ixz,
#: Iyz; kg m^2). Its body frames are this model's (``assets/wam4/README.md``: the chain is the lab's); its
#: ``wam/tool/cone_base`` is the ``funnel`` body here (its inertia repeats the forearm's, as in the file).
LAB_INERTIALS: dict[str, tuple[float, tuple[float, ...], tuple[float, ...]]] = {
    "shoulder_yaw": (
        10.76768767,
        (-0.00443422, 0.12189039, -0.00066489),
        (0.29486350, 0.11350017, 0.25065343, 0.00018711, -0.00795023, -0.00009311),
    ),
    "shoulder_pitch": (
        3.87493756,
        (-0.00236983, 0.03105614, 0.01542114),
        (0.02606840, 0.01472202, 0.01934814, -0.00001346, -0.00011701, 0.00003659),
    ),
    "upper_arm": (
        1.80228141,
        (-0.03825858, 0.20750770, 0.00003309),
        (0.13671601, 0.00588354, 0.13951371, -0.01680434, 0.00000510, -0.00000530),
    ),
    "forearm": (
        1.06513649,
        (0.01095471, -0.00002567, 0.14053900),
        (0.03952350, 0.04008214, 0.00210299, 0.00000189, 0.00003117, 0.00000131),
    ),
    "funnel": (
        0.315,
        (0.0, 0.01, 0.0),
        (0.03952350, 0.04008214, 0.00210299, 0.00000189, 0.00003117, 0.00000131),
    ),
}


@dataclasses.dataclass(frozen=True)
class InertialReading(Edit):
    """The arm's inertials by one of the two published readings (``assets/wam4/README.md``, "Inertials"):
    ``"a"``, Barrett's specification [barrett2008] converted into the body frames (the nominal model: no
    change), or ``"b"``, the lab's public MuJoCo model [ploeger2022] as it stands (:data:`LAB_INERTIALS`):
    the same masses, the upper arm's centre of mass 0.21 m behind the shoulder instead of 0.34 m out along
    the arm. Gravity compensation follows the model (g(q) of the edited inertials), so the controller
    compensates what it simulates; what changes is the arm's inertia and g(q): in the expert's start
    pose shoulder pitch needs about 4 N m instead of 15 N m (``tests/test_variants.py`` computes both
    by hand from the tables)."""

    kind: ClassVar[str] = "inertial_reading"
    reading: str

    def __post_init__(self) -> None:
        validate.one_of(self.reading, "inertial_reading.reading", ("a", "b"), error=VariantError)

    def edit_model(self, spec: mujoco.MjSpec) -> None:
        if self.reading == "a":
            return
        for name, (mass, com, inertia) in LAB_INERTIALS.items():
            body = spec.body(name)
            body.mass = mass
            body.ipos = com
            # principal moments and axes of the full inertia (what MuJoCo's compiler does with a
            # fullinertia; here explicitly, since a body may carry a diagonal inertia instead)
            ixx, iyy, izz, ixy, ixz, iyz = inertia
            moments, axes = np.linalg.eigh(np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))
            if np.linalg.det(axes) < 0:
                axes[:, 0] = -axes[:, 0]
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, axes.ravel())
            body.fullinertia = np.full(6, np.nan)
            body.inertia = moments
            body.iquat = quat
            body.explicitinertial = True


@dataclasses.dataclass(frozen=True)
class FunnelFriction(Edit):
    """The ball-funnel contact gets Coulomb friction ``mu`` (tangential |f_t| <= mu f_n) with ``condim``
    3 (sliding friction only; 4 and 6 add torsional and rolling friction of 0.005 and 0.0001, MuJoCo's
    defaults [mujoco-docs, XML Reference: geom]). The nominal contact is frictionless, ``condim="1"``, as
    the lab's model (``assets/wam4/README.md``, "Funnel"); this edit gives the funnel's collision boxes
    priority 2 over the balls' priority 1, so only ball-funnel contacts change (ball-ball and ball-arm
    stay frictionless). The study uses mu = 0.1 and 0.3 (the README's friction trials went up to 0.3)."""

    kind: ClassVar[str] = "funnel_friction"
    mu: float
    condim: int = 3

    def __post_init__(self) -> None:
        mu = validate.number(self.mu, "funnel_friction.mu", minimum=0.0, maximum=2.0, error=VariantError)
        object.__setattr__(self, "mu", mu)
        validate.one_of(self.condim, "funnel_friction.condim", (3, 4, 6), error=VariantError)

    def edit_model(self, spec: mujoco.MjSpec) -> None:
        wedges = [g for g in spec.geoms if g.name.startswith("funnel_wedge_")]
        if not wedges:
            raise VariantError("funnel_friction: the model has no funnel_wedge_* collision geoms")
        for geom in wedges:
            geom.priority = 2
            geom.condim = self.condim
            geom.friction = (self.mu, 0.005, 0.0001)


@dataclasses.dataclass(frozen=True)
class LauncherBias(Edit):
    """Ball 2 is released ``offset`` (x, y, z) m away from the calibrated release point (world frame,
    ``assets/wam4/README.md``, "Launcher"): a launcher that is off by a constant bias on top of the
    per-episode release noise (:class:`jugglelib.sim.NoiseModel`). Ball 2 falls from p_release + offset,
    so for a vertical drop its path is shifted by ``offset`` until it first touches the funnel. The study
    uses 1 and 2 cm in +x (world frame; one direction, this project's choice)."""

    kind: ClassVar[str] = "launcher_bias"
    offset: tuple[float, ...]

    def __post_init__(self) -> None:
        array = validate.float_array(self.offset, "launcher_bias.offset", shape=(3,), error=VariantError)
        if np.linalg.norm(array) > 0.2:
            raise VariantError(
                f"launcher_bias.offset must be at most 0.2 m long, got {np.linalg.norm(array):.3g} m"
            )
        object.__setattr__(self, "offset", tuple(array.tolist()))

    def edit_model(self, spec: mujoco.MjSpec) -> None:
        body = spec.body(BALL_NAMES[1])
        body.pos = np.asarray(body.pos, dtype=float) + self.offset


def _per_joint_level(value: Any, name: str, unit: str) -> tuple[float, ...]:
    """A level per joint (JOINT_NAMES order) from one number or four, each finite and >= 0."""
    values = [value] * N_JOINTS if validate.is_number(value) else value
    array = validate.float_array(values, name, shape=(N_JOINTS,), error=VariantError)
    return tuple(
        validate.number(x, f"{name}[{j}]", minimum=0.0, unit=unit, error=VariantError)
        for j, x in enumerate(array.tolist())
    )


@dataclasses.dataclass(frozen=True)
class JointFriction(Edit):
    """Joint friction the controller does not know of: viscous damping tau = -``damping`` qd (N m s/rad)
    and Coulomb friction of magnitude ``coulomb`` (N m) against the motion (MuJoCo's ``frictionloss``, a
    dry-friction constraint: |tau| <= coulomb, = coulomb while the joint slides), per joint in JOINT_NAMES
    order or one value for all. The nominal model has none (``assets/wam4/README.md``). A joint moving at
    qd dissipates P = damping qd^2 + coulomb |qd| (W). The study's levels are in
    :mod:`jugglelib.sim.catalogue` with their source."""

    kind: ClassVar[str] = "joint_friction"
    damping: float | tuple[float, ...] = 0.0
    coulomb: float | tuple[float, ...] = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "damping", _per_joint_level(self.damping, "joint_friction.damping", "N m s/rad")
        )
        object.__setattr__(self, "coulomb", _per_joint_level(self.coulomb, "joint_friction.coulomb", "N m"))

    def edit_model(self, spec: mujoco.MjSpec) -> None:
        for name, damping, coulomb in zip(JOINT_NAMES, self.damping, self.coulomb, strict=True):
            joint = spec.joint(name)
            levels = np.array(joint.damping, dtype=float, ndmin=1)
            levels[0] = damping
            joint.damping = levels if levels.size > 1 else float(damping)
            joint.frictionloss = coulomb


@dataclasses.dataclass(frozen=True)
class ModelVariant:
    """A named set of edits of the simulated setup, applied in order (see the module docstring)."""

    name: str = "nominal"
    edits: tuple[Edit, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise VariantError(f"variant name must be a non-empty string, got {self.name!r}")
        edits = tuple(self.edits) if isinstance(self.edits, (list, tuple)) else None
        if edits is None or not all(isinstance(edit, Edit) for edit in edits):
            raise VariantError(
                f"variant edits must be a list of jugglelib.sim.variant.Edit, got {self.edits!r}"
            )
        object.__setattr__(self, "edits", edits)

    def to_dict(self) -> dict[str, Any]:
        """``{"name": ..., "edits": [{"kind": ..., **fields}, ...]}``: what a run folder records."""
        return {"name": self.name, "edits": [edit.to_dict() for edit in self.edits]}

    @classmethod
    def from_dict(cls, data: Any) -> ModelVariant:
        """The variant a :meth:`to_dict` (or a JSON file's object) describes."""
        validate.fields(data, "variant", ("name", "edits"), required=("name", "edits"), error=VariantError)
        if not isinstance(data["edits"], list):
            raise VariantError(f"variant edits must be a list of edit objects, got {data['edits']!r}")
        return cls(data["name"], tuple(EDITS.from_dict(edit) for edit in data["edits"]))

    @classmethod
    def load(cls, path: str | os.PathLike) -> ModelVariant:
        """The variant of a JSON file."""
        return cls.from_dict(read_json(path, "model variant", VariantError))


NOMINAL = ModelVariant()


@dataclasses.dataclass(frozen=True, eq=False)
class Plant:
    """What a rollout runs on: the compiled model, its layout, ball 2's release point (m), the balls'
    radius (m) and the controller. Built by :func:`plant`; treat it as read-only."""

    model: mujoco.MjModel
    layout: Layout
    release: np.ndarray
    ball_radius: float
    controller: Controller


def scene_spec(variant: ModelVariant = NOMINAL) -> mujoco.MjSpec:
    """A fresh specification of the scene with ``variant``'s model edits applied (not compiled): what
    :func:`plant`, the feasibility checks (:mod:`jugglelib.sim.feasibility`) and the flight model
    (:mod:`jugglelib.sim.flight`) build their models from."""
    if not isinstance(variant, ModelVariant):
        raise VariantError(f"variant must be a jugglelib.sim.ModelVariant, got {type(variant).__name__}")
    spec = mujoco.MjSpec.from_file(str(SCENE_PATH))
    for edit in variant.edits:
        edit.edit_model(spec)
    return spec


@functools.cache
def plant(variant: ModelVariant = NOMINAL) -> Plant:
    """The :class:`Plant` of ``variant``, compiled once and kept (the cache is keyed on the variant)."""
    model = scene_spec(variant).compile()
    lay = layout(model)
    try:
        controller = controller_of(model)
    except ValueError as exc:
        raise VariantError(f"variant {variant.name!r}: {exc}") from exc
    for edit in variant.edits:
        controller = edit.edit_controller(controller)
    radius = float(model.geom_size[model.geom(BALL_NAMES[0]).id, 0])
    return Plant(model, lay, release_point(model), radius, controller)
