"""No stop can be lost (docs/robot-protocol.md, section 7): a stop at any moment of an operation's life stops
it, and a stop from an allowed key is obeyed whatever its body, version, framing or socket type.

The race: a stop sent 0 to 50 ms after an ``execute`` or a ``move_to`` lands before, during or after the
server's checks (tens of ms), between the submission and the backend's first step, or during the motion.
Whatever the moment, the operation must not move the arm after the stop's reply: either it was refused with
``stopped``, or it ended (aborted) before the reply, having run no longer than the wall time since it was
sent (the twin is paced at 1x, so a run cannot get ahead of the wall clock).
"""

from __future__ import annotations

import time
import uuid

import numpy as np
import pytest
import zmq
from robot_helpers import serving

from jugglelib.policy import demo_pattern
from jugglelib.robot.conformance import Peer
from jugglelib.robot.protocol import RolloutKey, encode_request, pack, trajectory_document, unpack
from jugglelib.robot.sim_backend import SimBackend

POLICY = demo_pattern()
DURATION = 2.0  # s: the rollout the stops race against
OFFSETS_MS = range(51)  # 0, 1, ..., 50 ms after the request is sent
TRIES = 204  # per operation: 4 passes over the 51 offsets
PACE_SLACK = 0.003  # s: the paced twin may run this far ahead of the wall clock (its 1 ms slack, a step)


@pytest.fixture(scope="module")
def twin():
    # paced at 1x; a short settle keeps each move_to between tries short
    with serving(SimBackend(speed=1.0, noise=None), move_settle=0.01, lease_ttl=5.0) as server:
        yield server


class Operator:
    """Raw DEALER sockets to the main and stop sockets, with the lease."""

    def __init__(self, server):
        self.context = zmq.Context()
        self.main = Peer(self.context, server.endpoints["endpoint"], None, 5.0)
        self.stops = Peer(self.context, server.endpoints["stop_endpoint"], None, 5.0)
        self.lease = self.main.ok("acquire", {"client": "race"})["lease_id"]
        self.index = 0

    def close(self) -> None:
        self.main.call("release", {"lease_id": self.lease})
        self.context.destroy(linger=0)

    def state(self) -> dict:
        return self.main.ok("get_state", {})

    def finish(self, job_id: str) -> dict:
        job = self.main.ok("result", {"job_id": job_id, "wait": 10.0}, timeout=15.0)
        assert job["status"] in ("done", "aborted"), job["status"]
        return job

    def recover(self) -> None:
        """Acknowledge the stop and move back to the start pose (needs_move)."""
        if self.state()["mode"] == "stopped":
            self.main.ok("acknowledge", {"lease_id": self.lease})
        move = self.main.ok(
            "move_to", {"lease_id": self.lease, "q": POLICY.start_position, "wait": 10.0}, timeout=15.0
        )
        assert self.finish(move["job_id"])["status"] == "done"

    def execute_request(self) -> bytes:
        self.index += 1
        key = RolloutKey.of(POLICY, DURATION, 0, self.index, session="race-" + uuid.uuid4().hex[:6])
        body = {
            "lease_id": self.lease,
            "key": key.to_wire(),
            "trajectory": trajectory_document(POLICY, DURATION),
            "wait": 0.0,
        }
        return encode_request("execute", body, f"execute-{self.index}")

    def move_request(self) -> bytes:
        self.index += 1
        target = np.asarray(self.state()["q"], dtype=float).copy()
        target[1] += 0.05 if self.index % 2 else -0.05  # shoulder pitch, 0.05 rad: a move of about 0.4 s
        body = {"lease_id": self.lease, "q": target, "wait": 0.0}
        return encode_request("move_to", body, f"move-{self.index}")

    def race(self, request: bytes, offset: float) -> str:
        """Send ``request``, then a stop ``offset`` s later; check that nothing moved after the stop's
        reply. Returns how the operation ended: 'refused', 'aborted before its first step', 'aborted'."""
        sent = time.perf_counter()
        self.main.send(request)
        while time.perf_counter() - sent < offset:
            pass
        stop = self.stops.exchange(encode_request("stop", {"client": "race"}, "stop"), what="the stop")
        replied = time.perf_counter() - sent
        assert stop["ok"] is True and stop["body"]["held"] is True, stop
        frames = self.main.receive(5.0)
        assert frames is not None, "no reply to the operation"
        reply = unpack(frames[0])
        after = self.state()
        assert after["mode"] == "stopped" and after["job"] is None, after
        if not reply["ok"]:
            assert reply["error"]["code"] == "stopped", reply["error"]
            return "refused"
        job = self.finish(reply["body"]["job_id"])
        assert job["status"] == "aborted", f"{job['job_id']} ran to its end after the stop"
        assert stop["body"]["aborted"] == job["job_id"], (stop, job["job_id"])
        t = np.asarray(job["log"]["t"])
        ran = 0.0 if t.size == 0 else float(t[-1])
        assert ran <= replied + PACE_SLACK, (
            f"{job['job_id']} ran {ran:.3f} s, but the stop was answered {replied:.3f} s after it was sent"
        )
        return "aborted before its first step" if t.size == 0 else "aborted"


