"""The research settings as objects: noise model, objective, model variant, learner with options.

Each one round-trips through its JSON form, reaches the rollouts, the learning run and the command line,
and is recorded in the run folder so that a run repeats exactly (and resume refuses a different one).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from jugglelib import cli, experiments, learners, objective, sim
from jugglelib.learning import ConfigError, LearnConfig, RunFolder, episode_variant, learn
from jugglelib.objective import Catches, JugglingDuration, Objective, ObjectiveError
from jugglelib.policy import JugglingPolicy
from jugglelib.session import SessionConfig
from jugglelib.sim import ModelVariant, NoiseModel, RolloutInputError, RolloutOptions, VariantError
from jugglelib.sim.catalogue import TRAINING
from jugglelib.sim.noise import NoiseModelError
from jugglelib.sim.randomization import VariantDistribution
from jugglelib.sim.variant import NOMINAL, BallMass, ControlDelay, PDGains, plant
from jugglelib.validate import InputError
from jugglelib.wam import wam4

ROOT = Path(__file__).resolve().parents[1]
EXPERT = str(ROOT / "data" / "policies" / "expert.json")
TINY = LearnConfig(policy=EXPERT, episodes=2, rollouts=4, max_duration=1.0, seed=3, nthread=1)
DT = wam4().control_dt


@pytest.fixture(scope="module")
def expert() -> JugglingPolicy:
    return JugglingPolicy.load(EXPERT)


sigmas = st.floats(0.0, 0.1, allow_nan=False)


# ---- the noise model ---------------------------------------------------------------------------------------


@given(sigmas, sigmas, sigmas, st.lists(sigmas, min_size=4, max_size=4))
def test_a_noise_model_round_trips_through_its_json_form(position, time, seat, torque):
    noise = NoiseModel(position, time, seat, tuple(torque))
    assert NoiseModel.from_dict(json.loads(json.dumps(noise.to_dict()))) == noise


def test_a_noise_file_may_give_some_fields_and_names_a_bad_one(tmp_path):
    (tmp_path / "loud.json").write_text('{"release_position_sigma": 0.02, "torque_sigma": 1.0}')
    loud = NoiseModel.load(tmp_path / "loud.json")
    assert loud.release_position_sigma == 0.02 and loud.torque_sigma == (1.0,) * 4
    assert loud.seat_sigma == NoiseModel().seat_sigma
    (tmp_path / "bad.json").write_text('{"seat_sigma": -1}')
    with pytest.raises(
        NoiseModelError, match=r"noise.seat_sigma must be a finite number >= 0.0 \(m\), got -1"
    ):
        NoiseModel.load(tmp_path / "bad.json")
    (tmp_path / "typo.json").write_text('{"seat_sigmas": 0.1}')
    with pytest.raises(NoiseModelError, match=r"unknown setting\(s\) \['seat_sigmas'\]"):
        NoiseModel.load(tmp_path / "typo.json")
    with pytest.raises(NoiseModelError, match="release_time_sigma must be a finite number"):
        NoiseModel(release_time_sigma=True)  # a flag is not a standard deviation


# ---- the objective ----------------------------------------------------------------------------------------


@given(st.lists(st.tuples(st.floats(0, 10), st.integers(0, 40)), min_size=1, max_size=20))
def test_the_built_in_objectives_return_durations_or_catches_without_aliasing(outcomes):
    durations = np.array([d for d, _ in outcomes])
    catches = np.array([c for _, c in outcomes])
    by_duration = JugglingDuration().returns(durations, catches, 10.0)
    by_catches = Catches().returns(durations, catches, 10.0)
    assert np.array_equal(by_duration, durations) and by_duration is not durations
    assert np.array_equal(by_catches, catches.astype(float))
    by_duration[...] = -1.0
    assert np.all(durations >= 0)  # the caller's array is untouched
    assert JugglingDuration().unsafe_return(10.0) == Catches().unsafe_return(10.0) == 0.0


@dataclasses.dataclass(frozen=True)
class DurationAndCatches(Objective):
    """A researcher's own objective, defined outside the package."""

    kind: ClassVar[str] = "test_duration_and_catches"
    per_catch: float = 0.1

    def returns(self, durations, catches, max_duration):
        return np.asarray(durations, dtype=float) + self.per_catch * np.asarray(catches, dtype=float)


