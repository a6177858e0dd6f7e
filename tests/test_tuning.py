"""The tuning panel without a kernel: a slider change updates the policy, the report, the predicted flights,
the plots and the scene; undo and redo, compare, the camera, Simulate's time slider, Improve."""

import json
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_viz import no_leaks  # noqa: F401  (the leak guard fixture)

from jugglelib import learning, sim, tuning, viz
from jugglelib import policy as pol
from jugglelib.policy import FULL_PARAMETER_NAMES, MIRROR, JugglingPolicy
from jugglelib.safety import check
from jugglelib.sim import feasibility
from jugglelib.sim.model import ball_seat_frame
from jugglelib.tuning import DEFAULT_POLICY_DIR, FULL, SYMMETRIC, PanelError, TuningPanel, slider_specs
from jugglelib.tuning import improve as imp
from jugglelib.tuning import layout as layout_module
from jugglelib.tuning import panel as panel_module
from jugglelib.tuning.view import VIA_POINTS, via_point_position
from jugglelib.wam import JOINT_NAMES

pytestmark = pytest.mark.usefixtures("no_leaks")

EXPERT = JugglingPolicy.load(DEFAULT_POLICY_DIR / "expert.json")
HAND_TUNED = JugglingPolicy.load(DEFAULT_POLICY_DIR / "hand_tuned.json")


@pytest.fixture(scope="module")
def model():
    return sim.load_model()


@pytest.fixture
def policies(tmp_path):
    folder = tmp_path / "policies"
    folder.mkdir()
    for name in ("expert.json", "hand_tuned.json"):
        (folder / name).write_bytes((DEFAULT_POLICY_DIR / name).read_bytes())
    return folder


@pytest.fixture
def panel(model, policies):
    return TuningPanel(
        EXPERT, scene=viz.Scene(model, server=None), policy_dir=policies, n_rollouts=1, max_duration=1.0
    )


def pitch(panel):
    return panel.spec("throw_1", "shoulder_pitch")


# --------------------------------------------------------------------------------------------------
# Sliders and symmetry
# --------------------------------------------------------------------------------------------------


def test_one_slider_per_full_parameter_with_ranges_from_the_limits(panel):
    assert [spec.name for spec in panel.sliders] == list(FULL_PARAMETER_NAMES)
    limits = panel.limits
    for spec, slider in panel.sliders.items():
        if spec.quantity == "position":
            j = JOINT_NAMES.index(spec.joint)
            assert (slider.min, slider.max) == (limits.position_lower[j], limits.position_upper[j])
            assert slider.description == spec.joint
        elif spec.quantity == "velocity":
            assert slider.max == -slider.min == limits.velocity[JOINT_NAMES.index(spec.joint)]
        else:
            assert slider.min < limits.min_segment_duration < slider.max  # too-short durations can be shown
    assert panel.full_vector == pytest.approx(EXPERT.to_full_vector())
    assert [s.value for s in panel.sliders.values()] == list(EXPERT.to_full_vector())


def test_each_slider_edits_the_policy_field_of_its_place():
    """Independent of the names: setting entry i of the full vector changes exactly the field the spec names."""
    base = EXPERT.to_full_vector()
    fields = {"position": "positions", "velocity": "velocities", "duration": "durations"}
    for spec in slider_specs(tuning.panel.Limits.default()):
        full = base.copy()
        full[spec.index] += 0.25
        edited = EXPERT.from_full_vector(full)
        array = getattr(edited, f"{spec.part}_{fields[spec.quantity]}")
        original = getattr(EXPERT, f"{spec.part}_{fields[spec.quantity]}")
        points = pol.STROKE_POINTS if spec.part == "stroke" else pol.CYCLE_POINTS
        segments = pol.STROKE_SEGMENTS if spec.part == "stroke" else pol.CYCLE_SEGMENTS
        if spec.quantity == "duration":
            where = (segments.index(spec.point),)
        else:
            where = (points.index(spec.point), JOINT_NAMES.index(spec.joint))
        changed = np.argwhere(array != original)
        assert [tuple(c) for c in changed] == [where], spec.name


