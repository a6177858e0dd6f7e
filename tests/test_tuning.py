"""The tuning panel without a kernel: a slider change updates the policy, the report, the plots and the scene."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_viz import no_leaks  # noqa: F401  (the leak guard fixture)

from jugglelib import policy as pol
from jugglelib import sim, tuning, viz
from jugglelib.policy import FULL_PARAMETER_NAMES, MIRROR, JugglingPolicy
from jugglelib.sim.model import ball_seat_frame
from jugglelib.tuning import DEFAULT_POLICY_DIR, FULL, SYMMETRIC, TuningPanel, slider_specs
from jugglelib.wam import JOINT_NAMES

pytestmark = pytest.mark.usefixtures("no_leaks")

EXPERT = JugglingPolicy.load(DEFAULT_POLICY_DIR / "expert.json")
PITCH = "cycle.throw_1.q.shoulder_pitch [rad]"
YAW = "cycle.throw_1.q.shoulder_yaw [rad]"
MIRROR_YAW = "cycle.throw_2.q.shoulder_yaw [rad]"


@pytest.fixture(scope="module")
def model():
    return sim.load_model()


@pytest.fixture
def panel(model, tmp_path):
    policies = tmp_path / "policies"
    policies.mkdir()
    (policies / "expert.json").write_bytes((DEFAULT_POLICY_DIR / "expert.json").read_bytes())
    return TuningPanel(
        EXPERT, scene=viz.Scene(model, server=None), policy_dir=policies, n_rollouts=1, max_duration=1.0
    )


# --------------------------------------------------------------------------------------------------
# Sliders and symmetry
# --------------------------------------------------------------------------------------------------


def test_one_slider_per_full_parameter_with_ranges_from_the_limits(panel):
    assert list(panel.sliders) == list(FULL_PARAMETER_NAMES)
    limits = panel.limits
    for spec in panel.specs:
        slider = panel.sliders[spec.name]
        if spec.quantity == "position":
            j = JOINT_NAMES.index(spec.joint)
            assert (slider.min, slider.max) == (limits.position_lower[j], limits.position_upper[j])
            assert slider.description == spec.joint
        elif spec.quantity == "velocity":
            assert slider.max == -slider.min == limits.velocity[JOINT_NAMES.index(spec.joint)]
        else:
            assert slider.min < limits.min_segment_duration < slider.max  # too-short durations can be shown
    assert panel.full_vector == pytest.approx(EXPERT.to_full_vector())
    assert [panel.sliders[n].value for n in FULL_PARAMETER_NAMES] == list(EXPERT.to_full_vector())


def test_setting_a_slider_updates_policy_plots_and_scene(panel, model):
    before_image, before_updates = panel.plot.value, panel.updates
    panel.sliders[PITCH].value = 1.0
    policy = panel.policy
    assert policy.cycle_positions[0, 1] == 1.0
    assert policy.cycle_positions[2, 1] == 1.0  # throw 2 mirrors throw 1 (pitch keeps its sign)
    assert panel.updates == before_updates + 1
    assert panel.plot.value != before_image
    t = panel.plots.time
    q, qd, qdd = policy.reference(t)
    assert panel.plots.curves[0, 1].get_ydata() == pytest.approx(q[:, 1])
    assert panel.plots.curves[2, 3].get_ydata() == pytest.approx(qdd[:, 3])
    # the scene shows the arm at the edited via point, ball 1 on its ball seat
    assert panel.via_point.value == "throw_1"
    seat, _ = ball_seat_frame(model, policy.cycle_positions[0])
    assert panel.scene.poses["ball_1"][:3, 3] == pytest.approx(seat)
    assert panel.scene.visible["ball_2"] is False
    assert panel.scene.markers["throw_1"] == pytest.approx(seat)
    # the end-effector path runs through every via point of the pattern
    path = panel.scene.paths["end_effector"]
    for point in tuning.VIA_POINTS:
        target, _ = ball_seat_frame(model, panel.via_point_position(point))
        assert np.min(np.linalg.norm(path - target, axis=1)) < 0.02


def test_selecting_a_via_point_moves_the_arm_and_the_held_ball(panel, model):
    panel.via_point.value = "catch_2"
    seat, _ = ball_seat_frame(model, EXPERT.cycle_positions[1])
    assert panel.scene.poses["ball_2"][:3, 3] == pytest.approx(seat)
    assert panel.scene.visible == {**panel.scene.visible, "ball_1": False, "ball_2": True}
    panel.via_point.value = "start"
    seat, _ = ball_seat_frame(model, EXPERT.start_position)
    assert panel.scene.poses["ball_1"][:3, 3] == pytest.approx(seat)
    assert panel.scene.visible["ball_1"] and panel.scene.visible["ball_2"]
    panel.via_point.value = "stroke_2"
    assert not panel.scene.visible["ball_1"] and not panel.scene.visible["ball_2"]
    assert panel.scene.markers["stroke_2#style"][0] > panel.scene.markers["throw_1#style"][0]  # highlighted


SPECS = slider_specs(tuning.Limits.default())
OPEN = [s for s in SPECS if s.column is not None]


@pytest.fixture(scope="module")
def shared_panel(model):
    """One panel for the property test below (each example undoes its edit, which the test asserts)."""
    return TuningPanel(EXPERT, scene=viz.Scene(model, server=None), policy_dir="/nonexistent")


@settings(max_examples=20)
@given(spec=st.sampled_from(OPEN), fraction=st.floats(0.0, 1.0))
def test_symmetric_edits_stay_in_the_reduced_view_and_undo_exactly(shared_panel, spec, fraction):
    panel = shared_panel
    original = EXPERT.to_full_vector()
    assert np.array_equal(panel.full_vector, original)
    value = min(spec.upper, spec.lower + fraction * (spec.upper - spec.lower))
    try:
        panel.sliders[spec.name].value = value
        assert panel.sliders[spec.name].value == value
        theta = panel.policy.to_vector(strict=True)  # raises if the symmetry were broken
        assert pol.expand(theta)[spec.index] == value
        for partner in SPECS:  # every entry tied to the same reduced parameter follows, with its sign
            if partner.column == spec.column:
                assert panel.sliders[partner.name].value == partner.sign * spec.sign * value
    finally:
        panel.sliders[spec.name].value = float(original[spec.index])
    assert np.array_equal(panel.full_vector, original)


def test_mirror_partner_sliders_move_together(panel):
    panel.sliders[MIRROR_YAW].value = 0.2  # editing throw 2 mirrors back onto throw 1
    assert panel.sliders[YAW].value == pytest.approx(-0.2)
    assert panel.policy.cycle_positions[2] == pytest.approx(MIRROR * panel.policy.cycle_positions[0])
    duration = "cycle.duration.throw_1_to_catch_2 [s]"
    panel.sliders[duration].value = 0.35  # both halves of the cycle keep equal times
    other = EXPERT.cycle_durations[1]
    assert panel.policy.cycle_durations == pytest.approx([0.35, other, 0.35, other])


def test_fixed_entries_are_locked_in_symmetric_mode(panel):
    roll = panel.sliders["cycle.throw_1.q.shoulder_roll [rad]"]
    velocity = panel.sliders["cycle.throw_1.qd.elbow [rad/s]"]
    assert roll.disabled and velocity.disabled and velocity.layout.display == "none"
    before = panel.full_vector
    roll.value = 0.3  # a programmatic set on a locked slider is undone, and the panel says why
    assert roll.value == 0.0 and np.array_equal(panel.full_vector, before)
    assert "fixed in symmetric mode" in panel.messages["note"]


def test_full_mode_breaks_the_symmetry_and_symmetric_mode_restores_it(panel):
    panel.mode.value = FULL
    assert not panel.sliders["cycle.throw_1.q.shoulder_roll [rad]"].disabled
    mirrored = panel.sliders[MIRROR_YAW].value
    panel.sliders[YAW].value = mirrored - 0.03
    panel.sliders["stroke.2.qd.elbow [rad/s]"].value = 1.5
    assert panel.sliders[MIRROR_YAW].value == mirrored  # throw 2 left alone
    with pytest.raises(pol.NotInReducedViewError):
        panel.policy.to_vector(strict=True)
    panel.mode.value = SYMMETRIC
    assert "entries were set from their mirror partners or to 0" in panel.messages["note"]
    panel.policy.to_vector(strict=True)
    assert panel.sliders[MIRROR_YAW].value == pytest.approx(0.03 - mirrored)  # mirrored from throw 1
    assert panel.sliders["stroke.2.qd.elbow [rad/s]"].value == 0.0


# --------------------------------------------------------------------------------------------------
# Unsafe and out-of-range edits
# --------------------------------------------------------------------------------------------------


def test_unsafe_edit_is_reported_and_never_simulated(panel, monkeypatch):
    calls = []
    monkeypatch.setattr(sim, "rollouts", lambda *a, **k: calls.append(a) or pytest.fail("simulated"))
    panel.sliders[PITCH].value = 1.6
    assert not panel.report.ok
    assert "UNSAFE" in panel.messages["safety"] and "shoulder_pitch velocity" in panel.messages["safety"]
    assert panel.simulate_button.disabled and "blocked" in panel.simulate_button.description
    assert panel.simulate() is None and not calls
    assert "not simulated" in panel.messages["sim"]
    assert panel.slider_state(PITCH) == "involved"  # within the joint range, but its segments are too fast
    assert panel.sliders[PITCH].style.handle_color == tuning._COLOURS["involved"]
    marked = sum(len(panel.plots.violations[k, 1].get_xdata()) for k in range(3))
    assert marked == sum(v.joint == "shoulder_pitch" for v in panel.report.violations)


def test_out_of_range_value_is_marked_on_its_slider(panel):
    panel.mode.value = FULL
    elbow = "cycle.catch_1.q.elbow [rad]"
    upper = panel.limits.position_upper[3]
    panel.sliders[elbow].value = upper - 0.01  # inside the joint range, outside its safety margin
    assert panel.slider_state(elbow) == "out"
    assert panel.sliders[elbow].style.handle_color == tuning._COLOURS["out"]
    assert "outside the safe range" in panel.sliders[elbow].tooltip
    assert f"{elbow}: " in panel.messages["safety"]
    short = "stroke.duration.stroke_1_to_stroke_2 [s]"
    panel.sliders[short].value = 0.02
    assert panel.slider_state(short) == "out" and "shorter than the minimum" in panel.messages["safety"]


def test_loaded_value_outside_a_slider_range_is_kept_not_clamped(panel, tmp_path):
    doc = EXPERT.to_dict()
    doc["stroke"]["durations"][0] = 2.5  # longer than the duration sliders go
    path = panel.policy_dir / "slow.json"
    path.write_text(json.dumps(doc))
    assert panel.load("slow.json")
    assert panel.policy.stroke_durations[0] == 2.5
    assert panel.sliders["stroke.duration.start_to_stroke_1 [s]"].max == 2.5


# --------------------------------------------------------------------------------------------------
# Simulate
# --------------------------------------------------------------------------------------------------


def test_simulate_runs_the_edited_policy_and_animates_it(panel):
    panel.sliders[PITCH].value = 1.11
    panel.n_rollouts.value = 2
    result = panel.simulate()
    assert len(result) == 2 and panel.last_result is result
    expected = sim.rollouts(
        panel.policy, 2, seed=panel.seed.value, max_duration=1.0
    )  # same seed, same policy
    assert np.array_equal(result.durations, expected.durations)
    assert "rollout 1: juggled" in panel.messages["sim"]
    assert panel.scene.animation is not None and panel.scene.animation["frames"] > 1
    assert [value for _, value in panel.replay.options] == [0, 1]
    panel.replay.value = 1
    assert panel.scene.animation is not None
    panel.sliders[PITCH].value = 1.12  # editing again returns to the via-point view
    assert panel.scene.animation is None


# --------------------------------------------------------------------------------------------------
# Save and Load
# --------------------------------------------------------------------------------------------------


def test_save_writes_the_policy_format_and_never_overwrites_silently(panel):
    panel.sliders[PITCH].value = 1.1
    path = panel.save("mine")
    assert path == panel.policy_dir / "mine.json"
    saved = JugglingPolicy.load(path)
    assert np.array_equal(saved.to_full_vector(), panel.full_vector)
    assert saved.name == "mine"
    assert saved.mean == pytest.approx(panel.policy.to_vector())  # the Gaussian follows the edit
    assert saved.cov == pytest.approx(EXPERT.cov)
    assert "mine.json" in panel.files.options
    content = path.read_bytes()
    panel.sliders[PITCH].value = 1.0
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


def test_bad_inputs_name_what_is_wrong(model):
    with pytest.raises(TypeError, match="JugglingPolicy"):
        TuningPanel("expert.json", scene=None)
    with pytest.raises(TypeError, match="scene"):
        TuningPanel(EXPERT, scene="meshcat")
    panel = TuningPanel(EXPERT, scene=viz.Scene(model, server=None))
    with pytest.raises(KeyError, match="no slider named"):
        panel.edit("cycle.throw_1.q.wrist [rad]", 0.0)
    with pytest.raises(ValueError, match="via point must be one of"):
        panel.via_point_position("apex")


def test_panel_with_its_own_server_closes_it():
    with TuningPanel(EXPERT) as panel:
        server = panel.scene.server
        assert server.alive and panel.scene.url in panel.view.value
        bundle = panel._repr_mimebundle_()
        assert "application/vnd.jupyter.widget-view+json" in bundle
    assert not server.alive


def test_programmatic_edits_are_checked_and_never_clamped(panel):
    with pytest.raises(ValueError, match=r"cycle.throw_1.q.shoulder_pitch \[rad\]: value must be finite"):
        panel.edit(PITCH, float("nan"))
    with pytest.raises(TypeError, match="must be a number"):
        panel.edit(PITCH, "1.0")
    panel.mode.value = FULL
    panel.edit("cycle.catch_1.q.elbow [rad]", 3.5)  # beyond the joint range: kept, shown, not simulated
    assert panel.policy.cycle_positions[3, 3] == 3.5
    assert panel.sliders["cycle.catch_1.q.elbow [rad]"].value == 3.5
    assert panel.slider_state("cycle.catch_1.q.elbow [rad]") == "out"
    assert panel.simulate() is None
    panel.edit("cycle.duration.catch_1_to_throw_1 [s]", 0.0)  # not a valid pattern at all
    assert panel.policy is None and "INVALID" in panel.messages["safety"]
    assert panel.simulate_button.disabled and panel.simulate() is None