def test_objectives_round_trip_and_a_new_one_registers_itself(tmp_path):
    for instance in (JugglingDuration(), Catches(), DurationAndCatches(per_catch=0.25)):
        assert objective.from_dict(json.loads(json.dumps(instance.to_dict()))) == instance
    (tmp_path / "o.json").write_text('{"kind": "test_duration_and_catches", "per_catch": 0.5}')
    assert objective.load(tmp_path / "o.json") == DurationAndCatches(0.5)
    with pytest.raises(ObjectiveError, match=r"objective kind must be one of \[.*'catches'.*\], got 'speed'"):
        objective.from_dict({"kind": "speed"})
    with pytest.raises(ObjectiveError, match=r"lacks the setting\(s\) \['per_catch'\]"):
        objective.from_dict({"kind": "test_duration_and_catches"})


# ---- the model variant ---------------------------------------------------------------------------------------


variants = st.builds(
    lambda name, edits: ModelVariant(name, tuple(edits)),
    st.text("abcdefgh_-+%", min_size=1, max_size=12),
    st.lists(
        st.one_of(
            st.builds(BallMass, st.floats(0.01, 0.2)),
            st.builds(PDGains, st.floats(0.5, 1.5), st.tuples(*[st.floats(0.5, 1.5)] * 4)),
            st.builds(ControlDelay, st.floats(0.0, 0.02)),
        ),
        max_size=4,
    ),
)


@given(variants)
def test_a_variant_round_trips_through_its_json_form(variant):
    assert ModelVariant.from_dict(json.loads(json.dumps(variant.to_dict()))) == variant
    assert hash(ModelVariant.from_dict(variant.to_dict())) == hash(variant)  # usable as a cache key


def test_the_nominal_plant_is_the_shipped_model_and_the_cache_is_keyed_on_the_variant():
    shipped = sim.load_model()
    nominal = plant(NOMINAL).model
    for name in ("body_mass", "body_inertia", "actuator_biasprm", "geom_size", "qpos0", "geom_friction"):
        np.testing.assert_array_equal(getattr(nominal, name), getattr(shipped, name), err_msg=name)
    np.testing.assert_array_equal(plant().controller.kp, wam4().kp)
    np.testing.assert_array_equal(plant().controller.kd, wam4().kd)
    heavy = ModelVariant("heavy", (BallMass(0.08),))
    assert plant(heavy) is plant(ModelVariant.from_dict(heavy.to_dict()))
    assert plant(heavy) is not plant(NOMINAL)


def test_edits_change_what_they_name_and_nothing_else():
    nominal = plant(NOMINAL)
    heavy = plant(ModelVariant("heavy", (BallMass(0.0804),)))
    balls = [heavy.model.body(name).id for name in ("ball_1", "ball_2")]
    np.testing.assert_allclose(heavy.model.body_mass[balls], 0.0804)
    np.testing.assert_allclose(
        heavy.model.body_inertia[balls], nominal.model.body_inertia[balls] * 0.0804 / 0.067
    )
    others = np.setdiff1d(np.arange(nominal.model.nbody), balls)
    np.testing.assert_array_equal(heavy.model.body_mass[others], nominal.model.body_mass[others])
    soft = plant(ModelVariant("soft", (PDGains(0.8, (1.0, 1.0, 1.0, 0.5)),)))
    np.testing.assert_allclose(soft.controller.kp, 0.8 * wam4().kp)
    np.testing.assert_allclose(soft.controller.kd, wam4().kd * [1, 1, 1, 0.5])
    lay = soft.layout
    np.testing.assert_allclose(
        soft.model.actuator_biasprm[lay.actuators, 1:3], -np.c_[soft.controller.kp, soft.controller.kd]
    )
    late = plant(ModelVariant("late", (ControlDelay(0.005), ControlDelay(0.005))))
    assert late.controller.delay == pytest.approx(0.01) and late.model is not nominal.model


def test_bad_variants_name_the_field(tmp_path):
    with pytest.raises(VariantError, match=r"ball_mass.mass must be a finite number > 0 \(kg\), got -0.1"):
        BallMass(-0.1)
    with pytest.raises(VariantError, match=r"pd_gains.kp_scale has shape \(3,\), expected \(4,\)"):
        PDGains(kp_scale=(1.0, 1.0, 1.0))
    with pytest.raises(VariantError, match=r"model edit kind must be one of \[.*'ball_mass'.*\], got 'wind'"):
        ModelVariant.from_dict({"name": "windy", "edits": [{"kind": "wind", "speed": 3.0}]})
    (tmp_path / "v.json").write_text('{"name": "x"}')
    with pytest.raises(VariantError, match=r"variant lacks the setting\(s\) \['edits'\]"):
        ModelVariant.load(tmp_path / "v.json")