def test_setting_a_slider_updates_policy_flights_plots_and_scene(panel, model):
    before_image, before_updates = panel.plot.value, panel.updates
    before_arcs = panel.scene.points["flights_arcs"][0].copy()
    panel.slider("throw_1", "shoulder_pitch").value = 1.0
    policy = panel.policy
    assert policy.cycle_positions[0, 1] == 1.0
    assert policy.cycle_positions[2, 1] == 1.0  # throw 2 mirrors throw 1 (pitch keeps its sign)
    assert panel.updates == before_updates + 1
    assert panel.plot.value != before_image
    t = panel.plots.time
    q, qd, qdd = policy.reference(t)
    assert panel.plots.curves[0, 1].get_ydata() == pytest.approx(q[:, 1])
    assert panel.plots.curves[2, 3].get_ydata() == pytest.approx(qdd[:, 3])
    # the flights are the prediction of the edited pattern, drawn as arcs
    expected = panel.flight_model.predict(policy)
    arcs = np.vstack([f.arc for f in expected.flights if f.released])
    assert panel.scene.points["flights_arcs"][0] == pytest.approx(arcs)
    assert not np.array_equal(panel.scene.points["flights_arcs"][0], before_arcs)
    # the scene shows the arm at the edited via point
    assert panel.via_point.value == "throw_1"
    seat, _ = ball_seat_frame(model, policy.cycle_positions[0])
    assert panel.scene.markers["throw_1"] == pytest.approx(seat)
    # the end-effector path runs through every via point of the pattern
    path = panel.scene.paths["end_effector"]
    for point in VIA_POINTS:
        target, _ = ball_seat_frame(model, via_point_position(policy, point))
        assert np.min(np.linalg.norm(path - target, axis=1)) < 0.02


def test_flights_are_listed_and_coloured_by_their_catch_error(panel):
    prediction = panel.prediction
    rows = panel.flight_list.value.split("<tr")[2:]
    assert len(rows) == len(prediction.flights) == 5
    for row, flight in zip(rows, prediction.flights, strict=True):
        assert layout_module._VERDICT_HTML[flight.verdict] in row
        assert f"{flight.catch_error * 1000:.0f}" in row and flight.verdict in row
    colours = panel.scene.points["flights_arcs"][1]
    released = [f for f in prediction.flights if f.released]
    expected = np.vstack([np.tile(tuning.view.VERDICT_RGBA[f.verdict], (len(f.arc), 1)) for f in released])
    assert colours == pytest.approx(expected)
    marks = panel.scene.points["flights_marks"][0]
    assert len(marks) == sum(1 + (f.landing is not None) for f in released)  # an apex and a landing each


def test_flights_can_be_switched_off(panel):
    panel.flights_box.value = False
    assert panel.prediction is None and "off" in panel.flight_list.value
    assert len(panel.scene.points["flights_arcs"][0]) == 0
    panel.flights_box.value = True
    assert len(panel.scene.points["flights_arcs"][0]) > 0


def test_the_balls_are_where_the_prediction_has_them(panel, model):
    panel.via_point.value = "start"  # t = 0: ball 1 seated, ball 2 at the launcher, both shown
    seat, _ = ball_seat_frame(model, EXPERT.start_position)
    assert panel.scene.poses["ball_1"][:3, 3] == pytest.approx(seat)
    assert panel.scene.poses["ball_2"][:3, 3] == pytest.approx(tuning.view.release_point(model))
    assert panel.scene.visible["ball_1"] and panel.scene.visible["ball_2"]
    panel.via_point.value = "stroke_2"  # t = 0.6 s: ball 1 in flight on its arc
    t = tuning.view.via_point_time(panel.policy, "stroke_2")
    ball_1 = next(f for f in panel.prediction.flights if f.throw.part == "stroke" and f.throw.ball == 0)
    assert ball_1.release_time < t < ball_1.landing_time
    on_arc = [np.interp(t, ball_1.arc_times, ball_1.arc[:, i]) for i in range(3)]
    assert panel.scene.poses["ball_1"][:3, 3] == pytest.approx(on_arc)
    assert panel.scene.markers["stroke_2#style"][0] > panel.scene.markers["throw_1#style"][0]  # highlighted


