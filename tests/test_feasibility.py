"""Torque and clearance checked before anything moves (jugglelib.sim.feasibility), against independent
computations, and refused by the robot server before it moves the arm."""

import dataclasses
import math

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from robot_helpers import serving

from jugglelib import safety
from jugglelib.policy import JugglingPolicy, demo_pattern
from jugglelib.robot import RobotClient, RolloutKey, UnsafeTrajectoryRefused
from jugglelib.robot.sim_backend import SimBackend
from jugglelib.sim import feasibility
from jugglelib.sim.model import HOME_KEY, controls, layout, load_model
from jugglelib.sim.variant import NOMINAL, BallMass, ModelVariant, PDGains, plant
from jugglelib.validate import InputError

POLICY = demo_pattern()


def table_pattern() -> JugglingPolicy:
    """The reference pattern with its second stroke via point folded down onto the table, slowly enough
    for the joint boxes (0.6 s segments)."""
    strokes = POLICY.stroke_positions.copy()
    strokes[1] = [0.0, 1.9, 0.0, 2.6]
    return dataclasses.replace(POLICY, stroke_positions=strokes, stroke_durations=np.full(4, 0.6))


def elbow_pattern() -> JugglingPolicy:
    """The reference pattern with a 0.8 rad elbow fold in 0.08 s segments: beyond the joint boxes'
    acceleration limit, and beyond the elbow's 60 N m."""
    strokes = POLICY.stroke_positions.copy()
    strokes[1] = POLICY.start_position + [0.0, 0.0, 0.0, 0.8]
    return dataclasses.replace(
        POLICY, stroke_positions=strokes, stroke_durations=np.array([0.4, 0.08, 0.08, 0.4])
    )


# ---- the shipped patterns, the figures -------------------------------------------------------------------


@pytest.mark.parametrize("name", ["expert", "hand_tuned"])
def test_the_shipped_patterns_are_feasible(name, policies_dir):
    policy = JugglingPolicy.load(policies_dir / f"{name}.json")
    report = feasibility.check(policy)
    assert report.ok, report.describe()
    assert np.all(report.torque_ratio() < 1.0) and report.clearance > report.limits.clearance_margin
    assert report.horizon == pytest.approx(policy.cycle_start_time + policy.period)


@pytest.fixture(scope="module")
def policies_dir(request):
    return request.config.rootpath / "data" / "policies"


@pytest.mark.parametrize(
    "variant",
    [NOMINAL, ModelVariant("heavy ball, soft PD", (BallMass(0.0804), PDGains(kp_scale=0.8, kd_scale=0.8)))],
    ids=lambda v: v.name,
)
def test_the_commanded_torque_is_what_the_scene_applies(policies_dir, variant):
    """An independent run: the full juggling scene of the model variant (ball 1 free in the funnel, ball 2
    kept out of reach), stepped by hand with the variant's controls; MuJoCo's applied torques match the
    check's commanded ones on that variant before the first throw (then ball 1 leaves the funnel and the
    scene carries less). So a run on a heavier ball or other gains is screened with its own torques."""
    policy = JugglingPolicy.load(policies_dir / "expert.json")
    model = plant(variant).model
    data = mujoco.MjData(model)
    lay = layout(model)
    mujoco.mj_resetDataKeyframe(model, data, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, HOME_KEY))
    np.testing.assert_allclose(data.qpos[lay.arm_qpos], policy.start_position)  # ball 1 on this pose's seat
    data.qpos[lay.ball_qpos[1] + 2] = 1000.0  # ball 2 far above: it never arrives
    mujoco.mj_forward(model, data)
    dt = model.opt.timestep
    t = np.arange(int(round(policy.cycle_start_time / dt))) * dt
    q_ref, qd_ref, _ = policy.reference(t)
    applied = np.empty((len(t), 4))
    for k, ctrl in enumerate(controls(q_ref, qd_ref, plant(variant).controller)):
        data.ctrl[lay.actuators] = ctrl
        mujoco.mj_forward(model, data)
        applied[k] = data.qfrc_actuator[lay.arm_dof]
        mujoco.mj_step(model, data)
    built, own = feasibility._shared(variant)
    _, commanded, _ = feasibility._commanded_torques(built, own, [policy])[0]
    # the seated ball is welded in the check, free (and frictionless) in the scene: their torques differ
    # by at most its inertial force, 0.067 kg [ploeger2022] (the variant's mass) x 8 g (the paper's peak
    # [ploeger2020]) x 1.1 m (its reach from the shoulder: 0.55 + 0.358 + 0.108 + 0.048 m up the chain
    # [ploeger2022]) = 5.8 N m (7.0 N m for 0.0804 kg)
    ball = plant(variant).model.body("ball_1").mass[0] * 8 * 9.81 * 1.1
    np.testing.assert_allclose(commanded[: len(t)], applied, atol=ball)
    assert abs(np.abs(commanded[: len(t)]).max() - np.abs(applied).max()) < ball


