"""Executors: a process pool, a real local Dask cluster on loopback, and a clear error when unreachable."""

import numpy as np
import pytest

from jugglelib.executors import ExecutorError, open_executor, run_tasks


def draw(seed: int) -> list[float]:
    """A seeded task: its result depends on its seed only."""
    return np.random.default_rng(seed).normal(size=3).tolist()


SEEDS = list(range(6))


def test_results_are_identical_and_in_order_whichever_executor_ran_them():
    inline = run_tasks(draw, SEEDS)
    with open_executor(workers=2) as pool:
        pooled = run_tasks(draw, SEEDS, pool)
    with open_executor(workers=2, dask=True) as cluster:
        dasked = run_tasks(draw, SEEDS, cluster)
    assert inline == pooled == dasked


def test_longest_first_submission_keeps_the_task_order():
    with open_executor(workers=2) as pool:
        assert run_tasks(draw, SEEDS, pool, cost=lambda seed: seed) == run_tasks(draw, SEEDS)


def test_progress_callback_sees_every_task_once():
    seen = []
    run_tasks(draw, SEEDS, None, on_result=lambda i, r: seen.append(i))
    assert sorted(seen) == SEEDS


def test_unreachable_scheduler_is_a_clear_error():
    with pytest.raises(ExecutorError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:1"):
        with open_executor(scheduler="tcp://127.0.0.1:1"):
            pass


@pytest.mark.parametrize("workers", [0, -1, 1.5, True])
def test_bad_worker_counts_are_refused(workers):
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        with open_executor(workers=workers):
            pass


def test_malformed_scheduler_address_is_refused():
    with pytest.raises(ValueError, match="address like tcp://host:8786"):
        with open_executor(scheduler="localhost"):
            pass
