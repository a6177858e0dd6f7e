"""A run's research settings reach every consumer: a run with a non-default model variant and noise model
is screened, evaluated, filmed, served by the twin and predicted by the flight model with those settings.

Each consumer is compared with the same computation given the settings explicitly (it saw them) and, where
the settings change the outcome, with the defaults (the comparison has teeth)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from jugglelib import cli, experiments, render
from jugglelib.learning import LearnConfig, RunFolder, learn
from jugglelib.policy import JugglingPolicy
from jugglelib.robot.backend import AbortSignal, policy_reference
from jugglelib.robot.protocol import RolloutKey
from jugglelib.robot.sim_backend import SimBackend
from jugglelib.safety import check
from jugglelib.sim import RolloutOptions, feasibility, rollouts
from jugglelib.sim.flight import FlightModel
from jugglelib.sim.model import controls, nominal_controller
from jugglelib.sim.noise import NoiseModel
from jugglelib.sim.variant import (
    BallMass,
    BallRadius,
    ControlDelay,
    ModelVariant,
    PDGains,
    plant,
)
from jugglelib.validate import InputError

ROOT = Path(__file__).resolve().parents[1]
EXPERT = ROOT / "data" / "policies" / "expert.json"
HEAVY = 0.0804  # kg, the nominal 0.067 kg + 20 % (jugglelib.sim.variant.BallMass)
#: the run's settings: a heavier ball and a softer PD (the robustness study's +-20 %), and a noisier launcher
VARIANT = ModelVariant("heavy ball, soft PD", (BallMass(HEAVY), PDGains(kp_scale=0.8, kd_scale=0.8)))
NOISE = NoiseModel(release_position_sigma=0.02, release_time_sigma=0.0, seat_sigma=0.0, torque_sigma=0.0)


@pytest.fixture(scope="module")
def expert():
    return JugglingPolicy.load(EXPERT)


@pytest.fixture(scope="module")
def config():
    return LearnConfig(
        policy=str(EXPERT),
        episodes=2,
        rollouts=4,
        max_duration=1.0,
        seed=3,
        noise=NOISE,
        variant=VARIANT,
        nthread=1,
    )


@pytest.fixture(scope="module")
def run(config, tmp_path_factory):
    out = tmp_path_factory.mktemp("consumers") / "run"
    learn(config, out, figures=False)
    return out


# ---- screening: the torques of the run's model ------------------------------------------------------


def test_learning_screens_its_samples_on_the_runs_variant(config, expert, tmp_path):
    """A run on a stiff PD (5 x the gains) refuses exactly the samples whose commanded torques exceed the
    limits on that PD, among them samples the nominal PD passes. (That the check's torques are those the
    variant's scene applies: ``tests/test_feasibility.py``, the commanded torque test.)"""
    stiff = ModelVariant("stiff PD", (PDGains(kp_scale=5.0, kd_scale=5.0),))
    config = dataclasses.replace(config, episodes=1, rollouts=8, max_duration=0.5, seed=1, variant=stiff)
    learn(config, tmp_path / "stiff", figures=False)
    with np.load(RunFolder(tmp_path / "stiff").episode_file(0)) as data:
        thetas, safe = data["thetas"], data["safe"]
    policies = [expert.from_vector(theta) for theta in thetas]
    assert all(check(p, raise_on_violation=False).ok for p in policies)  # only the dynamics decide here
    on_variant = [feasibility.check(p, exact=False, variant=stiff).ok for p in policies]
    on_nominal = [feasibility.check(p, exact=False).ok for p in policies]
    np.testing.assert_array_equal(safe, on_variant)
    assert any(n and not v for n, v in zip(on_nominal, on_variant, strict=True))


# ---- evaluation -------------------------------------------------------------------------------------


def test_a_studys_evaluation_runs_with_the_runs_settings(config, run):
    task = experiments.SeedTask(config, str(run), eval_rollouts=4, eval_max_duration=2.0)
    result = experiments.run_seed(task)
    final = RunFolder(run).final_policy()
    explicit = experiments.evaluate_policy(
        final, rollouts=4, seed=config.seed, noise=NOISE, variant=VARIANT, max_duration=2.0, nthread=1
    )
    default = experiments.evaluate_policy(final, rollouts=4, seed=config.seed, max_duration=2.0, nthread=1)
    assert result["final_durations"] == explicit["durations"]
    assert explicit["durations"] != default["durations"]


# ---- the learning video ------------------------------------------------------------------------------


def test_the_learning_videos_rollouts_run_with_the_runs_settings(config, run, expert):
    (clip,) = render.learning_clips(run, episodes=(1,), duration=1.0)
    options = RolloutOptions(noise=NOISE, variant=VARIANT)
    explicit = render.rollout_clip(expert, seed=0, duration=1.0, options=options)
    default = render.rollout_clip(expert, seed=0, duration=1.0)
    np.testing.assert_array_equal(clip.arm_q, explicit.arm_q)
    np.testing.assert_array_equal(clip.balls, explicit.balls)
    assert not np.array_equal(clip.balls, default.balls)


# ---- the twin ----------------------------------------------------------------------------------------


def _twin_rollout(backend, policy, duration):
    key = RolloutKey.of(policy, duration, episode=0, index=0, attempt=0)
    reference = policy_reference(policy, duration, 0.002)
    return backend.run(reference, abort=AbortSignal(), tracking_limit=1.0, rollout=key)


@pytest.mark.parametrize(
    "variant",
    [
        ModelVariant("heavy ball", (BallMass(HEAVY),)),
        VARIANT,  # the PD gains: the twin steps the variant's controller
        ModelVariant("late, big ball", (ControlDelay(0.005), BallRadius(0.0425))),
    ],
    ids=lambda v: v.name,
)
def test_the_twin_simulates_the_variant(expert, variant):
    """A noise-free twin rollout is the simulation's, bit for bit, on the variant too: its model, its PD
    gains and control delay, its balls."""
    recording = rollouts(expert, 1, noise=None, variant=variant, max_duration=1.0, record=True).recording
    nominal = rollouts(expert, 1, noise=None, max_duration=1.0, record=True).recording
    run = _twin_rollout(SimBackend(speed=math.inf, noise=None, variant=variant), expert, 1.0)
    n = 400
    np.testing.assert_array_equal(run.q[:n], recording.arm_q[0, :n])
    assert not np.array_equal(run.q[:n], nominal.arm_q[0, :n])


def test_the_twin_refuses_what_is_not_a_variant():
    with pytest.raises(TypeError, match="ModelVariant"):
        SimBackend(speed=math.inf, noise=None, variant={"name": "heavy"})


def test_serve_sim_passes_its_variant_and_noise_to_the_twin(tmp_path, monkeypatch, capsys):
    heavy = ModelVariant("heavy ball", (BallMass(HEAVY),))
    (tmp_path / "variant.json").write_text(json.dumps(heavy.to_dict()))
    (tmp_path / "noise.json").write_text(json.dumps(NOISE.to_dict()))
    seen = {}

    def capture(**kwargs):
        seen.update(kwargs)
        raise InputError("captured")

    monkeypatch.setattr("jugglelib.robot.sim_backend.SimBackend", capture)
    argv = ["serve", "--sim", "--insecure", "--variant", str(tmp_path / "variant.json")]
    assert cli.main([*argv, "--noise", str(tmp_path / "noise.json")]) == 2
    assert "captured" in capsys.readouterr().err
    assert seen["variant"] == heavy and seen["noise"] == NOISE


# ---- the flight model ----------------------------------------------------------------------------------


def test_the_flight_model_predicts_the_variant(expert):
    """Its ball mass and PD are the variant's, and so are its predictions: the funnel's path under the
    softer PD is the one a noise-free rollout on the variant records."""
    model = FlightModel(VARIANT)
    assert model.ball_mass == pytest.approx(HEAVY)
    np.testing.assert_allclose(model.controller.kp, 0.8 * nominal_controller().kp)
    prediction = model.predict(expert)
    nominal = FlightModel().predict(expert)
    duration = 0.002 * math.ceil(0.2 / 0.002)
    seat = rollouts(
        expert, 1, noise=None, variant=VARIANT, max_duration=duration, record=True
    ).recording.seat[0]
    k = int(round(0.1 / 0.002))  # during the stroke, before anything is thrown or caught: ball 1 held
    assert np.linalg.norm(prediction.seat_path[k] - seat[k]) < 1e-3
    assert np.linalg.norm(nominal.seat_path[k] - seat[k]) > np.linalg.norm(prediction.seat_path[k] - seat[k])


def test_the_pd_law_has_one_source():
    """The controls every consumer computes are the compiled model's gains times the reference: the
    model file's actuators, the one source of the gains."""
    q, qd = np.full((3, 4), 0.1), np.full((3, 4), -0.2)
    model = mujoco.MjModel.from_xml_path(str(ROOT / "jugglelib" / "assets" / "wam4" / "scene.xml"))
    kp = -model.actuator_biasprm[plant().layout.actuators, 1]
    kd = -model.actuator_biasprm[plant().layout.actuators, 2]
    np.testing.assert_array_equal(controls(q, qd), kp * q + kd * qd)
    soft = plant(VARIANT).controller
    np.testing.assert_allclose(controls(q, qd, soft), 0.8 * (kp * q + kd * qd))
    assert dataclasses.replace(soft, delay=0.01).reference_time(np.array([0.0, 0.02]))[1] == pytest.approx(
        0.01
    )
