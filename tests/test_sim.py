"""Tests of jugglelib.sim (rollouts, noise) and jugglelib.reward (the 0.6 m rule, the catch rule)."""

from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from jugglelib import reward, spline
from jugglelib.policy import JugglingPolicy
from jugglelib.safety import UnsafeTrajectoryError
from jugglelib.sim import (
    DEFAULT_NOISE,
    NoiseModel,
    NoiseModelError,
    RolloutInputError,
    UnsafeRolloutError,
    funnel,
    load_model,
    policies_from_vectors,
    rollouts,
    rollouts_of_parameters,
    simulate_references,
)
from jugglelib.sim import rollout as rollout_module
from jugglelib.sim.model import layout
from jugglelib.sim.noise import draw_starts, draw_torques, generators
from jugglelib.wam import wam4

EXPERT = Path(__file__).resolve().parents[1] / "data" / "policies" / "expert.json"
DT = wam4().control_dt


@pytest.fixture(scope="module")
def expert() -> JugglingPolicy:
    return JugglingPolicy.load(EXPERT)


def _segments(points, times, duration):
    """Zero-velocity cubic segments through (points, times), held at the last point; sampled every DT."""
    t = np.arange(round(duration / DT)) * DT
    q, qd = np.empty((len(t), 4)), np.empty((len(t), 4))
    for a, b, ta, tb in zip(points[:-1], points[1:], times[:-1], times[1:], strict=True):
        c = spline.hermite_coefficients(np.array(a), np.zeros(4), np.array(b), np.zeros(4), tb - ta)
        m = (t >= ta) & (t < tb)
        q[m], qd[m], _ = spline.evaluate(c[None], (t[m] - ta)[:, None])
    m = t >= times[-1]
    q[m], qd[m] = points[-1], 0.0
    return q, qd


HOME, HIGH = (-0.1, 1.12, 0.0, 1.28), (-0.1, 0.92, 0.0, 1.0)
# Throw ball 1 with a fast 0.1 s stroke up, then wait for ball 2 under the launcher: one catch, then ball 1
# comes down beside the funnel and the episode ends (a hand-made reference, not a juggling pattern).
THROW_AND_CATCH = _segments([HOME, HOME, HIGH, (0.09, 0.92, 0.0, 1.0)], [0.0, 0.1, 0.2, 0.4], 3.0)


# ---- the reward and the catch rule ------------------------------------------------------------------------


def test_reward_rule_is_the_papers_0_6_metres():
    assert reward.MIN_BALL_HEIGHT == 0.6
    assert (
        reward.juggling([0.6, 2.0])
        and not reward.juggling([0.59999, 2.0])
        and not reward.juggling([1.0, np.nan])
    )


@settings(max_examples=200)
@given(arrays(float, st.tuples(st.integers(1, 40), st.just(2)), elements=st.floats(0.0, 3.0)))
def test_duration_counts_the_leading_rewarded_steps(heights):
    k = reward.first_failure(heights)
    ok = np.all(heights >= reward.MIN_BALL_HEIGHT, axis=-1)
    assert np.all(ok[:k]) and (k == len(ok) or not ok[k])
    assert reward.juggling_duration(heights, DT) == pytest.approx(k * DT)
    assert 0.0 <= reward.juggling_duration(heights, DT) <= len(heights) * DT


@pytest.mark.parametrize(
    ("distances", "previous", "catches", "final"),
    [
        ([0.5, 0.2, 0.05, 0.01, 0.0], reward.AWAY, 1, reward.CAUGHT),  # falls in: one catch
        ([0.0, 0.05, 0.01, 0.06, 0.0], reward.CAUGHT, 0, reward.CAUGHT),  # sliding in the funnel: none
        ([0.0, 0.3, 0.05, 0.3, 0.01], reward.CAUGHT, 1, reward.CAUGHT),  # thrown and caught again
        ([0.0, 0.3, 0.0, 0.3, 0.0], reward.CAUGHT, 2, reward.CAUGHT),
        ([0.3, 0.05, 0.3], reward.AWAY, 0, reward.AWAY),  # brushes the rim only
    ],
)
def test_catch_rule_examples(distances, previous, catches, final):
    count, state = reward.count_catches(np.array(distances), np.int8(previous))
    assert count == catches and state == final


@settings(max_examples=200)
@given(
    arrays(float, st.integers(2, 60), elements=st.sampled_from([0.0, 0.01, 0.05, 0.09, 0.2, 1.0])),
    st.integers(0, 60),
    st.sampled_from([reward.CAUGHT, reward.AWAY]),
)
def test_catch_count_is_the_same_in_chunks(distances, split, previous):
    """Counting in two stretches with the carried class gives the one-stretch count (as the rollouts do)."""
    split = min(split, len(distances))
    whole, final = reward.count_catches(distances, np.int8(previous))
    first, middle = reward.count_catches(distances[:split], np.int8(previous))
    second, end = reward.count_catches(distances[split:], middle)
    assert first + second == whole and end == final
    # a catch needs an arrival within CATCH_DISTANCE after being beyond FLIGHT_DISTANCE
    assert whole <= np.sum(distances > reward.FLIGHT_DISTANCE) + (previous == reward.AWAY)


