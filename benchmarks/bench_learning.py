"""A full learn run against raw batched mujoco.rollout, and a seed study on 1 vs 2 Dask workers.

    python benchmarks/bench_learning.py [--episodes 20] [--rollouts 25] [--seeds 4]

1. ``learn`` (the paper's protocol, seed 0, 2 simulation threads) into a temporary run folder: wall time.
   Baseline, in the same process: raw ``mujoco.rollout.Rollout`` (2 threads) simulating the same number of
   physics steps -- the juggling steps the run needed, sum(returns) / dt -- in batches of ``--rollouts``
   with precomputed controls of the learned pattern. Goal (this project's): learn <= 1.5 x raw.
2. A batch-size seed study (``--seeds`` seeds x N = 10, 25, ``--study-episodes`` episodes) on a local Dask cluster of 1 worker and of 2
   workers, same tasks. Goal: 2 workers >= 1.8 x faster than 1; the results must be identical.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_rollouts import initial_states, raw_rollout

from jugglelib.executors import open_executor
from jugglelib.experiments import batch_size_study
from jugglelib.learning import LearnConfig, RunFolder, learn
from jugglelib.policy import JugglingPolicy
from jugglelib.sim import load_model
from jugglelib.sim.model import controls
from jugglelib.wam import wam4

EXPERT = Path(__file__).resolve().parents[1] / "data" / "policies" / "expert.json"


def raw_equivalent(policy: JugglingPolicy, total_steps: int, batch: int, nthread: int) -> float:
    """Seconds raw mujoco.rollout takes for ``total_steps`` physics steps in batches of ``batch`` rollouts."""
    model = load_model()
    dt = wam4().control_dt
    nstep = max(1, int(np.ceil(total_steps / batch)))
    q, qd, _ = policy.reference(np.arange(nstep) * dt)
    control = np.broadcast_to(controls(q, qd), (batch, nstep, model.nu)).copy()
    states = initial_states(model, policy, batch)
    start = time.perf_counter()
    raw_rollout(model, states, control, nthread)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--rollouts", type=int, default=25)
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--study-episodes", type=int, default=6)
    args = parser.parse_args()
    dt = wam4().control_dt
    with tempfile.TemporaryDirectory() as tmp:
        config = LearnConfig(
            policy=str(EXPERT), episodes=args.episodes, rollouts=args.rollouts, seed=0, nthread=2
        )
        start = time.perf_counter()
        result = learn(config, Path(tmp) / "run", figures=False)
        learn_seconds = time.perf_counter() - start
        steps = int(round(result.returns.sum() / dt))
        final = RunFolder(Path(tmp) / "run").final_policy()
        raw_seconds = raw_equivalent(final, steps, args.rollouts, nthread=2)
        print(
            f"learn: {args.episodes} x {args.rollouts} rollouts, {steps:,} juggling steps ({steps * dt:.0f} s simulated)"
        )
        print(f"  learn wall time          {learn_seconds:8.1f} s")
        print(f"  raw mujoco.rollout       {raw_seconds:8.1f} s  (same steps, 2 threads)")
        print(f"  ratio learn / raw        {learn_seconds / raw_seconds:8.2f}   goal <= 1.5")

        short = dataclasses.replace(config, episodes=args.study_episodes, rollouts=10, nthread=1)
        seeds = range(args.seeds)
        timings, reports = {}, {}
        for workers in (1, 2):
            with open_executor(workers=workers, dask=True) as executor:
                start = time.perf_counter()
                reports[workers] = batch_size_study(
                    short, Path(tmp) / f"dask{workers}", sizes=[10, 25], seeds=seeds, executor=executor
                )
                timings[workers] = time.perf_counter() - start
        same = reports[1]["runs"] == reports[2]["runs"]
        print(f"seed study: {2 * args.seeds} learn runs ({args.study_episodes} episodes), local Dask cluster")
        print(f"  1 worker                 {timings[1]:8.1f} s")
        print(f"  2 workers                {timings[2]:8.1f} s")
        print(
            f"  speed-up                 {timings[1] / timings[2]:8.2f}   goal >= 1.8; identical results: {same}"
        )


if __name__ == "__main__":
    main()
