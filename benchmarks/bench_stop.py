"""From a stop's arrival to hold: the reply, ``stopped`` in the state stream, the arm at rest.

    python benchmarks/bench_stop.py [--stops 30] [--seed 0]

Against a real ``python -m jugglelib serve --sim`` process (the twin paced at 1x, CURVE keys), each of
``--stops`` rollouts of ``data/policies/expert.json`` (the arm throwing, fast) is stopped on the stop socket
at a seeded random moment 0.2-2.0 s into it. Measured from the moment the stop is sent, on this side of
loopback:

* **reply**: the stop's reply (the server latches, aborts the job and waits for it to confirm);
* **stream**: the first state-stream message with mode ``stopped``;
* **at rest**: the first stream message with every |qd_j| <= 0.05 rad/s (the start check's rest).

The baseline printed beside them is a get_state round trip on the same connection: what any reply costs.
The protocol's bound for the reply is 0.5 s (the stop waits that long for the job to confirm,
docs/robot-protocol.md section 7); the stream's is one stream period after the latch.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from jugglelib.policy import JugglingPolicy
from jugglelib.robot import RolloutKey
from jugglelib.robot.local import LocalServer
from jugglelib.robot.protocol import trajectory_document

EXPERT = Path(__file__).resolve().parents[1] / "data" / "policies" / "expert.json"
AT_REST = 0.05  # rad/s


def one_stop(robot, policy: JugglingPolicy, index: int, after: float) -> dict[str, float]:
    """Execute, stop ``after`` s into the rollout, and time the reply, the stream and the rest (s)."""
    robot.move_to(policy.start_position)
    key = RolloutKey.of(policy, 3.0, episode=0, index=index, session="bench-stop")
    with robot.state_stream() as stream:
        body = {
            "lease_id": robot.lease_id,
            "key": key.to_wire(),
            "trajectory": trajectory_document(policy, 3.0),
        }
        job = robot.request("execute", {**body, "wait": 0.0})
        started = time.perf_counter()
        while time.perf_counter() - started < after:
            stream.read(0.01)
        sent = time.perf_counter()
        reply = robot.stop()
        times = {"reply": time.perf_counter() - sent}
        while "at rest" not in times:
            state = stream.read(2.0)
            now = time.perf_counter() - sent
            if state is None:
                raise RuntimeError("the state stream went quiet")
            if state.mode == "stopped":
                times.setdefault("stream", now)
                if float(np.max(np.abs(state.qd))) <= AT_REST:
                    times["at rest"] = now
    assert reply["aborted"] == job["job_id"] and reply["held"], reply
    robot.acknowledge_stop()
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stops", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    policy = JugglingPolicy.load(EXPERT)
    moments = np.random.default_rng(args.seed).uniform(0.2, 2.0, size=args.stops)
    with LocalServer(fast=False) as server, server.client(name="bench") as robot:
        baseline = []
        for _ in range(50):
            start = time.perf_counter()
            robot.get_state()
            baseline.append(time.perf_counter() - start)
        results = [one_stop(robot, policy, k, float(after)) for k, after in enumerate(moments)]
    base = float(np.median(baseline)) * 1e3
    print(f"{args.stops} stops 0.2-2.0 s into a rollout of expert.json, paced twin; get_state {base:.2f} ms")
    for name in ("reply", "stream", "at rest"):
        ms = np.array([r[name] for r in results]) * 1e3
        print(
            f"{name:>8}: median {np.median(ms):7.1f} ms, p90 {np.percentile(ms, 90):7.1f} ms, "
            f"max {ms.max():7.1f} ms ({np.median(ms) / base:.0f}x a get_state)"
        )


if __name__ == "__main__":
    main()
