"""The learning protocol: run folder, resume equals uninterrupted, unsafe samples, and the CLI's errors."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jugglelib.learning import ConfigError, LearnConfig, RunFolder, evaluate_thetas, learn, learn_or_resume
from jugglelib.policy import JugglingPolicy

ROOT = Path(__file__).parents[1]
EXPERT = str(ROOT / "data" / "policies" / "expert.json")
SMALL = LearnConfig(policy=EXPERT, episodes=3, rollouts=6, max_duration=2.0, seed=4, nthread=1)


def learner_state(out: Path, episode: int) -> dict:
    return json.loads(RunFolder(out).learner_file(episode).read_text())


def test_run_folder_holds_config_rollouts_states_policy_and_figure(tmp_path):
    result = learn(SMALL, tmp_path / "run")
    run = tmp_path / "run"
    assert json.loads(RunFolder(run).config_file.read_text()) == SMALL.to_dict()
    for k in range(SMALL.episodes):
        with np.load(RunFolder(run).episode_file(k)) as data:
            assert data["thetas"].shape == (6, 21) and data["returns"].shape == (6,)
            assert np.all((data["returns"] >= 0) & (data["returns"] <= SMALL.max_duration))
    final = RunFolder(run).final_policy()
    np.testing.assert_array_equal(final.mean, result.mean)
    np.testing.assert_array_equal(final.to_vector(), result.mean)
    assert RunFolder(run).learning_curve_file.stat().st_size > 1000
    assert result.returns.shape == (3, 6)


def test_resume_after_interruption_equals_uninterrupted_run(tmp_path):
    whole = learn(SMALL, tmp_path / "whole", figures=False)

    def interrupt_after_first(k, returns):
        if k == 0:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        learn(SMALL, tmp_path / "part", on_episode=interrupt_after_first, figures=False)
    assert RunFolder(tmp_path / "part").completed_episodes() == 1
    resumed = learn(SMALL, tmp_path / "part", resume=True, figures=False)
    np.testing.assert_array_equal(resumed.mean, whole.mean)
    np.testing.assert_array_equal(resumed.cov, whole.cov)
    np.testing.assert_array_equal(resumed.returns, whole.returns)
    assert learner_state(tmp_path / "part", 2) == learner_state(tmp_path / "whole", 2)


def test_a_run_folder_keeps_its_start_policy_so_resume_works_from_anywhere(tmp_path, monkeypatch):
    """The start policy is stored as the relative path it was given, and copied into the folder: resuming
    from another working folder (where that path leads nowhere) ends as the uninterrupted run."""
    monkeypatch.chdir(ROOT)
    config = LearnConfig(
        policy="data/policies/expert.json", episodes=2, rollouts=6, max_duration=2.0, seed=4, nthread=1
    )
    whole = learn(config, tmp_path / "whole", figures=False)

    def interrupt(k, evaluation):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        learn(config, tmp_path / "part", on_episode=interrupt, figures=False)
    monkeypatch.chdir(tmp_path)
    assert not Path(config.policy).exists()
    folder = RunFolder(tmp_path / "part")
    copy, original = folder.start_policy(), JugglingPolicy.load(ROOT / config.policy)
    for name in ("to_full_vector", "mean", "cov"):
        a, b = getattr(copy, name), getattr(original, name)
        np.testing.assert_array_equal(a() if callable(a) else a, b() if callable(b) else b)
    resumed = learn(config, folder.out, resume=True, figures=False)
    np.testing.assert_array_equal(resumed.mean, whole.mean)
    np.testing.assert_array_equal(resumed.returns, whole.returns)


def test_learn_or_resume_and_the_finished_check(tmp_path):
    folder = RunFolder(tmp_path / "run")
    assert not folder.finished(SMALL)

    def interrupt_after_second(k, evaluation):
        if k == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        learn_or_resume(SMALL, folder.out, on_episode=interrupt_after_second, figures=False)
    assert folder.completed_episodes() == 2 and not folder.finished(SMALL)
    result = learn_or_resume(SMALL, folder.out, figures=False)  # resumes
    assert folder.finished(SMALL) and folder.finished(dataclasses.replace(SMALL, nthread=2))
    assert not folder.finished(dataclasses.replace(SMALL, epsilon=1.0))
    np.testing.assert_array_equal(folder.final_policy().mean, result.mean)
    with pytest.raises(ConfigError, match="differs"):
        learn_or_resume(dataclasses.replace(SMALL, epsilon=1.0), folder.out, figures=False)


def test_episodes_count_from_0_in_the_folder_and_the_sampling_mean_is_the_one_before(tmp_path):
    """Episode k's rollouts were drawn from the start's Gaussian (k = 0) or the learner's after episode
    k - 1: the mean of its samples' Gaussian is what RunFolder.sampling_mean(k) returns."""
    learn(SMALL, tmp_path / "run", figures=False)
    folder = RunFolder(tmp_path / "run")
    start = JugglingPolicy.load(SMALL.policy)
    np.testing.assert_array_equal(folder.sampling_mean(0), start.mean)
    for k in (1, 2):
        state = learner_state(folder.out, k - 1)
        np.testing.assert_array_equal(folder.sampling_mean(k), np.array(state["mean"]))
    assert folder.episode_file(0).name == "episode_000.npz" and folder.completed_episodes() == SMALL.episodes


