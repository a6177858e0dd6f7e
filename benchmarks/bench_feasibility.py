"""Cost of the torque and clearance checks, and which patterns pass them.

Run: python benchmarks/bench_feasibility.py [POLICY.json ...]

Times :func:`jugglelib.sim.feasibility.check` on the shipped expert pattern (the goal: both checks
together at most 10 ms per pattern), with and without the reported inverse dynamics of the reference,
and per pattern in a batch of 25 (the learner's screening), against two baselines in the same process:
:func:`jugglelib.safety.check` of the same pattern, and one noise-free MuJoCo rollout of it in
:mod:`jugglelib.sim` over the same stretch (hold, stroke and one cycle). Then it prints, for each policy
file given (default: ``data/policies/*.json`` and every ``final_policy.json`` under ``data/results/``),
the verdict and the figures: the peak commanded torque (checked), the torque exact tracking would need
(reported), the tracking lag and the smallest clearance.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from timing import median_seconds

from jugglelib import safety, sim
from jugglelib.learning import RunFolder
from jugglelib.policy import JugglingPolicy
from jugglelib.sim import feasibility
from jugglelib.wam import JOINT_NAMES

ROOT = Path(__file__).resolve().parents[1]


def _files(arguments: list[str]) -> list[Path]:
    if arguments:
        return [Path(a) for a in arguments]
    return sorted((ROOT / "data" / "policies").glob("*.json")) + sorted(
        (ROOT / "data" / "results").rglob(RunFolder.FINAL_POLICY)
    )


def timings(policy: JugglingPolicy) -> None:
    horizon = feasibility.horizon(policy)
    check = median_seconds(lambda: feasibility.check(policy, exact=False), repeats=50)
    exact = median_seconds(lambda: feasibility.check(policy), repeats=50)
    batch = median_seconds(lambda: feasibility.check_many([policy] * 25, exact=False), repeats=5) / 25
    box = median_seconds(lambda: safety.check(policy), repeats=200)
    rollout = median_seconds(
        lambda: sim.rollouts(policy, 1, seed=0, noise=None, max_duration=horizon, nthread=1), repeats=20
    )
    print(f"feasibility.check (torque + clearance)  : {check * 1e3:7.2f} ms   (goal <= 10 ms per pattern)")
    print(f"  with the exact-tracking torque         : {exact * 1e3:7.2f} ms")
    print(f"  per pattern in a batch of 25           : {batch * 1e3:7.2f} ms   (the learner's screening)")
    print(f"safety.check (joint boxes)               : {box * 1e3:7.2f} ms   ratio {check / box:6.1f}x")
    print(
        f"one MuJoCo rollout of {horizon:.1f} s (jugglelib.sim): {rollout * 1e3:7.2f} ms   ratio {check / rollout:6.2f}x"
    )


def verdicts(files: list[Path]) -> None:
    passed = 0
    for file in files:
        policy = JugglingPolicy.load(file)
        report = feasibility.check(policy)
        passed += report.ok
        j = int(np.argmax(report.torque_ratio()))
        k = int(np.argmax(report.torque_ratio("exact")))
        print(
            f"{'pass' if report.ok else 'FAIL'}  {file.relative_to(ROOT) if file.is_relative_to(ROOT) else file}: "
            f"commanded {report.command_peak[j]:.1f} N m on {JOINT_NAMES[j]} ({report.torque_ratio()[j]:.0%}); "
            f"exact tracking {report.exact_peak[k]:.1f} N m on {JOINT_NAMES[k]} ({report.torque_ratio('exact')[k]:.0%}) "
            f"at t = {report.exact_time[k]:.3f} s; lag {report.tracking_error:.3f} rad; clearance "
            f"{report.clearance:.3f} m ({' / '.join(report.clearance_bodies)})"
        )
        for violation in report.violations:
            print(f"      {violation.describe()}")
    print(f"{passed} of {len(files)} patterns pass")


def main() -> None:
    timings(JugglingPolicy.load(ROOT / "data" / "policies" / "expert.json"))
    verdicts(_files(sys.argv[1:]))


if __name__ == "__main__":
    main()