def test_without_flights_a_via_point_shows_the_ball_it_holds(panel, model):
    panel.flights_box.value = False
    panel.via_point.value = "catch_2"
    seat, _ = ball_seat_frame(model, EXPERT.cycle_positions[1])
    assert panel.scene.poses["ball_2"][:3, 3] == pytest.approx(seat)
    assert panel.scene.visible == {**panel.scene.visible, "ball_1": False, "ball_2": True}
    panel.via_point.value = "stroke_2"
    assert not panel.scene.visible["ball_1"] and not panel.scene.visible["ball_2"]


SPECS = slider_specs(tuning.panel.Limits.default())
OPEN = [s for s in SPECS if s.column is not None]


@pytest.fixture(scope="module")
def shared_panel(model):
    """One panel for the property test below (each example undoes its edit, which the test asserts)."""
    return TuningPanel(EXPERT, scene=viz.Scene(model, server=None), policy_dir="/nonexistent", flights=False)


@settings(max_examples=20, deadline=None)
@given(spec=st.sampled_from(OPEN), fraction=st.floats(0.0, 1.0))
def test_symmetric_edits_stay_in_the_reduced_view_and_undo_exactly(shared_panel, spec, fraction):
    panel = shared_panel
    original = EXPERT.to_full_vector()
    assert np.array_equal(panel.full_vector, original)
    value = min(spec.upper, spec.lower + fraction * (spec.upper - spec.lower))
    try:
        panel.sliders[spec].value = value
        assert panel.sliders[spec].value == value
        theta = panel.policy.to_vector(strict=True)  # raises if the symmetry were broken
        assert pol.expand(theta)[spec.index] == value
        for partner in SPECS:  # every entry tied to the same reduced parameter follows, with its sign
            if partner.column == spec.column:
                assert panel.sliders[partner].value == partner.sign * spec.sign * value
    finally:
        panel.sliders[spec].value = float(original[spec.index])
    assert np.array_equal(panel.full_vector, original)


def test_mirror_partner_sliders_move_together(panel):
    panel.slider("throw_2", "shoulder_yaw").value = 0.2  # editing throw 2 mirrors back onto throw 1
    assert panel.slider("throw_1", "shoulder_yaw").value == pytest.approx(-0.2)
    assert panel.policy.cycle_positions[2] == pytest.approx(MIRROR * panel.policy.cycle_positions[0])
    panel.slider("throw_1->catch_2").value = 0.35  # both halves of the cycle keep equal times
    other = EXPERT.cycle_durations[1]
    assert panel.policy.cycle_durations == pytest.approx([0.35, other, 0.35, other])


def test_fixed_entries_are_locked_in_symmetric_mode(panel):
    roll = panel.slider("throw_1", "shoulder_roll")
    velocity = panel.slider("throw_1", "elbow", "velocity")
    assert roll.disabled and velocity.disabled and velocity.layout.display == "none"
    before = panel.full_vector
    roll.value = 0.3  # a programmatic set on a locked slider is undone, and the panel says why
    assert roll.value == 0.0 and np.array_equal(panel.full_vector, before)
    assert "fixed in symmetric mode" in panel.messages["note"]