@pytest.mark.slow
def test_killed_cli_run_resumes_to_the_same_result(tmp_path):
    args = [
        sys.executable,
        "-m",
        "jugglelib",
        "learn",
        "--policy",
        EXPERT,
        "--episodes",
        "20",
        "--rollouts",
        "6",
        "--max-duration",
        "2",
        "--seed",
        "9",
        "--threads",
        "1",
        "--no-progress",
    ]
    subprocess.run(args + ["--out", str(tmp_path / "whole")], check=True, cwd=ROOT, capture_output=True)
    run = tmp_path / "killed"
    proc = subprocess.Popen(
        args + ["--out", str(run)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.monotonic() + 120
    while not RunFolder(run).learner_file(1).exists():
        assert proc.poll() is None, "the run ended before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.001)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert RunFolder(run).completed_episodes() < 20
    subprocess.run(
        [sys.executable, "-m", "jugglelib", "learn", "--out", str(run), "--resume", "--no-progress"],
        check=True,
        cwd=ROOT,
        capture_output=True,
    )
    assert learner_state(run, 19) == learner_state(tmp_path / "whole", 19)
    a = RunFolder(run).final_policy()
    b = RunFolder(tmp_path / "whole").final_policy()
    np.testing.assert_array_equal(a.cov, b.cov)


def test_the_thread_count_does_not_change_the_result(tmp_path):
    one = learn(
        LearnConfig.from_dict(SMALL.to_dict() | {"episodes": 2, "nthread": 1}), tmp_path / "a", figures=False
    )
    two = learn(
        LearnConfig.from_dict(SMALL.to_dict() | {"episodes": 2, "nthread": 2}), tmp_path / "b", figures=False
    )
    np.testing.assert_array_equal(one.returns, two.returns)
    np.testing.assert_array_equal(one.mean, two.mean)


def test_unsafe_samples_score_zero_without_simulation():
    expert = JugglingPolicy.load(EXPERT)
    thetas = np.tile(expert.to_vector(), (3, 1))
    thetas[1, expert.parameter_names.index("cycle.duration.catch_to_throw [s]")] = 0.03  # too fast
    thetas[2, expert.parameter_names.index("cycle.duration.catch_to_throw [s]")] = -1.0  # malformed
    evaluation = evaluate_thetas(expert, thetas, seed=0, max_duration=1.0)
    assert evaluation.safe.tolist() == [True, False, False]
    assert evaluation.durations[1] == evaluation.durations[2] == 0.0
    assert "catch_2->throw_2" in evaluation.reasons[1] and "must be > 0 s" in evaluation.reasons[2]
    assert evaluation.durations[0] > 0


def test_an_existing_run_is_never_overwritten(tmp_path):
    learn(LearnConfig.from_dict(SMALL.to_dict() | {"episodes": 1}), tmp_path / "run", figures=False)
    with pytest.raises(ConfigError, match="already holds a run"):
        learn(SMALL, tmp_path / "run")
    with pytest.raises(ConfigError, match="differs"):
        learn(LearnConfig.from_dict(SMALL.to_dict() | {"seed": 5}), tmp_path / "run", resume=True)


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"episodes": 0}, "episodes must be an integer >= 1, got 0"),
        ({"rollouts": 1}, "rollouts must be an integer >= 2, got 1"),
        ({"epsilon": -2.0}, r"epsilon must be a finite number > 0 \(nats\), got -2.0"),
        ({"max_duration": float("nan")}, "max_duration must be a finite number > 0"),
        ({"algorithm": "ppo"}, "algorithm must be one of"),
        ({"seed": -1}, "seed must be an integer >= 0"),
    ],
)
def test_bad_settings_are_refused(changes, match):
    with pytest.raises(ConfigError, match=match):
        LearnConfig.from_dict(SMALL.to_dict() | changes)


@pytest.mark.parametrize(
    "args, message",
    [
        (["learn", "--policy", "missing.json"], "no such policy file: missing.json"),
        (["learn", "--rollouts", "-3"], "expected an integer >= 1, got -3"),
        (["learn", "--epsilon", "inf"], "expected a finite number > 0"),
        (["learn", "--resume"], "--resume needs --out DIR"),
        (["evaluate", "missing.json"], "no such policy file"),
        (
            ["sweep", "--scheduler", "tcp://127.0.0.1:1", "--seeds", "1", "--episodes", "1", "--no-progress"],
            "cannot reach the Dask scheduler",
        ),
    ],
)
def test_cli_bad_arguments_give_a_message_and_nonzero_exit_not_a_traceback(args, message, run_cli):
    result = run_cli(*args)
    assert result.returncode != 0
    assert message in result.stderr
    assert "Traceback" not in result.stderr


def test_cli_learn_writes_json(tmp_path, run_cli):
    result = run_cli(
        "learn",
        "--episodes",
        "2",
        "--rollouts",
        "4",
        "--max-duration",
        "1",
        "--out",
        str(tmp_path / "r"),
        "--json",
        str(tmp_path / "r.json"),
        "--no-progress",
    )
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert len(report["episode_mean_return"]) == 2 and Path(report["final_policy"]).exists()