def test_identity_edits_give_the_nominal_rollouts_bit_for_bit(expert):
    options = RolloutOptions(max_duration=1.0, nthread=1, record=True)
    nominal = sim.rollouts(expert, 2, seed=4, options=options)
    same = ModelVariant("identity", (BallMass(0.067), PDGains(1.0, 1.0), ControlDelay(0.0)))
    edited = sim.rollouts(expert, 2, seed=4, options=options, variant=same)
    np.testing.assert_array_equal(edited.recording.arm_q, nominal.recording.arm_q)
    np.testing.assert_array_equal(edited.recording.balls, nominal.recording.balls)
    heavy = sim.rollouts(expert, 2, seed=4, options=options, variant=ModelVariant("heavy", (BallMass(0.09),)))
    assert not np.array_equal(heavy.recording.balls, nominal.recording.balls)


def test_a_control_delay_is_the_reference_evaluated_late(expert):
    """Against an independent construction: the nominal plant tracking q_ref(max(t - d, 0))."""
    delay = 0.005  # not a multiple of the 2 ms step: the references are continuous in time

    def late(t):
        q, qd, _ = expert.reference(np.maximum(t - delay, 0.0))
        return q, qd

    common = dict(holds=[expert.hold], seed=None, noise=None, max_duration=0.6, nthread=1, record=True)
    by_hand = sim.rollout.simulate([late], [expert.start_position], **common)
    variant = ModelVariant("late", (ControlDelay(delay),))
    delayed = sim.rollouts(
        [expert], seed=None, noise=None, max_duration=0.6, nthread=1, record=True, variant=variant
    )
    np.testing.assert_array_equal(delayed.recording.arm_q, by_hand.recording.arm_q)
    on_time = sim.rollouts([expert], seed=None, noise=None, max_duration=0.6, nthread=1, record=True)
    assert not np.array_equal(on_time.recording.arm_q, delayed.recording.arm_q)


# ---- the rollout options ---------------------------------------------------------------------------------------


def test_rollout_options_are_one_object_and_keywords_override_them(expert):
    base = RolloutOptions(noise=None, max_duration=0.4, nthread=1)
    assert RolloutOptions.of(base, {"max_duration": 0.2}) == dataclasses.replace(base, max_duration=0.2)
    a = sim.rollouts(expert, 2, options=base)
    b = sim.rollouts(expert, 2, noise=None, max_duration=0.4, nthread=1)
    np.testing.assert_array_equal(a.durations, b.durations)
    with pytest.raises(RolloutInputError, match=r"unknown setting\(s\) \['max_durations'\]"):
        sim.rollouts(expert, 2, seed=0, max_durations=1.0)
    with pytest.raises(RolloutInputError, match="variant must be a jugglelib.sim.ModelVariant"):
        RolloutOptions(variant="heavy")


# ---- the learner and its options ---------------------------------------------------------------------------------


def test_one_registry_makes_and_reloads_every_learner(tmp_path):
    mean, cov = np.zeros(3), np.eye(3)
    for name, options in (("ereps", {}), ("plain-ereps", {"ridge": 1e-6}), ("cma-es", {"CMA_active": False})):
        learner = learners.create(name, mean, cov, rollouts=6, epsilon=1.0, seed=2, learner_options=options)
        assert isinstance(learner, learners.LEARNERS[name])
        learner.tell(learner.ask(6), np.arange(6.0))
        learner.save(tmp_path / f"{name}.json")
        again = learners.load(tmp_path / f"{name}.json")
        assert type(again) is type(learner) and np.array_equal(again.ask(6), learner.ask(6))
    with pytest.raises(InputError, match=r"PlainEREPS options has unknown setting\(s\) \['rige'\]"):
        learners.create(
            "plain-ereps", mean, cov, rollouts=6, epsilon=1.0, seed=0, learner_options={"rige": 1.0}
        )
    with pytest.raises(InputError, match="algorithm must be one of"):
        learners.create("ppo", mean, cov, rollouts=6, epsilon=1.0, seed=0)


