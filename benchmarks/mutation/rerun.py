"""Run the survivors of a cosmic-ray session again, against the suite as it is now (after rules were added
for them), by default against the twin paced at 1x (the rules that need real time run too), one
``cosmic-ray mutate-and-test`` each; prints each one's outcome.

    python benchmarks/mutation/rerun.py SESSION.sqlite [--jobs ID ...] [--probe="--ttl 2"]

``--jobs``: only the survivors whose job ids start with these (the non-equivalent ones; an equivalent
mutant survives any suite).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from cosmic_ray.work_db import WorkDB, use_db
from cosmic_ray.work_item import TestOutcome


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session")
    parser.add_argument("--jobs", nargs="*", default=None, help="job id prefixes (default: every survivor)")
    parser.add_argument("--probe", default="--paced", help="the probe's options (default: --paced)")
    args = parser.parse_args()
    with use_db(args.session, WorkDB.Mode.open) as db:
        survivors = [i for i, r in db.completed_work_items if r.test_outcome == TestOutcome.SURVIVED]
    if args.jobs is not None:
        survivors = [i for i in survivors if i.job_id.startswith(tuple(args.jobs))]
    for item in survivors:
        mutation = item.mutations[0]
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "cosmic_ray.cli",
                "mutate-and-test",
                str(mutation.module_path),
                mutation.operator_name,
                str(mutation.occurrence),
                f"{sys.executable} benchmarks/mutation/probe.py {args.probe}",
            ],
            capture_output=True,
            text=True,
        )
        try:
            outcome = json.loads(done.stdout.strip().splitlines()[-1]).get("test_outcome")
        except (IndexError, json.JSONDecodeError):
            outcome = f"unreadable ({done.returncode})"
        line = Path(mutation.module_path).read_text().splitlines()[mutation.start_pos[0] - 1].strip()
        print(
            f"{outcome:>9}  {mutation.module_path}:{mutation.start_pos[0]} {mutation.operator_name} #{mutation.occurrence}: {line[:90]}"
        )


if __name__ == "__main__":
    main()
