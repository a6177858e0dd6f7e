"""The test of the mutation run: the whole conformance suite, ``--motion`` included, against the reference
server (the unpaced twin, stopping at the first failed rule, CURVE on, lease_ttl 1 s), in this process. Exit 0 when every rule passes (the mutant survived), 1 when one fails (killed).

cosmic-ray runs it once per mutant (``benchmarks/mutation/cosmic-ray.toml``); by hand:
``python benchmarks/mutation/probe.py`` prints the table (about 30 s). ``--paced``: the twin at 1x with a
2 s lease instead, so that the rules that need real time run too (about 2 minutes); ``--ttl S``: another
lease_ttl (at 1 s, an expires_in of about 1.0 cannot be told from a right one).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import tempfile
import threading
from pathlib import Path

from jugglelib.robot import conformance, keys
from jugglelib.robot.client import Credentials
from jugglelib.robot.config import ServerConfig
from jugglelib.robot.server import RobotServer
from jugglelib.robot.sim_backend import SimBackend


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paced", action="store_true", help="the twin at 1x (about 2 minutes)")
    parser.add_argument("--ttl", type=float, default=None, help="lease_ttl, s (default 1; 2 paced)")
    args = parser.parse_args()
    paced, ttl = args.paced, args.ttl or (2.0 if args.paced else 1.0)
    logging.getLogger("jugglelib").setLevel(logging.ERROR)  # the server's stop log: one line per stop
    with tempfile.TemporaryDirectory() as folder:
        keys.init(folder)
        config = ServerConfig(
            bind="tcp://127.0.0.1:0",
            server_secret=Path(folder) / "server.key_secret",
            allowed_keys=Path(folder) / keys.ALLOWED_DIR,
            lease_ttl=ttl,
        )
        server = RobotServer(SimBackend(speed=1.0 if paced else math.inf, noise=None), config)
        server.start()
        stop = threading.Event()
        loop = threading.Thread(target=server.serve, args=(stop,), daemon=True)
        loop.start()
        try:
            results = conformance.run(
                server.endpoints["endpoint"],
                Credentials.from_folder(folder),
                motion=True,
                timeout=5.0,
                fail_fast=True,
            )
        finally:
            stop.set()
            loop.join(timeout=10)
            server.close()
    print(conformance.table(results))
    return 0 if conformance.passed(results) else 1


if __name__ == "__main__":
    sys.exit(main())