@pytest.mark.slow
@pytest.mark.parametrize("operation", ["execute", "move_to"])
def test_no_stop_is_lost_whenever_it_comes(twin, operation):
    operator = Operator(twin)
    outcomes: dict[str, int] = {}
    try:
        operator.recover()
        executions = operator.state()["executions"]

        def race(offset: float) -> None:
            request = operator.execute_request() if operation == "execute" else operator.move_request()
            outcome = operator.race(request, offset)
            outcomes[outcome] = outcomes.get(outcome, 0) + 1
            operator.recover()

        for k in range(TRIES):
            race(OFFSETS_MS[k % len(OFFSETS_MS)] / 1000.0)
        # On a loaded machine the checks may outlast 50 ms: then later stops also land during the motion
        for late in range(60, 1000, 20):
            if "aborted" in outcomes:
                break
            race(late / 1000.0)
        ran = operator.state()["executions"] - executions
    finally:
        operator.close()
    assert sum(outcomes.values()) >= TRIES
    # every kind of moment was hit: before the submission, before the first step, during the motion
    assert {"refused", "aborted"} <= set(outcomes), outcomes
    if operation == "execute":
        assert ran == outcomes["aborted"], (ran, outcomes)  # a rollout counts only once it has started


# ---- odd but allowed stops ---------------------------------------------------------------------------------


def _stop_message(**fields) -> bytes:
    message = {
        "protocol": "jugglelib.robot",
        "version": 2,
        "id": "odd",
        "op": "stop",
        "body": {"client": "x"},
    }
    message.update(fields)
    return pack({k: v for k, v in message.items() if v is not _ABSENT})


_ABSENT = object()

ODD_STOPS = {
    "a number as client": ("stop", "dealer", _stop_message(body={"client": 7})),
    "a client of 200 characters": ("stop", "dealer", _stop_message(body={"client": "c" * 200})),
    "no body": ("stop", "dealer", _stop_message(body=_ABSENT)),
    "a body that is no map": ("stop", "dealer", _stop_message(body=[1, 2])),
    "version 1": ("stop", "dealer", _stop_message(version=1)),
    "version 3 on the main socket": ("main", "dealer", _stop_message(version=3)),
    "no id, no protocol": ("main", "dealer", _stop_message(id=_ABSENT, protocol=_ABSENT)),
    "a REQ socket": ("stop", "req", _stop_message()),
    "a REQ socket on the main socket": ("main", "req", _stop_message()),
    "not msgpack, on the stop socket": ("stop", "dealer", b"\xc1 stop!"),
    "another op, on the stop socket": ("stop", "dealer", _stop_message(op="get_state")),
}


@pytest.mark.parametrize("what", list(ODD_STOPS))
def test_an_odd_but_allowed_stop_stops_a_running_rollout(twin, what):
    where, kind, data = ODD_STOPS[what]
    operator = Operator(twin)
    try:
        operator.recover()
        execute = operator.execute_request()
        reply = operator.main.exchange(execute, what="execute")
        job_id = reply["body"]["job_id"]
        time.sleep(0.3)  # the rollout is under way: past its 0.1 s hold, in the stroke
        sock = operator.context.socket(zmq.REQ if kind == "req" else zmq.DEALER)
        sock.linger = 0
        sock.connect(twin.endpoints["stop_endpoint" if where == "stop" else "endpoint"])
        try:
            sock.send(data)
            assert sock.poll(5000), f"no reply to a stop with {what}"
            answer = unpack(sock.recv_multipart()[-1])
        finally:
            sock.close(linger=0)
        job = operator.finish(job_id)
        assert job["status"] == "aborted", job["status"]
        assert 0.2 < float(job["log"]["t"][-1]) < DURATION - 0.5  # it ran, and the stop cut it short
        state = operator.state()
        assert state["mode"] == "stopped" and state["stop"]["source"] == "stop", state["mode"]
        assert answer["ok"] is True and answer["body"]["aborted"] == job_id and answer["body"]["held"] is True
        well_formed = "REQ" in what or what == "no body"  # a body is optional; REQ framing is no fault
        assert bool(answer["body"].get("warnings")) != well_formed, answer
    finally:
        operator.recover()
        operator.close()