def test_full_mode_breaks_the_symmetry_and_symmetric_mode_restores_it(panel):
    panel.mode.value = FULL
    assert not panel.slider("throw_1", "shoulder_roll").disabled
    mirrored = panel.slider("throw_2", "shoulder_yaw").value
    panel.slider("throw_1", "shoulder_yaw").value = mirrored - 0.03
    panel.slider("stroke_2", "elbow", "velocity").value = 1.5
    assert panel.slider("throw_2", "shoulder_yaw").value == mirrored  # throw 2 left alone
    with pytest.raises(pol.NotInReducedViewError):
        panel.policy.to_vector(strict=True)
    panel.mode.value = SYMMETRIC
    assert "entries were set from their mirror partners or to 0" in panel.messages["note"]
    panel.policy.to_vector(strict=True)
    assert panel.slider("throw_2", "shoulder_yaw").value == pytest.approx(0.03 - mirrored)
    assert panel.slider("stroke_2", "elbow", "velocity").value == 0.0


# --------------------------------------------------------------------------------------------------
# Undo and redo
# --------------------------------------------------------------------------------------------------


def test_undo_takes_back_a_whole_drag_and_redo_repeats_it(panel):
    original = panel.full_vector
    drag = panel.slider("throw_1", "shoulder_pitch")
    for value in (1.115, 1.11, 1.105):  # one drag: three values of one slider
        drag.value = value
    after_drag = panel.full_vector
    panel.slider("catch_2", "elbow").value = 0.98
    final = panel.full_vector
    assert not panel.undo_button.disabled and panel.redo_button.disabled
    assert panel.undo_button.tooltip == "undo: edit cycle.catch_2.q.elbow [rad]"
    assert panel.undo() and np.array_equal(panel.full_vector, after_drag)
    assert panel.undo() and np.array_equal(panel.full_vector, original)
    assert not panel.undo() and panel.undo_button.disabled
    assert (
        drag.value == original[pitch(panel).index]
        and panel.policy.cycle_positions[0, 1] == EXPERT.cycle_positions[0, 1]
    )
    assert panel.redo() and panel.redo() and np.array_equal(panel.full_vector, final)
    assert not panel.redo()
    panel.undo()
    panel.slider("catch_2", "shoulder_yaw").value = -0.1  # a new edit after an undo drops the redo
    assert not panel.redo() and panel.redo_button.disabled


def test_undo_restores_the_mode(panel):
    panel.mode.value = FULL
    panel.slider("stroke_2", "elbow", "velocity").value = 1.0
    assert (
        panel.undo()
        and panel.mode.value == FULL
        and panel.full_vector[panel.spec("stroke_2", "elbow", "velocity").index] == 0
    )
    assert panel.undo() and panel.mode.value == SYMMETRIC
    assert panel.slider("stroke_2", "elbow", "velocity").layout.display == "none"


# --------------------------------------------------------------------------------------------------
# Compare, camera
# --------------------------------------------------------------------------------------------------


def test_compare_overlays_a_second_pattern_in_the_plots_and_the_view(panel):
    assert "hand_tuned.json" in panel.compare.options
    panel.compare.value = "hand_tuned.json"
    assert panel.compared.name == "hand_tuned"
    t = panel.plots.time
    assert panel.plots.compared[0, 1].get_ydata() == pytest.approx(HAND_TUNED.reference(t)[0][:, 1])
    other = panel.flight_model.predict(HAND_TUNED)
    assert panel.scene.points["compare_arcs"][0] == pytest.approx(np.vstack([f.arc for f in other.flights]))
    assert panel.scene.points["compare_arcs"][1][:, :3] == pytest.approx(0.55)  # grey
    assert "compare" in panel.scene.paths
    panel.compare.value = tuning.panel.NO_COMPARE
    assert panel.compared is None and "compare" not in panel.scene.paths
    assert len(panel.scene.points["compare_arcs"][0]) == 0


def test_compare_with_the_last_saved_pattern(panel):
    panel.compare.value = tuning.panel.LAST_SAVED
    assert panel.compared is None and "nothing saved" in panel.messages["file"]
    panel.slider("throw_1", "shoulder_pitch").value = 1.1
    panel.save("mine")
    assert panel.compared.name == "mine"
    panel.slider("throw_1", "shoulder_pitch").value = 1.13  # the saved pattern stays as it was
    assert panel.compared.cycle_positions[0, 1] == 1.1