# ---- a learning run: the settings reach it and its config records them ----------------------------------------


def test_the_run_folder_records_every_setting_and_resume_refuses_another(tmp_path):
    config = dataclasses.replace(
        TINY,
        noise=NoiseModel(release_position_sigma=0.02),
        objective=Catches(),
        variant=ModelVariant("soft", (PDGains(0.9, 0.9),)),
        algorithm="plain-ereps",
        learner_options={"ridge": 1e-8},
    )
    result = learn(config, tmp_path / "run", figures=False)
    stored = json.loads((tmp_path / "run" / "config.json").read_text())
    assert stored["noise"]["release_position_sigma"] == 0.02 and stored["objective"] == {"kind": "catches"}
    assert stored["variant"]["edits"][0] == {"kind": "pd_gains", "kp_scale": [0.9] * 4, "kd_scale": [0.9] * 4}
    assert RunFolder(tmp_path / "run").read_config() == config
    with np.load(RunFolder(tmp_path / "run").episode_file(1)) as episode:
        np.testing.assert_array_equal(episode["returns"], episode["catches"])  # the objective's returns
        assert np.all((episode["durations"] > 0) & (episode["durations"] <= 1.0))
    np.testing.assert_array_equal(result.returns[1], result.catches[1])
    for change in (
        {"noise": NoiseModel()},
        {"objective": JugglingDuration()},
        {"variant": NOMINAL},
        {"learner_options": {"ridge": 1e-6}},
        {"randomization": TRAINING},
    ):
        with pytest.raises(ConfigError, match="differs"):
            learn(dataclasses.replace(config, **change), tmp_path / "run", resume=True, figures=False)


def test_the_same_settings_give_the_same_run_and_other_noise_another(tmp_path):
    config = dataclasses.replace(TINY, episodes=1, max_duration=3.0)  # long enough for the expert to drop
    first = learn(config, tmp_path / "a", figures=False)
    again = learn(
        LearnConfig.from_dict(json.loads(json.dumps(config.to_dict()))), tmp_path / "b", figures=False
    )
    loud = learn(
        dataclasses.replace(config, noise=NoiseModel(seat_sigma=0.01)), tmp_path / "c", figures=False
    )
    np.testing.assert_array_equal(first.returns, again.returns)
    assert not np.array_equal(first.returns, loud.returns)


def test_domain_randomisation_draws_one_recorded_variant_per_episode_from_the_seed(tmp_path):
    """Each episode runs on config.variant's edits followed by one draw of the distribution, from the
    episode's own seeded stream: the same bytes whatever the thread count, another seed another draw."""
    config = dataclasses.replace(
        TINY, variant=ModelVariant("heavy", (BallMass(0.08),)), randomization=TRAINING
    )
    one = learn(config, tmp_path / "one", figures=False)
    two = learn(dataclasses.replace(config, nthread=2), tmp_path / "two", figures=False)
    np.testing.assert_array_equal(one.returns, two.returns)
    drawn = []
    for k in range(config.episodes):
        with (
            np.load(RunFolder(tmp_path / "one").episode_file(k)) as a,
            np.load(RunFolder(tmp_path / "two").episode_file(k)) as b,
        ):
            assert a["variant"].tobytes() == b["variant"].tobytes()
            recorded = ModelVariant.from_dict(json.loads(str(a["variant"])))
        assert recorded == episode_variant(config, k)
        assert recorded.edits[0] == BallMass(0.08) and len(recorded.edits) == 1 + len(TRAINING.factors)
        drawn.append(recorded)
    assert drawn[0] != drawn[1]
    assert episode_variant(dataclasses.replace(config, seed=4), 0) != drawn[0]
    assert RunFolder(tmp_path / "one").read_config().randomization == TRAINING
    assert episode_variant(TINY, 0) is TINY.variant  # no randomisation: the config's variant
    assert isinstance(LearnConfig.from_dict(config.to_dict()).randomization, VariantDistribution)


def test_a_config_written_before_the_settings_were_recorded_reads_as_the_defaults():
    legacy = {
        key: value
        for key, value in TINY.to_dict().items()
        if key not in ("objective", "variant", "learner_options", "randomization")
    }
    assert LearnConfig.from_dict(legacy | {"noise": True}) == TINY
    assert LearnConfig.from_dict(legacy | {"noise": False}).noise is None
    with pytest.raises(ConfigError, match="noise must be a jugglelib.sim.noise.NoiseModel or None"):
        LearnConfig(noise=True)