def test_catches_after_the_episode_end_do_not_count():
    d = np.array([0.5, 0.0, 0.5, 0.0])
    count, _ = reward.count_catches(d, np.int8(reward.AWAY), valid=np.array([True, True, False, False]))
    assert count == 1


# ---- noise model -------------------------------------------------------------------------------------------


def test_default_noise_does_not_drop_below_the_studied_figures():
    assert DEFAULT_NOISE.release_position_sigma >= 0.01
    assert DEFAULT_NOISE.release_time_sigma >= 0.005
    assert DEFAULT_NOISE.seat_sigma >= 0.003
    assert all(s > 0 for s in DEFAULT_NOISE.torque_sigma)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("release_position_sigma", -0.01),
        ("release_time_sigma", float("nan")),
        ("seat_sigma", "a"),
        ("torque_sigma", (1.0, 2.0)),
    ],
)
def test_bad_noise_settings_name_the_field(field, value):
    with pytest.raises(NoiseModelError, match=field):
        NoiseModel(**{field: value})


def test_each_rollouts_noise_depends_only_on_seed_and_index():
    three = draw_starts(DEFAULT_NOISE, generators(7, 3), np.full(3, 0.1))
    five = draw_starts(DEFAULT_NOISE, generators(7, 5), np.full(5, 0.1))
    np.testing.assert_array_equal(three.release_offset, five.release_offset[:3])
    np.testing.assert_array_equal(three.release_delay, five.release_delay[:3])
    other = draw_starts(DEFAULT_NOISE, generators(8, 3), np.full(3, 0.1))
    assert not np.array_equal(three.release_offset, other.release_offset)
    rngs_a, rngs_b = generators(7, 2), generators(7, 2)
    chunked = np.concatenate(
        [draw_torques(DEFAULT_NOISE, rngs_a, 10), draw_torques(DEFAULT_NOISE, rngs_a, 15)], axis=1
    )
    np.testing.assert_array_equal(chunked, draw_torques(DEFAULT_NOISE, rngs_b, 25))


def test_release_delay_is_clipped_to_the_hold():
    wild = NoiseModel(release_time_sigma=1.0)
    delay = draw_starts(wild, generators(0, 200), np.full(200, 0.1)).release_delay
    assert np.abs(delay).max() <= 0.1 and np.abs(delay).max() == 0.1


# ---- rollouts: input checks before anything runs -------------------------------------------------------


@pytest.fixture
def no_simulation(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("a simulation started despite bad input")

    monkeypatch.setattr(rollout_module, "simulate", fail)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n": 0, "seed": 1}, "n must be"),
        ({"n": 2.5, "seed": 1}, "n must be"),
        ({"n": 2}, "seed is required"),
        ({"n": 2, "seed": "x"}, "seed must be"),
        ({"n": 2, "seed": 1, "max_duration": 0.0}, "max_duration"),
        ({"n": 2, "seed": 1, "max_duration": 1.0001}, "max_duration"),
        ({"n": 2, "seed": 1, "max_duration": float("nan")}, "max_duration"),
        ({"n": 2, "seed": 1, "nthread": 0}, "nthread"),
        ({"n": 2, "seed": 1, "chunk_duration": -1.0}, "chunk_duration"),
        ({"n": 2, "seed": 1, "noise": {"seat_sigma": 0.0}}, "noise must be"),
    ],
)
def test_bad_rollout_options_are_refused(expert, no_simulation, kwargs, match):
    with pytest.raises(RolloutInputError, match=match):
        rollouts(expert, **kwargs)


def test_unsafe_policy_is_refused_by_index_before_any_simulation(expert, no_simulation):
    theta = expert.to_vector().copy()
    theta[1] += 1.0  # cycle throw pitch +1 rad in 0.1 s: far beyond the velocity limit
    batch = [expert, expert, expert.from_vector(theta)]
    with pytest.raises(UnsafeRolloutError, match="rollout 2") as info:
        rollouts(batch, seed=1)
    assert (
        isinstance(info.value, UnsafeTrajectoryError) and info.value.index == 2 and not info.value.report.ok
    )
    with pytest.raises(RolloutInputError, match="rollout 1: expected a JugglingPolicy"):
        rollouts([expert, "expert"], seed=1)
    with pytest.raises(RolloutInputError, match="only for a single policy"):
        rollouts([expert], 3, seed=1)
    with pytest.raises(RolloutInputError, match="empty"):
        rollouts([], seed=1)