@settings(max_examples=10)
@given(step=hnp.arrays(float, 21, elements=st.floats(-0.05, 0.05)), k=st.integers(0, 400))
def test_the_exact_torque_is_the_inverse_of_forward_dynamics(step, k):
    """Applying the reported exact-tracking torque in forward dynamics gives the reference's acceleration."""
    policy = POLICY.from_vector(POLICY.to_vector() + step)
    _, q, qd, qdd = feasibility.segment_samples(policy, feasibility.SAMPLE_INTERVAL)
    k = k % len(q)
    built, data = feasibility._shared()
    model = built.model
    tau = feasibility._exact_torques(model, data, q[k : k + 1], qd[k : k + 1], qdd[k : k + 1])[0]
    data.qpos[:], data.qvel[:] = q[k], qd[k]
    data.ctrl[:] = controls(q[k], qd[k])  # the PD's force is zero here; its gravity compensation is not
    mujoco.mj_forward(model, data)
    data.qfrc_applied[:] = tau - data.qfrc_actuator
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.qacc, qdd[k], atol=1e-6 * (1 + np.abs(qdd[k]).max()))
    data.qfrc_applied[:] = 0.0


@settings(max_examples=5)
@given(q=hnp.arrays(float, (6, 4), elements=st.floats(-2.5, 2.5)))
def test_the_vectorised_kinematics_equal_mujocos(q):
    built, data = feasibility._shared()
    model = built.model
    geoms = np.arange(model.ngeom)
    xpos, xmat = feasibility.geom_poses(model, q, geoms)
    for k in range(len(q)):
        data.qpos[:] = q[k]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(xpos[k], data.geom_xpos, atol=1e-12)
        np.testing.assert_allclose(xmat[k].reshape(-1, 9), data.geom_xmat, atol=1e-12)


@settings(max_examples=5)
@given(step=hnp.arrays(float, 21, elements=st.floats(-0.1, 0.1)))
def test_coarser_samples_never_report_more_clearance(step):
    """The bound between samples is conservative: sampling 20 times more coarsely never finds more room."""
    policy = POLICY.from_vector(POLICY.to_vector() + step)
    fine = feasibility.check(policy, exact=False).clearance
    coarse = feasibility.check(policy, feasibility.FeasibilityLimits(sample_interval=0.1), exact=False)
    assert coarse.clearance <= fine + 1e-9


# ---- the two refusals of the issue --------------------------------------------------------------------------


def test_a_funnel_that_hits_the_table_is_named_with_the_time():
    policy = table_pattern()
    assert safety.check(policy, raise_on_violation=False).ok  # the joint boxes let it through
    report = feasibility.check(policy)
    assert not report.ok and report.clearance < 0 and report.clearance_bodies == ("funnel", "table")
    funnel = next(v for v in report.violations if v.bodies == ("funnel", "table"))
    stroke_2 = POLICY.hold + 1.2  # when the pattern reaches the folded via point
    assert funnel.quantity == "clearance" and 0.1 < funnel.time <= stroke_2
    assert "clearance between the funnel and the table" in funnel.describe() and "t = " in funnel.describe()
    # independently: at the reported deepest time a corner of the funnel's wedges is inside the table
    model = load_model()
    data = mujoco.MjData(model)
    lay = layout(model)
    data.qpos[lay.arm_qpos] = policy.reference([report.clearance_time])[0][0]
    mujoco.mj_kinematics(model, data)
    corners = (
        data.xpos[lay.funnel_body] + feasibility._hull_vertices() @ data.xmat[lay.funnel_body].reshape(3, 3).T
    )
    table = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "stand")
    low, high = data.geom_xpos[table] - model.geom_size[table], data.geom_xpos[table] + model.geom_size[table]
    inside = np.all((corners > low) & (corners < high), axis=1)  # the stand is an axis-aligned box
    assert inside.any()