def _in_view(scene: viz.Scene, point) -> bool:
    target, offset = scene.camera
    direction = -offset / np.linalg.norm(offset)
    ray = np.asarray(point) - (target + offset)
    angle = np.degrees(np.arccos(ray @ direction / np.linalg.norm(ray)))
    return angle < viz.VIEWER_FOV / 2


def test_the_workspace_camera_frames_the_arm_the_arcs_and_the_launcher(panel, model):
    assert panel.camera.value == "workspace"
    framed = panel.view_3d.framed_points(panel.policy, panel.prediction)
    assert all(_in_view(panel.scene, p) for p in framed)
    assert _in_view(panel.scene, tuning.view.release_point(model))
    offset = panel.scene.camera[1]
    assert offset[2] > 0 and np.degrees(np.arcsin(offset[2] / np.linalg.norm(offset))) == pytest.approx(30.0)


def test_a_camera_preset_per_via_point(panel, model):
    for point in VIA_POINTS:
        panel.camera.value = point
        seat, _ = ball_seat_frame(model, via_point_position(panel.policy, point))
        target, offset = panel.scene.camera
        assert target == pytest.approx(seat) and np.linalg.norm(offset) == pytest.approx(
            tuning.view.VIA_POINT_DISTANCE
        )
    camera = panel.scene.camera
    panel.slider("throw_1", "shoulder_pitch").value = 1.1  # an edit never moves the camera
    assert all(np.array_equal(a, b) for a, b in zip(panel.scene.camera, camera, strict=True))


# --------------------------------------------------------------------------------------------------
# Unsafe and out-of-range edits
# --------------------------------------------------------------------------------------------------


def test_unsafe_edit_is_reported_and_never_simulated(panel, monkeypatch):
    calls = []
    monkeypatch.setattr(sim, "rollouts", lambda *a, **k: calls.append(a) or pytest.fail("simulated"))
    panel.slider("throw_1", "shoulder_pitch").value = 1.6
    assert not panel.report.ok
    assert "UNSAFE" in panel.messages["safety"] and "shoulder_pitch velocity" in panel.messages["safety"]
    assert panel.simulate_button.disabled and "blocked" in panel.simulate_button.description
    assert panel.improve_button.disabled and panel.improve() is None
    assert panel.simulate() is None and not calls
    assert "not simulated" in panel.messages["sim"]
    assert (
        panel.slider_state(pitch(panel)) == "involved"
    )  # within the joint range, but its segments are too fast
    assert panel.slider("throw_1", "shoulder_pitch").style.handle_color == panel_module._COLOURS["involved"]
    marked = sum(len(panel.plots.violations[k, 1].get_xdata()) for k in range(3))
    assert marked == sum(v.joint == "shoulder_pitch" for v in panel.report.violations)


def test_out_of_range_value_is_marked_on_its_slider(panel):
    panel.mode.value = FULL
    elbow = panel.spec("catch_1", "elbow")
    upper = panel.limits.position_upper[3]
    panel.sliders[elbow].value = upper - 0.01  # inside the joint range, outside its safety margin
    assert panel.slider_state(elbow) == "out"
    assert panel.sliders[elbow].style.handle_color == panel_module._COLOURS["out"]
    assert "outside the safe range" in panel.sliders[elbow].tooltip
    assert f"{elbow.name}: " in panel.messages["safety"]
    short = panel.spec("stroke_1->stroke_2")
    panel.sliders[short].value = 0.02
    assert panel.slider_state(short) == "out" and "shorter than the minimum" in panel.messages["safety"]


def test_loaded_value_outside_a_slider_range_is_kept_not_clamped(panel):
    doc = EXPERT.to_dict()
    doc["stroke"]["durations"][0] = 2.5  # longer than the duration sliders go
    (panel.policy_dir / "slow.json").write_text(json.dumps(doc))
    assert panel.load("slow.json")
    assert panel.policy.stroke_durations[0] == 2.5
    assert panel.slider("start->stroke_1").max == 2.5


