"""The robustness study's model variants: each one changes the physics it names, checked on the physics.

Every check compares a variant with the nominal model through a physical quantity (a gravity torque, a
tracking error, a contact force, a dissipated power, a trajectory), against a hand computation or an
ordering that the physics implies; none pins a snapshot number of a rollout.
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jugglelib import sim
from jugglelib.policy import JugglingPolicy
from jugglelib.sim import catalogue, funnel
from jugglelib.sim.noise import StartNoise
from jugglelib.sim.randomization import Factor, VariantDistribution
from jugglelib.sim.rollout import initial_qpos
from jugglelib.sim.variant import (
    ARM_BODIES,
    LAB_INERTIALS,
    NOMINAL,
    BallMass,
    BallRadius,
    ControlDelay,
    FunnelFriction,
    InertialReading,
    JointFriction,
    LauncherBias,
    ModelVariant,
    PDGains,
    VariantError,
    plant,
)
from jugglelib.wam import wam4

ROOT = Path(__file__).resolve().parents[1]
G = 9.81
EXPERT = JugglingPolicy.load(ROOT / "data" / "policies" / "expert.json")
JOINT_ANGLES = st.tuples(
    *[st.floats(lo, hi) for lo, hi in zip(wam4().position_lower, wam4().position_upper, strict=True)]
)


def _one(edit) -> ModelVariant:
    return ModelVariant(type(edit).kind, (edit,))


def _gravity(variant: ModelVariant, q) -> np.ndarray:
    setup = plant(variant)
    data = mujoco.MjData(setup.model)
    data.qpos[setup.layout.arm_qpos] = q
    mujoco.mj_forward(setup.model, data)
    return data.qfrc_gravcomp[setup.layout.arm_dof].copy(), data


def _gravity_by_hand(model, data, table, q) -> np.ndarray:
    """tau_j = sum over the bodies j moves of m_i g [a_j x (c_i - p_j)]_z, with c_i = x_i + R_i com_i from
    ``table`` (body -> (mass, com, inertia)) and the joint axes a_j through p_j (world frame)."""
    tau = np.zeros(4)
    coms = {
        name: data.xpos[model.body(name).id] + data.xmat[model.body(name).id].reshape(3, 3) @ np.array(com)
        for name, (_, com, _) in table.items()
    }
    for j, joint in enumerate(("shoulder_yaw", "shoulder_pitch", "shoulder_roll", "elbow")):
        jid = model.joint(joint).id
        axis, anchor = data.xaxis[jid], data.xanchor[jid]
        for name in ARM_BODIES[j:]:
            tau[j] += table[name][0] * G * np.cross(axis, coms[name] - anchor)[2]
    return tau


@settings(max_examples=20, deadline=None)
@given(JOINT_ANGLES)
def test_reading_b_has_the_lab_models_gravity_torque(q):
    b = _one(InertialReading("b"))
    tau_b, data = _gravity(b, q)
    model = plant(b).model
    np.testing.assert_allclose(tau_b, _gravity_by_hand(model, data, LAB_INERTIALS, q), atol=1e-6)
    masses = [model.body_mass[model.body(name).id] for name in ARM_BODIES]
    np.testing.assert_allclose(masses, [LAB_INERTIALS[name][0] for name in ARM_BODIES])


def test_reading_b_changes_the_shoulder_pitch_gravity_torque_of_the_juggling_pose():
    """Reading (a) about 15 N m, (b) about 4 N m in the expert's start pose (the two readings' figures)."""
    q = EXPERT.start_position
    tau_a, _ = _gravity(NOMINAL, q)
    tau_b, _ = _gravity(_one(InertialReading("b")), q)
    assert 14.0 < abs(tau_a[1]) < 17.0 and 3.0 < abs(tau_b[1]) < 6.0
    np.testing.assert_array_equal(_gravity(_one(InertialReading("a")), q)[0], tau_a)  # (a) is the nominal


def _tracking_error(variant: ModelVariant) -> float:
    result = sim.rollouts([EXPERT], noise=None, max_duration=0.5, nthread=1, record=True, variant=variant)
    q_ref, _, _ = EXPERT.reference(result.recording.time)
    return float(np.sqrt(np.mean((result.recording.arm_q[0] - q_ref) ** 2)))


def test_pd_gains_change_the_tracking_error_in_order():
    soft, nominal, stiff = (_tracking_error(_one(PDGains(k, k))) for k in (0.8, 1.0, 1.2))
    assert soft > nominal > stiff


def test_a_control_delay_delays_the_arm():
    """Before ball 2 arrives (it falls from 2.7 m for about 0.55 s), the delayed arm is the nominal arm
    5 steps (10 ms) later: the shift that best aligns the two trajectories is the delay."""
    delay_steps = 5
    common = dict(noise=None, max_duration=0.4, nthread=1, record=True)
    on_time = sim.rollouts([EXPERT], **common).recording.arm_q[0]
    late = sim.rollouts([EXPERT], variant=_one(ControlDelay(0.002 * delay_steps)), **common).recording.arm_q[
        0
    ]
    misfit = [np.abs(late[s:] - on_time[: len(on_time) - s]).max() for s in range(12)]
    assert int(np.argmin(misfit)) == delay_steps


def _settled(variant: ModelVariant, seconds: float = 0.3):
    """The arm held at the expert's start pose by its PD, ball 1 seated, after ``seconds`` s (ball 2 is
    still falling far above). Returns the model, the data and the contacts of ball 1."""
    setup = plant(variant)
    model, lay = setup.model, setup.layout
    data = mujoco.MjData(model)
    start = np.array([EXPERT.start_position])
    data.qpos[:] = initial_qpos(start, StartNoise(np.zeros((1, 3)), np.zeros(1), np.zeros((1, 2))), variant)[
        0
    ]
    data.ctrl[lay.actuators] = setup.controller.kp * EXPERT.start_position
    for _ in range(round(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    ball = model.geom("ball_1").id
    contacts = [i for i in range(data.ncon) if ball in (data.contact[i].geom1, data.contact[i].geom2)]
    return model, data, contacts


def _contact_forces(model, data, contacts) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per contact: (force in the contact frame (normal, t1, t2), the world force on ball 1)."""
    ball = model.geom("ball_1").id
    out = []
    for i in contacts:
        local = np.zeros(6)
        mujoco.mj_contactForce(model, data, i, local)
        frame = data.contact[i].frame.reshape(3, 3)  # rows: normal, tangent 1, tangent 2 (geom1 -> geom2)
        world = frame.T @ local[:3]
        out.append((local[:3], world if data.contact[i].geom2 == ball else -world))
    return out


