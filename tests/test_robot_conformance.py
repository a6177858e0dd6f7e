"""The conformance suite (``python -m jugglelib conformance``): the twin passes it, by default nothing
moves, and servers that break a rule fail it with a message naming the rule."""

import math
import re
import subprocess
import sys

import pytest
import zmq.auth
from broken_servers import BROKEN
from robot_helpers import serving

from jugglelib.robot import conformance, keys
from jugglelib.robot.client import Credentials
from jugglelib.robot.local import LocalServer
from jugglelib.robot.server import RobotServer
from jugglelib.robot.sim_backend import SimBackend


def _conformance(server, *extra):
    command = [sys.executable, "-m", "jugglelib", "conformance", server.endpoint, "--keys", str(server.keys)]
    return subprocess.run([*command, *extra], capture_output=True, text=True, timeout=600)


def _rows(output: str) -> dict[str, tuple[str, str]]:
    """rule -> (result, note) from the printed table."""
    rows = {}
    for line in output.splitlines():
        match = re.match(r"^(.+?)\s{2,}([\d, ]+?)\s{2,}(pass|fail|skip)\s*(.*)$", line)
        if match:
            rows[match[1].strip()] = (match[3], match[4])
    return rows


@pytest.mark.slow
def test_the_twin_passes_the_whole_suite_with_motion():
    with LocalServer(fast=True, args=["--lease-ttl", "1.0"]) as server:
        done = _conformance(server, "--motion")
    assert done.returncode == 0, done.stdout + done.stderr
    rows = _rows(done.stdout)
    assert len(rows) == len(conformance._RULES)
    assert {result for result, _ in rows.values()} == {"pass", "skip"}
    skipped = [rule for rule, (result, _) in rows.items() if result == "skip"]
    assert skipped == ["robot_fault and internal are answered as documented"]
    assert "0 failed" in done.stdout


def test_by_default_nothing_moves_and_the_server_is_left_unlatched():
    with LocalServer(fast=True, args=["--lease-ttl", "0.5"]) as server:
        done = _conformance(server)
        with server.client(name="after", control=False) as robot:
            state = robot.get_state()
        log = server.log()
    assert done.returncode == 0, done.stdout + done.stderr
    rows = _rows(done.stdout)
    assert all(result == "skip" for rule, (result, _) in rows.items() if "moves the arm" in _)
    assert state.executions == 0 and state.mode == "hold" and state.lease_holder is None
    assert "INFO: move move-" not in log and "INFO: execute " not in log  # no motion request was accepted


# ---- broken servers fail it, each naming the rule it breaks ---------------------------------------------


@pytest.fixture(scope="module")
def key_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("keys")
    keys.init(folder)
    return folder


def _run(key_folder, server_class, rule, motion):
    settings = {
        "insecure": False,
        "server_secret": key_folder / "server.key_secret",
        "allowed_keys": key_folder / keys.ALLOWED_DIR,
        "lease_ttl": 1.0,
        **getattr(server_class, "settings", {}),
    }
    speed = 1.0 if getattr(server_class, "paced", False) else math.inf
    with serving(SimBackend(speed=speed, noise=None), server_class, **settings) as server:
        return conformance.run(
            server.endpoints["endpoint"],
            Credentials.from_folder(key_folder),
            motion=motion,
            select=lambda title: title == rule or title.startswith("get_state"),
        )


def test_every_rule_a_broken_server_names_exists():
    titles = {title for title, *_ in conformance._RULES}
    assert {server.rule for server in BROKEN} <= titles
    assert len(BROKEN) >= 10


@pytest.mark.parametrize("server_class", BROKEN, ids=lambda cls: cls.__name__)
def test_a_broken_server_fails_the_rule_it_breaks(key_folder, server_class):
    results = _run(key_folder, server_class, server_class.rule, server_class.motion)
    outcome = {check.rule: check for check in results}
    check = outcome[server_class.rule]
    assert check.outcome == "fail" and server_class.message in check.note, conformance.table(results)
    assert not conformance.passed(results)


@pytest.mark.parametrize(
    "rule",
    sorted({(server.rule, server.motion) for server in BROKEN}),
    ids=lambda rule: rule[0][:40],
)
def test_the_rules_pass_the_unbroken_server(key_folder, rule):
    """The same rules against the reference server with the same settings (fast twin): they pass."""
    title, motion = rule

    results = _run(key_folder, RobotServer, title, motion)
    assert conformance.passed(results), conformance.table(results)
    assert {c.rule: c for c in results}[title].outcome == "pass"


@pytest.mark.slow
def test_the_paced_twin_passes_the_whole_suite_with_motion():
    with LocalServer(fast=False) as server:
        done = _conformance(server, "--motion")
    assert done.returncode == 0, done.stdout + done.stderr
    rows = _rows(done.stdout)
    skipped = [rule for rule, (result, _) in rows.items() if result == "skip"]
    assert skipped == ["robot_fault and internal are answered as documented"], done.stdout


def test_a_server_that_does_not_answer_fails_in_bounded_time(key_folder):
    context = zmq.Context()
    silent = context.socket(zmq.ROUTER)  # binds, never answers
    port = silent.bind_to_random_port("tcp://127.0.0.1")
    try:
        results = conformance.run(f"tcp://127.0.0.1:{port}", None, timeout=0.5)
    finally:
        silent.close(linger=0)
        context.destroy(linger=0)
    assert results[0].outcome == "fail" and "no reply to hello within 0.5 s" in results[0].note
    assert all(check.outcome == "skip" for check in results[1:])
