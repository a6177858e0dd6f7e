"""Keep a seeded random sample of a cosmic-ray session's mutants and mark the rest skipped.

The whole set (about 800 mutants of server, latch, jobs and transport) at up to 30 s each would take hours
on two cores; a uniform sample estimates the score without bias (the README gives it with its Wilson
interval). Mutants inside annotations are left out first and counted as equivalent: these modules use
``from __future__ import annotations``, so an annotation is never evaluated and its mutant cannot change
behaviour. The order is a function of the code alone (module, operator, occurrence), so the same seed
picks the same mutants from a fresh ``cosmic-ray init`` of the same code.

    python benchmarks/mutation/sample.py SESSION.sqlite --size 150 --seed 0
"""

from __future__ import annotations

import argparse
import ast
from pathlib import Path

import numpy as np
from cosmic_ray.work_db import WorkDB, use_db
from cosmic_ray.work_item import WorkerOutcome, WorkResult


def annotation_spans(path: Path) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """(start, end) (line, column) of every annotation in the module at ``path``."""
    spans = []
    for node in ast.walk(ast.parse(path.read_text())):
        notes = []
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            notes.append(node.returns)
        if isinstance(node, ast.arg | ast.AnnAssign):
            notes.append(node.annotation)
        spans += [
            ((n.lineno, n.col_offset), (n.end_lineno, n.end_col_offset)) for n in notes if n is not None
        ]
    return spans


def in_annotation(item, spans: dict) -> bool:
    mutation = item.mutations[0]
    path = Path(mutation.module_path)
    spans.setdefault(path, annotation_spans(path))
    return any(start <= tuple(mutation.start_pos) < end for start, end in spans[path])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session")
    parser.add_argument("--size", type=int, default=150)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with use_db(args.session, WorkDB.Mode.open) as db:
        spans: dict = {}
        items = sorted(
            db.pending_work_items,
            key=lambda i: (
                str(i.mutations[0].module_path),
                i.mutations[0].operator_name,
                i.mutations[0].occurrence,
            ),
        )
        notes = [i for i in items if in_annotation(i, spans)]
        rest = [i for i in items if not in_annotation(i, spans)]
        rng = np.random.default_rng(args.seed)
        keep = {rest[k].job_id for k in rng.choice(len(rest), size=min(args.size, len(rest)), replace=False)}
        skipped = [i.job_id for i in items if i.job_id not in keep]
        db.set_multiple_results(skipped, WorkResult(worker_outcome=WorkerOutcome.SKIPPED))
    print(
        f"{len(items)} mutants: {len(notes)} in annotations (equivalent), {len(rest)} others; kept a sample "
        f"of {len(keep)} (seed {args.seed}), {len(skipped)} marked skipped"
    )


if __name__ == "__main__":
    main()