def test_the_session_records_its_objective_and_refuses_one_it_cannot_measure():
    config = SessionConfig(seed=1, n_rollouts=3)
    assert SessionConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    legacy = {key: value for key, value in config.to_dict().items() if key != "objective"}
    assert SessionConfig.from_dict(legacy) == config
    np.testing.assert_array_equal(config.returns([1.0, 2.5, 0.0]), [1.0, 2.5, 0.0])
    with pytest.raises(InputError, match="does not measure"):
        SessionConfig(seed=1, objective=Catches())


# ---- the command line: every setting from a file ----------------------------------------------------------------


def _write(path: Path, data) -> str:
    path.write_text(json.dumps(data))
    return str(path)


def test_learn_reads_every_setting_from_a_file(tmp_path):
    tmp = tmp_path
    files = {
        "--noise": _write(tmp / "noise.json", {"torque_sigma": [0.6, 0.6, 0.2, 0.2]}),
        "--objective": _write(tmp / "objective.json", {"kind": "catches"}),
        "--variant": _write(
            tmp / "variant.json", {"name": "heavy", "edits": [{"kind": "ball_mass", "mass": 0.08}]}
        ),
        "--learner-options": _write(tmp / "options.json", {"ridge": 1e-9}),
        "--randomize": _write(tmp / "randomize.json", TRAINING.to_dict()),
    }
    argv = ["learn", "--policy", EXPERT, "--episodes", "1", "--rollouts", "3", "--max-duration", "0.5"]
    argv += ["--algorithm", "plain-ereps", "--threads", "1", "--no-progress", "--out", str(tmp / "run")]
    assert cli.main(argv + [word for pair in files.items() for word in pair]) == 0
    config = RunFolder(tmp / "run").read_config()
    assert config.noise == NoiseModel(torque_sigma=(0.6, 0.6, 0.2, 0.2)) and config.objective == Catches()
    assert config.variant == ModelVariant("heavy", (BallMass(0.08),)) and config.learner_options == {
        "ridge": 1e-9
    }
    assert config.randomization == TRAINING


def test_a_bad_settings_file_is_a_usage_error_naming_the_field(tmp_path, capsys):
    bad = _write(tmp_path / "noise.json", {"seat_sigma": "loud"})
    with pytest.raises(SystemExit) as info:
        cli.main(["learn", "--noise", bad, "--out", str(tmp_path / "run")])
    assert info.value.code == 2
    assert (
        "argument --noise: noise.seat_sigma must be a finite number >= 0.0 (m), got 'loud'"
        in capsys.readouterr().err
    )
    with pytest.raises(SystemExit):
        cli.main(["learn", "--noise", bad, "--no-noise"])  # one or the other
    assert not (tmp_path / "run").exists()


def test_evaluate_takes_a_noise_model_and_a_variant(tmp_path, capsys):
    quiet = _write(
        tmp_path / "quiet.json",
        {"release_position_sigma": 0.0, "release_time_sigma": 0.0, "seat_sigma": 0.0, "torque_sigma": 0.0},
    )
    argv = ["evaluate", EXPERT, "--rollouts", "2", "--max-duration", "1", "--threads", "1"]
    assert cli.main([*argv, "--noise", quiet, "--json", str(tmp_path / "zero.json")]) == 0
    assert cli.main([*argv, "--no-noise", "--json", str(tmp_path / "none.json")]) == 0
    zero, none = (
        json.loads((tmp_path / f"{n}.json").read_text())["policies"]["expert"] for n in ("zero", "none")
    )
    assert zero["durations"] == none["durations"]  # zero noise is no noise
    late = _write(
        tmp_path / "late.json", {"name": "late", "edits": [{"kind": "control_delay", "delay": 0.01}]}
    )
    assert cli.main([*argv, "--no-noise", "--variant", late, "--json", str(tmp_path / "late.out.json")]) == 0
    by_cli = json.loads((tmp_path / "late.out.json").read_text())["policies"]["expert"]
    variant = ModelVariant("late", (ControlDelay(0.01),))
    direct = experiments.evaluate_policy(
        JugglingPolicy.load(EXPERT), rollouts=2, max_duration=1.0, noise=None, variant=variant, nthread=1
    )
    assert by_cli["durations"] == direct["durations"] and by_cli["catches"] == direct["catches"]