def test_bad_parameter_batches_are_refused(expert, no_simulation):
    theta = expert.to_vector()
    with pytest.raises(RolloutInputError, match=r"shape \(N, 21\)"):
        rollouts_of_parameters(expert, theta, seed=1)  # one vector, not a batch
    with pytest.raises(RolloutInputError, match=r"shape \(N, 21\)"):
        policies_from_vectors(expert, np.zeros((3, 20)))
    bad = np.tile(theta, (3, 1))
    bad[1, 4] = np.nan
    with pytest.raises(
        RolloutInputError, match=r"rollout 1: parameter cycle\.catch\.shoulder_pitch \[rad\] must be finite"
    ):
        rollouts_of_parameters(expert, bad, seed=1)
    bad = np.tile(theta, (2, 1))
    bad[1, 15] = -0.2
    with pytest.raises(RolloutInputError, match="rollout 1: .*must be > 0"):
        rollouts_of_parameters(expert, bad, seed=1)
    assert np.array_equal(theta, expert.to_vector())  # inputs untouched


def test_bad_reference_arrays_are_refused(no_simulation):
    q, qd = THROW_AND_CATCH
    with pytest.raises(RolloutInputError, match="same shape"):
        simulate_references(q, qd[:-1], noise=None)
    with pytest.raises(RolloutInputError, match="shape"):
        simulate_references(q[:, :3], qd[:, :3], noise=None)
    nan = q.copy()
    nan[7, 2] = np.nan
    with pytest.raises(
        RolloutInputError, match=r"rollout 0: q_ref\[7\] of joint shoulder_roll must be finite"
    ):
        simulate_references(nan, qd, noise=None, max_duration=1.0)
    far = q.copy()
    far[9, 1] = 2.5
    with pytest.raises(
        RolloutInputError, match=r"q_ref\[9\] of joint shoulder_pitch is 2.5 rad, outside \[-2, 2\]"
    ):
        simulate_references(far, qd, noise=None, max_duration=1.0)
    with pytest.raises(RolloutInputError, match="fewer than"):
        simulate_references(q, qd, noise=None, max_duration=10.0)


# ---- rollouts: behaviour -----------------------------------------------------------------------------------


def test_rollout_matches_a_python_loop_of_the_same_controller(expert):
    """The native batch gives what a plain Python loop (reference, ctrl = Kp q_ref + Kd qd_ref, mj_step) gives."""
    spec = wam4()
    result = rollouts(expert, 1, noise=None, max_duration=0.8, record=True)
    model = load_model()
    lay = layout(model)
    data = mujoco.MjData(model)
    data.qpos[:] = rollout_module.initial_qpos(expert.start_position[None], result.noise)[0]
    b1, b2 = lay.ball_qpos
    balls = []
    for k in range(399):
        q_ref, qd_ref, _ = expert.reference(np.array([k * DT]))
        data.ctrl[lay.actuators] = spec.kp * q_ref[0] + spec.kd * qd_ref[0]
        mujoco.mj_step(model, data)  # now at t_{k+1}
        balls.append(np.concatenate([data.qpos[b1 : b1 + 3], data.qpos[b2 : b2 + 3]]))
    np.testing.assert_allclose(result.recording.balls[0, 1:400].reshape(399, 6), balls, rtol=0, atol=1e-12)


def test_results_do_not_depend_on_chunks_threads_or_batch(expert):
    kwargs = {"seed": 11, "max_duration": 1.0, "record": True}
    a = rollouts(expert, 3, chunk_duration=0.5, nthread=1, **kwargs)
    b = rollouts(expert, 3, chunk_duration=0.1, nthread=2, **kwargs)
    c = rollouts(expert, 1, **kwargs)
    np.testing.assert_array_equal(a.durations, b.durations)
    np.testing.assert_array_equal(a.catches, b.catches)
    for i in range(3):  # recordings end with the chunk in which a rollout stopped
        k = min(a.nstep[i], b.nstep[i])
        np.testing.assert_array_equal(a.recording.balls[i, :k], b.recording.balls[i, :k])
        np.testing.assert_array_equal(a.recording.arm_q[i, :k], b.recording.arm_q[i, :k])
    np.testing.assert_array_equal(a.recording.balls[:1], c.recording.balls)
    again = rollouts(expert, 3, **kwargs)
    np.testing.assert_array_equal(a.recording.balls, again.recording.balls)
    other = rollouts(expert, 3, **{**kwargs, "seed": 12})
    assert not np.array_equal(a.recording.balls[:, 0], other.recording.balls[:, 0])


