"""Shortened versions of every experiment subcommand, executor independence, and the results table."""

import json
from pathlib import Path

import numpy as np
import pytest

from jugglelib.executors import open_executor
from jugglelib.experiments import ablation_study, batch_size_study, endurance, evaluate_policy, results_table
from jugglelib.learning import LearnConfig
from jugglelib.policy import JugglingPolicy

ROOT = Path(__file__).parents[1]
EXPERT = str(ROOT / "data" / "policies" / "expert.json")
TINY = LearnConfig(policy=EXPERT, episodes=2, rollouts=4, max_duration=1.5, seed=0)


def test_a_seed_study_gives_identical_results_on_every_executor(tmp_path):
    serial = batch_size_study(TINY, tmp_path / "serial", sizes=[3, 4], seeds=[0, 1])
    with open_executor(workers=2) as pool:
        pooled = batch_size_study(TINY, tmp_path / "pool", sizes=[3, 4], seeds=[0, 1], executor=pool)
    with open_executor(workers=2, dask=True) as cluster:
        dasked = batch_size_study(TINY, tmp_path / "dask", sizes=[3, 4], seeds=[0, 1], executor=cluster)
    assert serial["runs"] == pooled["runs"] == dasked["runs"]
    assert (tmp_path / "dask" / "batch_size.png").exists()
    assert set(serial["final_mean_duration"]) == {"3", "4"} and len(serial["final_mean_duration"]["3"]) == 2


def test_finished_seeds_are_reused_when_a_study_is_rerun(tmp_path):
    first = batch_size_study(TINY, tmp_path, sizes=[3], seeds=[0])
    stamp = (
        (tmp_path / "runs" / "rollouts_3" / "seed_000" / "learner" / "episode_001.json").stat().st_mtime_ns
    )
    again = batch_size_study(TINY, tmp_path, sizes=[3], seeds=[0])
    assert first["runs"] == again["runs"]
    assert (
        tmp_path / "runs" / "rollouts_3" / "seed_000" / "learner" / "episode_001.json"
    ).stat().st_mtime_ns == stamp


def test_ablation_runs_every_algorithm_on_the_same_seeds(tmp_path):
    report = ablation_study(TINY, tmp_path, algorithms=["ereps", "plain-ereps", "cma-es"], seeds=[0])
    assert report["algorithms"] == ["ereps", "plain-ereps", "cma-es"]
    assert all(len(report["median_kl"][a]) == TINY.episodes for a in report["algorithms"])
    # the constrained update never exceeds the bound; its KL is computed by the learner itself
    assert max(report["median_kl"]["ereps"]) <= TINY.epsilon * (1 + 1e-9)
    assert (tmp_path / "ablation.png").exists()


def test_evaluation_and_endurance_report_durations_and_catches():
    expert = JugglingPolicy.load(EXPERT)
    e = evaluate_policy(expert, rollouts=3, max_duration=2.0, seed=1)
    assert len(e["durations"]) == len(e["catches"]) == 3
    assert np.isclose(e["mean_duration"], np.mean(e["durations"]))
    again = evaluate_policy(expert, rollouts=3, max_duration=2.0, seed=1)
    assert again == e
    report = endurance(expert, tries=2, max_duration=3.0, seed=1)
    assert len(report["durations"]) == 2 and all(0 < d <= 3.0 for d in report["durations"])


def test_results_table_marks_missing_studies_and_fills_present_ones(tmp_path):
    table = results_table(tmp_path)
    assert table.count("not run yet") == 4
    batch_size_study(TINY, tmp_path / "batch_size", sizes=[25], seeds=[0])
    table = results_table(tmp_path)
    assert "learning (N = 25, 20 episodes)" in table and table.count("not run yet") == 3
    from jugglelib.learning import learn

    learn(TINY, tmp_path / "learn", figures=False)
    assert "learning curve (Figure 4; seed 0)" in results_table(tmp_path)