def test_an_elbow_beyond_its_torque_limit_is_named_with_the_time():
    report = feasibility.check(elbow_pattern())
    elbow = next(v for v in report.violations if v.quantity == "torque" and v.joint == "elbow")
    assert elbow.value > elbow.limit == 60.0 and 0.5 <= elbow.time <= 0.66  # during the fold
    assert (
        f"elbow torque |{elbow.value:.4g}| N m exceeds the limit 60 N m at t = {elbow.time:.3f} s"
        in elbow.describe()
    )


def test_the_server_refuses_both_before_anything_moves():
    loose = dataclasses.replace(
        safety.Limits.default(), velocity=np.full(4, 30.0), acceleration=np.full(4, 3000.0)
    )
    with serving(SimBackend(speed=math.inf, noise=None), limits=loose) as server:
        with RobotClient(server.endpoints["endpoint"], name="session") as robot:
            robot.move_to(POLICY.start_position)
            before = robot.get_state()
            for policy, expected in (
                (elbow_pattern(), "elbow torque"),
                (table_pattern(), "clearance between the funnel and the table"),
            ):
                report = robot.validate(policy, 2.0)
                assert not report.safe and report.at_start
                assert any(expected in v and "at t = " in v for v in report.violations), report.violations
                assert report.feasibility["clearance_bodies"] and len(report.feasibility["torque_peak"]) == 4
                with pytest.raises(UnsafeTrajectoryRefused, match=expected):
                    robot.execute(policy, 2.0, RolloutKey.of(policy, 2.0, episode=0, index=len(expected)))
            after = robot.get_state()
            assert after.executions == before.executions and after.mode == "hold"
            np.testing.assert_array_equal(after.q, before.q)  # nothing moved
            assert robot.validate(POLICY, 2.0).ready  # and a feasible pattern is accepted


# ---- the screening and the settings ---------------------------------------------------------------------------


def test_the_refusal_hook_gives_the_reason_or_none():
    assert feasibility.refusal(POLICY) is None
    assert "clearance between the funnel and the table" in feasibility.refusal(table_pattern())


def test_the_screening_drops_infeasible_samples_with_their_reason():
    policies, reasons = feasibility.screen([POLICY, table_pattern(), None], ["", "", "unsafe: too fast"])
    assert policies[0] is POLICY and policies[1] is None and policies[2] is None
    assert reasons[0] == "" and "funnel and the table" in reasons[1] and reasons[2] == "unsafe: too fast"


@pytest.mark.parametrize(
    "settings, message",
    [
        ({"torque": [1.0, 2.0]}, "shape"),
        ({"torque": [1.0, 2.0, 3.0, 0.0]}, "must be > 0 N m"),
        ({"clearance_margin": -0.01}, "clearance_margin"),
        ({"sample_interval": True}, "sample_interval"),
    ],
)
def test_bad_limits_are_refused_naming_the_setting(settings, message):
    with pytest.raises(InputError, match=message):
        feasibility.FeasibilityLimits(**settings)


def test_the_check_stops_at_the_duration_that_will_run():
    """A stroke segment of 9e15 s (found by the protocol fuzzing) is checked only as far as the rollout runs."""
    expert = POLICY
    durations = expert.stroke_durations.copy()
    durations[0] = 9007199254740992.0
    slow = dataclasses.replace(expert, stroke_durations=durations)
    report = feasibility.check(slow, until=0.5)
    assert report.horizon == 0.5
    times = feasibility.segment_samples(slow, 0.005, until=0.5)[0]
    assert times.max() == pytest.approx(0.5) and len(times) < 200
    assert feasibility.horizon(expert) == feasibility.horizon(expert, until=1e9)