def test_noise_none_is_deterministic_and_noise_varies_rollouts(expert):
    quiet = rollouts(expert, 2, noise=None, max_duration=0.4, record=True)
    np.testing.assert_array_equal(quiet.recording.balls[0], quiet.recording.balls[1])
    assert not quiet.noise.release_offset.any() and not quiet.noise.release_delay.any()
    noisy = rollouts(expert, 2, seed=3, max_duration=0.4, record=True)
    assert not np.array_equal(noisy.recording.arm_q[0], noisy.recording.arm_q[1])


def test_start_of_episode_noise_is_applied_as_documented(expert):
    result = rollouts(expert, 6, seed=5, max_duration=0.1, record=True)
    model = load_model()
    release = model.body("ball_2").pos
    np.testing.assert_allclose(
        result.recording.balls[:, 0, 1], release + result.noise.release_offset, atol=1e-12
    )
    # ball 1 starts off the seat by the drawn offset across the funnel, touching no face
    data = mujoco.MjData(model)
    lay = layout(model)
    data.qpos[lay.arm_qpos] = expert.start_position
    mujoco.mj_kinematics(model, data)
    R, origin = data.xmat[lay.funnel_body].reshape(3, 3), data.xpos[lay.funnel_body]
    local = (result.recording.balls[:, 0, 0] - origin) @ R
    np.testing.assert_allclose(local[:, :2], result.noise.seat_offset, atol=1e-12)
    clearance = funnel.face_clearance(local) - funnel.BALL_RADIUS
    assert np.all(clearance.min(axis=1) > -1e-12) and np.all(np.abs(clearance.min(axis=1)) < 1e-12)


def test_release_time_jitter_shifts_the_reference_clock(expert):
    """The reference is sampled at max(t_k + delta, 0) with delta the drawn release delay."""
    asked = []

    def reference(t):
        asked.append(t.copy())
        q, qd, _ = expert.reference(t)
        return q, qd

    result = rollout_module.simulate(
        [reference],
        expert.start_position[None],
        holds=[0.1],
        seed=2,
        noise=NoiseModel(release_time_sigma=0.01),
        max_duration=0.2,
    )
    delta = result.noise.release_delay[0]
    assert delta != 0.0
    np.testing.assert_allclose(
        np.concatenate(asked), np.maximum(np.arange(100) * DT + delta, 0.0), atol=1e-15
    )


def test_durations_and_catches_agree_with_the_recording():
    """A throw of ball 1 and a catch of ball 2: the chunked bookkeeping equals the rules on the whole recording."""
    q, qd = THROW_AND_CATCH
    result = simulate_references(q, qd, noise=None, max_duration=3.0, record=True, chunk_duration=0.25)
    rec = result.recording
    assert result.catches[0] == 1
    k = int(reward.first_failure(rec.balls[0, :, :, 2]))
    assert result.durations[0] == pytest.approx(k * DT) and 0.5 < result.durations[0] < 3.0
    distance = np.linalg.norm(rec.balls[0] - rec.seat[0][:, None], axis=-1)
    valid = np.arange(len(rec.time)) < k
    total = sum(
        reward.count_catches(distance[:, b], np.int8(s), valid)[0]
        for b, s in enumerate((reward.CAUGHT, reward.AWAY))
    )
    assert result.catches[0] == total
    # stopped within one chunk of the drop, and nothing recorded after that
    assert k <= result.nstep[0] < k + round(0.25 / DT) + 1
    assert (
        np.isnan(rec.balls[0, result.nstep[0] :]).all()
        and not np.isnan(rec.balls[0, : result.nstep[0]]).any()
    )


def test_a_dropped_ball_ends_the_rollout_early(expert):
    result = rollouts(expert, 2, seed=0, max_duration=10.0, chunk_duration=0.5)
    assert np.all(result.durations < result.max_duration)
    assert np.all(result.nstep * DT < result.durations + 0.5 + 1e-9) and np.all(
        result.nstep * DT >= result.durations
    )
    assert not result.success.any() and len(result) == 2
    with pytest.raises(ValueError):
        result.durations[0] = 1.0  # results are read-only


def test_a_seed_sequence_gives_the_same_noise_every_time_it_is_passed():
    """Spawning advances a SeedSequence; the simulation copies it, so common random numbers are easy."""
    from jugglelib.sim.noise import generators

    seed = np.random.SeedSequence(5)
    first = [g.normal() for g in generators(seed, 3)]
    second = [g.normal() for g in generators(seed, 3)]
    assert first == second and seed.n_children_spawned == 0
    rng = np.random.default_rng(5)
    assert [g.normal() for g in generators(rng, 3)] != [g.normal() for g in generators(rng, 3)]


def test_noise_streams_are_distinct():
    from jugglelib import seeds

    streams = {name: value for name, value in vars(seeds).items() if name.endswith("_STREAM")}
    assert {"NOISE_STREAM", "LEARNER_STREAM", "RANDOMIZATION_STREAM"} <= set(streams)
    assert len(set(streams.values())) == len(streams), streams