def test_results_table_summarises_an_evaluation_over_seeds(tmp_path):
    from jugglelib.io import atomic_write_json

    def entry(durations):
        return {
            "rollouts": len(durations),
            "max_duration": 120.0,
            "durations": durations,
            "mean_duration": float(np.mean(durations)),
            "full_duration_fraction": float(np.mean(np.array(durations) >= 120.0)),
        }

    atomic_write_json(
        tmp_path / "evaluation_seeds" / "evaluation.json",
        {
            "policies": {
                "learned (ereps, seed 0)": entry([120.0, 60.0]),
                "learned (ereps, seed 1)": entry([120.0, 120.0]),
                "learned (ereps, seed 2)": entry([30.0, 120.0]),
                "hand_tuned": entry([100.0, 110.0]),
            }
        },
    )
    row = next(
        line for line in results_table(tmp_path).splitlines() if line.startswith("| evaluation over seeds")
    )
    # learned means 90, 120, 75 s: mean 95, median 90, one of three at the cap in every rollout
    assert "mean 95.00 s, median 90.00 s, range 75.00-120.00 s, 1 of 3 reach 120 s in all 2 rollouts" in row
    assert "hand_tuned 105.00 s" in row


def test_results_table_summarises_endurance_over_seeds(tmp_path):
    from jugglelib.io import atomic_write_json

    for seed, durations, catches in ((1, [1980.0, 600.0], [4000, 1200]), (2, [60.0, 90.0], [120, 180])):
        atomic_write_json(
            tmp_path / "endurance_seeds" / f"seed_{seed:03d}" / "endurance.json",
            {
                "policy": f"learned (ereps, seed {seed})",
                "tries": 2,
                "max_duration": 1980.0,
                "durations": durations,
                "catches": catches,
            },
        )
    row = next(
        line for line in results_table(tmp_path).splitlines() if line.startswith("| endurance over seeds")
    )
    assert "learned (ereps, seed 1): 1 of 2 tries reach 33 min (longest 33.0 min, 4000 catches)" in row
    assert "learned (ereps, seed 2): 0 of 2 tries reach 33 min (longest 1.5 min, 180 catches)" in row


@pytest.mark.slow
@pytest.mark.parametrize(
    "args",
    [
        ["evaluate", EXPERT, "--rollouts", "2", "--max-duration", "2"],
        ["endurance", EXPERT, "--tries", "1", "--max-duration", "2"],
        [
            "sweep",
            "--sizes",
            "3",
            "--seeds",
            "1",
            "--episodes",
            "1",
            "--max-duration",
            "1",
            "--serial",
            "--no-progress",
        ],
        [
            "ablation",
            "--seeds",
            "1",
            "--episodes",
            "1",
            "--rollouts",
            "3",
            "--max-duration",
            "1",
            "--workers",
            "2",
            "--no-progress",
        ],
    ],
    ids=["evaluate", "endurance", "sweep", "ablation"],
)
def test_every_subcommand_runs_shortened_and_writes_json(tmp_path, args, run_cli):
    if args[0] in {"sweep", "ablation"}:
        args = [*args, "--out", str(tmp_path / "out")]
    result = run_cli(*args, "--json", str(tmp_path / "r.json"))
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert report
    if args[0] == "evaluate":
        (only,) = report["policies"].values()
        assert len(only["durations"]) == len(only["catches"]) == 2


def test_report_fills_the_readme_section(tmp_path, run_cli):
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- results:start -->\nold\n<!-- results:end -->\nend\n")
    result = run_cli("report", "--results", str(tmp_path / "none"), "--readme", str(readme))
    assert result.returncode == 0, result.stderr
    text = readme.read_text()
    assert text.startswith("intro\n<!-- results:start -->\n| claim |") and text.endswith(
        "<!-- results:end -->\nend\n"
    )
    assert "old" not in text