# --------------------------------------------------------------------------------------------------
# Simulate
# --------------------------------------------------------------------------------------------------


def test_simulate_runs_the_edited_policy_and_animates_it_at_real_speed(panel):
    panel.slider("throw_1", "shoulder_pitch").value = 1.11
    panel.n_rollouts.value = 2
    result = panel.simulate()
    assert len(result) == 2 and panel.last_result is result
    expected = sim.rollouts(
        panel.policy, 2, seed=panel.seed.value, max_duration=1.0
    )  # same seed, same policy
    assert np.array_equal(result.durations, expected.durations)
    assert "rollout 1: juggled" in panel.messages["sim"]
    animation = panel.scene.animation
    assert animation is not None and animation["frames"] > 1
    assert (animation["frames"] - 1) / animation["fps"] == pytest.approx(
        animation["duration"], abs=0.5 / animation["fps"]
    )
    assert [value for _, value in panel.replay.options] == [0, 1]
    panel.replay.value = 1
    assert panel.scene.animation is not None
    panel.slider("throw_1", "shoulder_pitch").value = 1.12  # editing again returns to the via-point view
    assert panel.scene.animation is None


def test_the_time_slider_shows_the_recorded_rollout(panel, model):
    result = panel.simulate()
    recording = result.recording
    assert not panel.time.disabled and panel.time.max == pytest.approx(0.998)
    panel.time.value = 0.5
    assert panel.scene.animation is None  # a still frame
    k = int(round(0.5 / result.dt))
    assert panel.scene.poses["ball_2"][:3, 3] == pytest.approx(recording.balls[0, k, 1])
    assert panel.scene.poses["ball_1"][:3, 3] == pytest.approx(recording.balls[0, k, 0])
    animation = panel.play(0, start=0.5)  # play from there
    assert animation["duration"] == pytest.approx(0.998 - 0.5, abs=0.01)
    assert animation["positions"][0, animation["bodies"].index("ball_2")] == pytest.approx(
        recording.balls[0, k, 1]
    )


# --------------------------------------------------------------------------------------------------
# Improve
# --------------------------------------------------------------------------------------------------

SMALL = imp.improve_config(episodes=2, rollouts=4, max_duration=1.0)


@pytest.fixture
def improving(model, policies):
    return TuningPanel(
        EXPERT, scene=viz.Scene(model, server=None), policy_dir=policies, improve=SMALL, flights=False
    )


def test_improve_loads_its_result_as_a_candidate_that_undo_takes_back(improving):
    panel = improving
    files = sorted(panel.policy_dir.iterdir())
    before = panel.full_vector
    improver = panel.improve()
    assert improver is not None and panel.improve_button.disabled and not panel.cancel_button.disabled
    assert improver.wait(300)
    assert improver.progress.state == "done" and improver.progress.episode == 2
    assert panel.progress.value == 2 and panel.progress.bar_style == "success"
    assert panel.progress.description == f"{improver.progress.best:.2f} s"  # the best return so far
    assert "loaded as a candidate (not saved)" in panel.messages["improve"]
    assert np.array_equal(panel.full_vector, improver.result.to_full_vector())
    assert not np.array_equal(panel.full_vector, before)
    assert sorted(panel.policy_dir.iterdir()) == files  # nothing saved
    assert panel.undo() and np.array_equal(panel.full_vector, before)
    assert panel.redo() and np.array_equal(panel.full_vector, improver.result.to_full_vector())


def test_improve_simulates_only_safe_and_feasible_samples(model, policies, monkeypatch):
    simulated = []
    real = sim.rollouts
    monkeypatch.setattr(
        sim, "rollouts", lambda policies, *a, **k: simulated.extend(policies) or real(policies, *a, **k)
    )
    wide = EXPERT.with_gaussian(EXPERT.mean, np.diag(np.full(21, 0.15**2)))  # many samples break a limit
    panel = TuningPanel(
        wide, scene=viz.Scene(model, server=None), policy_dir=policies, improve=SMALL, flights=False
    )
    improver = panel.improve()
    assert improver.wait(300) and improver.progress.state == "done"
    assert 0 < len(simulated) < 2 * 4  # some samples were refused ...
    for policy in simulated:  # ... and every one simulated passes the safety, torque and clearance checks
        assert check(policy, raise_on_violation=False).ok and feasibility.refusal(policy) is None
    assert improver.progress.rollouts == len(simulated)