@pytest.mark.parametrize("mass", [0.0536, 0.067, 0.0804])
def test_the_funnel_carries_the_balls_weight(mass):
    """At rest in the held funnel, the contact forces on ball 1 add up to its weight m g."""
    model, data, contacts = _settled(_one(BallMass(mass)))
    assert contacts
    total = sum(world for _, world in _contact_forces(model, data, contacts))
    np.testing.assert_allclose(total, [0.0, 0.0, mass * G], atol=0.02 * mass * G)


def _sliding_ratios(variant: ModelVariant, speed: float = 0.3, steps: int = 5) -> np.ndarray:
    """Ball 1 at rest in the held funnel is pushed across it at ``speed`` m/s (along the funnel's x axis);
    per step, the largest |tangential| / normal force ratio over its contacts while it slides."""
    model, data, _ = _settled(variant)
    dof = model.jnt_dofadr[model.joint("ball_1").id]
    data.qvel[dof : dof + 3] += speed * data.xmat[model.body("funnel").id].reshape(3, 3)[:, 0]
    ball = model.geom("ball_1").id
    ratios = []
    for _ in range(steps):
        mujoco.mj_step(model, data)
        contacts = [i for i in range(data.ncon) if ball in (data.contact[i].geom1, data.contact[i].geom2)]
        forces = [local for local, _ in _contact_forces(model, data, contacts) if local[0] > 1e-6]
        ratios.append(max(np.linalg.norm(local[1:]) / local[0] for local in forces))
    return np.array(ratios)


