"""Keep a seeded random sample of a cosmic-ray session's mutants and mark the rest skipped.

The whole set (783 mutants of server, latch, jobs and transport) at up to 30 s each would take hours on
two cores; a uniform sample estimates the score without bias (the README gives it with its Wilson interval).

    python benchmarks/mutation/sample.py SESSION.sqlite --size 200 --seed 0
"""

from __future__ import annotations

import argparse

import numpy as np
from cosmic_ray.work_db import WorkDB, use_db
from cosmic_ray.work_item import WorkerOutcome, WorkResult


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session")
    parser.add_argument("--size", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with use_db(args.session, WorkDB.Mode.open) as db:
        ids = sorted(item.job_id for item in db.pending_work_items)
        keep = set(np.random.default_rng(args.seed).choice(ids, size=min(args.size, len(ids)), replace=False))
        skipped = [job for job in ids if job not in keep]
        db.set_multiple_results(skipped, WorkResult(worker_outcome=WorkerOutcome.SKIPPED))
    print(f"kept {len(keep)} of {len(ids)} mutants (seed {args.seed}); {len(skipped)} marked skipped")


if __name__ == "__main__":
    main()