def test_improve_is_the_learner_run_on_the_current_pattern(improving):
    """The same learner, the same noise: Improve from the expert equals jugglelib.learning.learn's loop."""
    from jugglelib.learning import episode_seed, evaluate_thetas, make_learner

    improver = improving.improve()
    assert improver.wait(300) and improver.result is not None
    learner = make_learner(SMALL, EXPERT)
    for k in range(SMALL.episodes):
        thetas = learner.ask(SMALL.rollouts)
        returns = evaluate_thetas(
            EXPERT, thetas, seed=episode_seed(SMALL.seed, k), max_duration=1.0, nthread=1
        ).durations
        learner.tell(thetas, returns)
    assert improver.result.to_vector() == pytest.approx(learner.mean, abs=1e-12)


def test_improve_can_be_cancelled_and_then_loads_nothing(improving, monkeypatch):
    panel = improving
    before = panel.full_vector
    real = panel._on_improve_progress

    def cancel_after_first(progress):  # the user presses cancel while episode 2 would start
        real(progress)
        if progress.state == "running" and progress.episode == 1:
            panel.cancel_improve()

    monkeypatch.setattr(panel, "_on_improve_progress", cancel_after_first)
    improver = panel.improve()
    assert improver.wait(300)
    assert (
        improver.progress.state == "cancelled" and improver.progress.episode == 1 and improver.result is None
    )
    assert "cancelled after 1 of 2 episodes" in panel.messages["improve"]
    assert np.array_equal(panel.full_vector, before) and not panel.history.can_undo
    assert panel.cancel_button.disabled and not panel.improve_button.disabled


def test_the_sliders_stay_responsive_while_improve_runs(improving, monkeypatch):
    panel = improving
    inside, edited = threading.Event(), threading.Event()
    real = learning.run_episode  # Improve runs learning.learn, which calls it once per episode

    def waiting(*args):  # the worker is in its episode until the main thread edited
        inside.set()
        assert edited.wait(60), "the edit did not complete while Improve ran"
        return real(*args)

    monkeypatch.setattr(learning, "run_episode", waiting)
    improver = panel.improve()
    assert inside.wait(60)
    panel.slider("throw_1", "shoulder_pitch").value = 1.11  # the kernel's thread, while Improve works
    assert panel.policy.cycle_positions[0, 1] == 1.11
    edited.set()
    assert improver.wait(300) and improver.progress.state == "done"


def test_improve_refuses_an_asymmetric_pattern(improving):
    improving.mode.value = FULL
    improving.slider("throw_1", "shoulder_yaw").value = -0.05
    assert improving.improve() is None and "reduced view" in improving.messages["improve"]


# --------------------------------------------------------------------------------------------------
# Save and Load
# --------------------------------------------------------------------------------------------------


def test_save_writes_the_policy_format_and_never_overwrites_silently(panel):
    panel.slider("throw_1", "shoulder_pitch").value = 1.1
    path = panel.save("mine")
    assert path == panel.policy_dir / "mine.json"
    saved = JugglingPolicy.load(path)
    assert np.array_equal(saved.to_full_vector(), panel.full_vector)
    assert saved.name == "mine"
    assert saved.mean == pytest.approx(panel.policy.to_vector())  # the Gaussian follows the edit
    assert saved.cov == pytest.approx(EXPERT.cov)
    assert "mine.json" in panel.files.options and "mine.json" in panel.compare.options
    content = path.read_bytes()
    panel.slider("throw_1", "shoulder_pitch").value = 1.0
    assert panel.save("mine") is None
    assert "exists" in panel.messages["file"] and "overwrite" in panel.messages["file"]
    assert path.read_bytes() == content
    panel.overwrite.value = True
    assert panel.save("mine") == path
    assert "replaced" in panel.messages["file"]
    assert JugglingPolicy.load(path).cycle_positions[0, 1] == 1.0
    assert panel.save("../escape") is None and "plain file name" in panel.messages["file"]