def test_funnel_friction_opposes_a_sliding_ball_up_to_mu_times_the_normal_force():
    """Coulomb friction: a sliding contact carries a tangential force up to mu f_n (reached while it
    slides); the nominal contact has none."""
    assert np.all(_sliding_ratios(NOMINAL) == 0.0)
    for mu in (0.1, 0.3):
        ratios = _sliding_ratios(_one(FunnelFriction(mu)))
        assert np.all(ratios <= mu * (1 + 1e-6))
        assert ratios.max() == pytest.approx(mu, rel=1e-3)


def test_funnel_friction_keeps_the_resting_balls_weight_on_the_funnel():
    model, data, contacts = _settled(_one(FunnelFriction(0.3)))
    total = sum(world for _, world in _contact_forces(model, data, contacts))
    np.testing.assert_allclose(total, [0.0, 0.0, 0.067 * G], atol=0.02 * 0.067 * G)


@pytest.mark.parametrize("radius", [0.0325, 0.0425])
def test_a_ball_of_another_radius_has_its_inertia_and_seats_at_its_height(radius):
    setup = plant(_one(BallRadius(radius)))
    model = setup.model
    body = model.body("ball_1").id
    np.testing.assert_allclose(model.body_inertia[body], 0.4 * 0.067 * radius**2, rtol=1e-9)
    assert setup.ball_radius == radius
    model, data, _ = _settled(_one(BallRadius(radius)))
    seat = data.site_xpos[model.site("ball_seat").id]
    axis = data.xmat[model.body("funnel").id].reshape(3, 3)[:, 2]
    lift = (data.xpos[body] - seat) @ axis  # height of the centre above the seat along the funnel axis
    expected = funnel.seat_lift(np.zeros((1, 2)), radius=radius)[0] - funnel.seat_lift(np.zeros((1, 2)))[0]
    assert lift == pytest.approx(expected, abs=1e-3)  # the ball rests where a ball of its size touches


def test_a_launcher_bias_shifts_ball_2s_fall():
    offset = np.array([0.02, -0.01, 0.0])
    common = dict(noise=None, max_duration=0.3, nthread=1, record=True)
    nominal = sim.rollouts([EXPERT], **common).recording.balls[0, :, 1]
    biased = sim.rollouts([EXPERT], variant=_one(LauncherBias(tuple(offset))), **common).recording.balls[
        0, :, 1
    ]
    np.testing.assert_allclose(biased - nominal, np.tile(offset, (len(nominal), 1)), atol=1e-9)
    assert nominal[-1, 2] < nominal[0, 2] - 0.3  # it fell (and had not reached the funnel)


@settings(max_examples=12, deadline=None)
@given(
    st.integers(0, 3),
    st.floats(0.0, 2.0),
    st.floats(0.05, 3.0),
    st.floats(2.0, 6.0) | st.floats(-6.0, -2.0),
)
def test_joint_friction_dissipates_damping_qd2_plus_coulomb_abs_qd(joint, damping, coulomb, speed):
    """One joint sliding at qd (the others at rest, so no Coriolis force on it; the PD meets its reference,
    so the actuator adds only the gravity compensation): a viscous torque -b qd and a dry-friction force
    of magnitude c against the motion (too small to stop the joint in one step), so the power lost is
    b qd^2 + c |qd|. (The passive force is the damping alone: no springs, and gravity compensation goes
    through the actuators.)"""
    levels = np.array([0.5, 0.5, 0.25, 0.25]), np.array([1.0, 1.0, 0.5, 0.5])
    levels[0][joint], levels[1][joint] = damping, coulomb
    setup = plant(_one(JointFriction(tuple(levels[0]), tuple(levels[1]))))
    model, lay = setup.model, setup.layout
    data = mujoco.MjData(model)
    qd = np.zeros(4)
    qd[joint] = speed
    data.qpos[lay.arm_qpos] = EXPERT.start_position
    data.qvel[lay.arm_dof] = qd
    data.ctrl[lay.actuators] = setup.controller.kp * EXPERT.start_position + setup.controller.kd * qd
    mujoco.mj_forward(model, data)
    viscous = data.qfrc_passive[lay.arm_dof][joint]
    assert viscous == pytest.approx(-damping * speed, rel=1e-12, abs=1e-12)
    rows = np.flatnonzero(
        (data.efc_type == mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF) & (data.efc_id == lay.arm_dof[joint])
    )
    assert len(rows) == 1
    dry = data.efc_force[rows[0]]
    assert dry == pytest.approx(-np.sign(speed) * coulomb, rel=1e-6)
    power = -(viscous + dry) * speed
    assert power == pytest.approx(damping * speed**2 + coulomb * abs(speed), rel=1e-6)


