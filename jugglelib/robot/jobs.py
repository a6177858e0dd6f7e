"""Motion jobs of the robot server: the job record, the idempotency store, and the worker that runs them.

* :class:`JobStore` keeps the last ``results_kept`` finished jobs by id and remembers every rollout key
  it ever ran, so a repeated ``execute`` gets the first run's result and never moves the arm again
  (docs/robot-protocol.md, section 4, "RolloutKey").
* :class:`Worker` runs one job at a time on the backend in its own thread (and keeps a paced twin
  stepping when idle); the server learns of each finished job through a callback.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

from jugglelib.robot.backend import AbortSignal, Reference, RobotBackend, RobotFault, RunLog
from jugglelib.robot.protocol import (
    IdempotencyConflictError,
    JobKind,
    JobStatus,
    ResultGoneError,
    RolloutKey,
)

log = logging.getLogger("jugglelib.robot.server")
_IDLE = 0.02  # s: the worker's idle step (a paced twin is stepped this long between checks for jobs)


@dataclass(eq=False)
class Job:
    id: str
    kind: JobKind
    reference: Reference
    key: RolloutKey | None = None
    abort: AbortSignal = field(default_factory=AbortSignal)
    done: threading.Event = field(default_factory=threading.Event)
    status: JobStatus = JobStatus.QUEUED
    reason: str | None = None
    log: RunLog | None = None
    fault: bool = False  # it ended in a robot fault or a backend error

    @property
    def finished(self) -> bool:
        return self.done.is_set()

    @property
    def self_aborted(self) -> bool:
        """The backend aborted it on its own (its tracking error), not the server (stop, hold, lost client)."""
        return self.status == JobStatus.ABORTED and not self.fault and not self.abort.is_set()


class JobStore:
    """Jobs by id (the finished ones up to ``kept``) and the trajectory hash of every rollout key run."""

    def __init__(self, kept: int):
        self._kept = kept
        self._jobs: collections.OrderedDict[str, Job] = collections.OrderedDict()
        self._gone: set[str] = set()
        self._attempts: dict[tuple[str, int, int, int], str] = {}  # RolloutKey.sample -> trajectory hash

    def get(self, job_id: str) -> Job | None:
        self._evict()
        return self._jobs.get(job_id)

    def gone(self, job_id: str) -> bool:
        """It finished here, but its log was dropped."""
        self._evict()
        return job_id in self._gone

    def replay_of(self, key: RolloutKey) -> Job | None:
        """The job that already ran ``key`` (None if it never ran); ResultGoneError if it ran but its log
        was dropped, IdempotencyConflictError if its (session, episode, index, attempt) ran another hash."""
        job = self.get(key.rollout_id)
        if job is not None:
            return job
        if key.rollout_id in self._gone:
            raise ResultGoneError(
                f"rollout {key.rollout_id} ran on this server, but its log was dropped",
                details={"job": key.rollout_id},
            )
        earlier = self._attempts.get(key.sample)
        if earlier is not None and earlier != key.trajectory_hash:
            raise IdempotencyConflictError(
                f"{'session ' + repr(key.session) + ', ' if key.session else ''}"
                f"episode {key.episode}, index {key.index}, attempt {key.attempt} already ran a trajectory with "
                f"hash {earlier[:12]}..., not {key.trajectory_hash[:12]}...",
                details={"hash": earlier},
            )
        return None

    def add(self, job: Job) -> None:
        self._jobs[job.id] = job
        if job.key is not None:
            self._attempts[job.key.sample] = job.key.trajectory_hash
        self._evict()

    def _evict(self) -> None:
        """Drop the logs of all but the last ``kept`` finished jobs (their ids stay known as gone)."""
        finished = [job_id for job_id, kept in self._jobs.items() if kept.finished]
        for job_id in finished[: max(0, len(finished) - self._kept)]:
            del self._jobs[job_id]
            self._gone.add(job_id)


class Worker:
    """Runs jobs one at a time on ``backend`` in a thread; ``finished(job)`` is called after each."""

    def __init__(self, backend: RobotBackend, tracking_limit: float, finished: Callable[[Job], None]):
        self.backend, self._tracking_limit, self._finished = backend, tracking_limit, finished
        self._queue: queue.Queue[Job] = queue.Queue()
        self._lock = threading.Lock()
        self._active: Job | None = None
        self.executions = 0  # rollouts started
        self._shutdown = threading.Event()
        self._thread = threading.Thread(target=self._work, name="robot-worker", daemon=True)

    @property
    def active(self) -> Job | None:
        """The job queued or running (at most one), or None."""
        return self._active

    def start(self) -> None:
        self._thread.start()

    def submit(self, job: Job) -> None:
        with self._lock:
            self._active = job
        self._queue.put(job)

    def _work(self) -> None:
        idle = self.backend.steps_when_idle
        while not self._shutdown.is_set():
            try:
                job = self._queue.get_nowait() if idle else self._queue.get(timeout=_IDLE)
            except queue.Empty:
                if idle:
                    self.backend.idle(_IDLE)
                continue
            self._run(job)

    def _run(self, job: Job) -> None:
        if job.abort.is_set():  # stopped between its submission and now: it never reaches the backend
            job.status, job.reason, job.log = JobStatus.ABORTED, job.abort.reason, RunLog.empty(job.reference)
            self._end(job)
            return
        job.status = JobStatus.RUNNING
        if job.kind == JobKind.ROLLOUT:
            self.executions += 1
        try:
            job.log = self.backend.run(
                job.reference,
                abort=job.abort,
                tracking_limit=self._tracking_limit,
                rollout=job.key if job.kind == JobKind.ROLLOUT else None,
            )
            aborted = job.log.aborted
            job.status, job.reason = (JobStatus.ABORTED, aborted) if aborted else (JobStatus.DONE, None)
        except RobotFault as exc:
            job.status, job.reason, job.fault = JobStatus.ABORTED, f"robot fault: {exc}", True
        except Exception as exc:
            log.exception("backend failed while running %s", job.id)
            job.status, job.reason, job.fault = JobStatus.ABORTED, f"backend error: {exc!r}", True
            self.backend.hold()
        finally:
            self._end(job)

    def _end(self, job: Job) -> None:
        try:
            self._finished(job)  # first: a stop it latches shows before the arm counts as idle
        finally:
            with self._lock:
                if self._active is job:
                    self._active = None
            job.done.set()
        log.info("%s %s%s", job.id, job.status.value, f": {job.reason}" if job.reason else "")

    def close(self, timeout: float = 5.0) -> None:
        """Abort the active job and stop the thread."""
        active = self._active
        if active is not None:
            active.abort.abort("the server is shutting down")
        self._shutdown.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout)