def test_malformed_files_give_a_readable_message_and_change_nothing(panel):
    before = panel.full_vector
    broken = panel.policy_dir / "broken.json"
    broken.write_text("{not json")
    assert not panel.load("broken.json")
    assert "not loaded" in panel.messages["file"] and "not valid JSON" in panel.messages["file"]
    doc = EXPERT.to_dict()
    del doc["cycle"]["durations"]
    (panel.policy_dir / "incomplete.json").write_text(json.dumps(doc))
    assert not panel.load("incomplete.json")
    assert "cycle.durations" in panel.messages["file"]
    assert np.array_equal(panel.full_vector, before)


def test_loading_an_asymmetric_policy_switches_to_full_mode(panel):
    asymmetric = EXPERT.from_full_vector(EXPERT.to_full_vector() + 0.01 * (np.arange(64) % 3 == 0))
    asymmetric.save(panel.policy_dir / "asym.json")
    assert panel.load(panel.policy_dir / "asym.json")
    assert panel.mode.value == FULL
    assert "switched to full mode" in panel.messages["file"]
    assert np.array_equal(panel.full_vector, asymmetric.to_full_vector())
    assert not panel.history.can_undo  # a loaded file starts a fresh history


def test_bad_inputs_name_what_is_wrong(model):
    with pytest.raises(TypeError, match="JugglingPolicy"):
        TuningPanel("expert.json", scene=None)
    with pytest.raises(TypeError, match="scene"):
        TuningPanel(EXPERT, scene="meshcat")
    panel = TuningPanel(EXPERT, scene=viz.Scene(model, server=None), flights=False)
    with pytest.raises(PanelError, match="no slider for \\('throw_1', 'wrist', 'position'\\)"):
        panel.spec("throw_1", "wrist")
    with pytest.raises(PanelError, match="no slider"):
        panel.spec("apex")
    with pytest.raises(PanelError, match="edit takes a SliderSpec"):
        panel.edit("cycle.throw_1.q.shoulder_pitch [rad]", 1.0)
    with pytest.raises(viz.SceneInputError, match="via point must be one of"):
        via_point_position(EXPERT, "apex")
    with pytest.raises(PanelError, match="camera preset must be one of"):
        panel.set_camera("top")


def test_panel_with_its_own_server_closes_it():
    with TuningPanel(EXPERT, flights=False) as panel:
        server = panel.scene.server
        assert server.alive and panel.scene.url in panel.view.value
        bundle = panel._repr_mimebundle_()
        assert "application/vnd.jupyter.widget-view+json" in bundle
    assert not server.alive


def test_programmatic_edits_are_checked_and_never_clamped(panel):
    with pytest.raises(PanelError, match=r"cycle.throw_1.q.shoulder_pitch \[rad\] must be a finite number"):
        panel.edit(pitch(panel), float("nan"))
    with pytest.raises(PanelError, match="must be a finite number"):
        panel.edit(pitch(panel), "1.0")
    panel.mode.value = FULL
    elbow = panel.spec("catch_1", "elbow")
    panel.edit(elbow, 3.5)  # beyond the joint range: kept, shown, not simulated
    assert panel.policy.cycle_positions[3, 3] == 3.5
    assert panel.sliders[elbow].value == 3.5
    assert panel.slider_state(elbow) == "out"
    assert panel.simulate() is None
    panel.edit(panel.spec("catch_1->throw_1"), 0.0)  # not a valid pattern at all
    assert panel.policy is None and "INVALID" in panel.messages["safety"]
    assert panel.simulate_button.disabled and panel.simulate() is None