def test_the_nominal_model_has_no_joint_friction():
    model = plant(NOMINAL).model
    assert not model.dof_damping.any() and not model.dof_frictionloss.any()


# ---- the catalogue -------------------------------------------------------------------------------------------


def test_every_catalogue_variant_compiles_round_trips_and_differs_from_nominal():
    nominal = plant(NOMINAL)
    assert list(catalogue.VARIANTS)[0] == "nominal"
    assert set(catalogue.HELD_OUT) < set(catalogue.VARIANTS)
    for name, variant in catalogue.VARIANTS.items():
        assert variant.name == name
        assert ModelVariant.from_dict(json.loads(json.dumps(variant.to_dict()))) == variant
        if name == "nominal":
            continue
        setup = plant(variant)
        changed = setup.controller.delay != nominal.controller.delay or any(
            not np.array_equal(getattr(setup.model, field), getattr(nominal.model, field))
            for field in (
                "body_mass",
                "body_ipos",
                "body_inertia",
                "actuator_biasprm",
                "geom_size",
                "geom_friction",
                "geom_condim",
                "qpos0",
                "dof_damping",
                "dof_frictionloss",
            )
        )
        assert changed, name


def test_bad_edits_name_the_field_value_and_limit():
    with pytest.raises(
        VariantError, match=r"ball_radius.radius must be a finite number > 0.0 and <= 0.06 \(m\), got 0.2"
    ):
        BallRadius(0.2)
    with pytest.raises(VariantError, match=r"inertial_reading.reading must be one of \['a', 'b'\], got 'c'"):
        InertialReading("c")
    with pytest.raises(VariantError, match=r"funnel_friction.condim must be one of \[3, 4, 6\], got 1"):
        FunnelFriction(0.1, condim=1)
    with pytest.raises(VariantError, match=r"launcher_bias.offset has shape \(2,\), expected \(3,\)"):
        LauncherBias((0.01, 0.0))
    with pytest.raises(
        VariantError, match=r"joint_friction.coulomb\[2\] must be a finite number >= 0.0 \(N m\), got -1.0"
    ):
        JointFriction(0.0, (1.0, 1.0, -1.0, 1.0))


# ---- the randomisation distribution ------------------------------------------------------------------------------


@given(st.integers(0, 2**32 - 1))
def test_draws_lie_in_their_ranges_and_repeat_with_the_seed(seed):
    first = catalogue.TRAINING.draw(np.random.default_rng(seed))
    again = catalogue.TRAINING.draw(np.random.default_rng(seed))
    assert json.dumps(first.to_dict()) == json.dumps(again.to_dict())
    for factor, edit in zip(catalogue.TRAINING.factors, first.edits, strict=True):
        data = edit.to_dict()
        for name, low, high in factor.uniform:
            values = np.atleast_1d(data[name])
            assert np.all((low <= values) & (values <= high)), (name, values)


def test_a_distribution_round_trips_and_names_bad_factors():
    data = json.loads(json.dumps(catalogue.TRAINING.to_dict()))
    assert VariantDistribution.from_dict(data) == catalogue.TRAINING
    fixed = Factor.from_dict(
        {"kind": "funnel_friction", "uniform": {"mu": [0.0, 0.2]}, "fixed": {"condim": 4}}
    )
    assert fixed.draw(np.random.default_rng(0)).condim == 4
    with pytest.raises(
        VariantError, match=r"factor 'ball_mass' field 'mass' high must be a finite number >= 0.1"
    ):
        Factor("ball_mass", (("mass", 0.1, 0.05),))
    with pytest.raises(VariantError, match=r"ball_mass.mass must be a finite number > 0 \(kg\), got -0.1"):
        Factor("ball_mass", (("mass", -0.1, 0.05),))
    with pytest.raises(VariantError, match=r"factor kind must be one of"):
        Factor("wind", ())
    with pytest.raises(VariantError, match=r"needs a numpy Generator"):
        catalogue.TRAINING.draw(0)
