"""OptiTrack's own Python client (PyPI ``natnetsdk`` 4.1.1, the NatNet SDK's NatNetClient sample), driven as
an independent peer. Its code runs unmodified: the helpers only call it and record what its parsers
return (``_NatNetClient__unpack_*`` wrapped by a recorder on the instance), because its public callbacks
give counts, not contents.

Known quirks of that client, worked around here and not in jugglelib: it reads the 4.1 precision
timestamp for any major version >= 4 (so it cannot read NatNet 4.0 frames), its ``shutdown`` closes
sockets under threads blocked in ``recvfrom`` (which Linux does not wake), and in multicast it binds its
data socket to the interface address, to which Linux delivers no multicast unless that address is 0.0.0.0.
Not worked around (the twin answers as Motive must): a ``Bitstream,M.m`` answer ending in a NUL kills its
command thread (``int("1\0")``), and it reads frames in the version it connected with, not the one a
``Bitstream`` answer reports.
"""

from __future__ import annotations

import contextlib
import io
import socket
import threading
import time

import pytest


class OfficialPeer:
    """An official NatNetClient with recorders: ``frames`` (MoCapData), ``definitions`` (DataDescriptions)."""

    def __init__(
        self,
        command_port: int,
        *,
        multicast: bool = False,
        local: str = "127.0.0.1",
        server: str = "127.0.0.1",
    ):
        client = pytest.importorskip("natnetsdk.NatNetClient").NatNetClient()
        client.set_use_multicast(multicast)
        client.set_client_address(local)
        client.set_server_address(server)
        client.command_port = command_port
        client.set_print_level(0)
        self.client = client
        self.frames: list = []
        self.definitions: list = []
        self.got_frame = threading.Condition()
        self.output = io.StringIO()
        self._wrap("_NatNetClient__unpack_mocap_data", self.frames)
        self._wrap("_NatNetClient__unpack_data_descriptions", self.definitions)

    def _wrap(self, name: str, into: list) -> None:
        original = getattr(self.client, name)

        def recorder(*args):
            result = original(*args)
            with self.got_frame:
                into.append(result[1])
                self.got_frame.notify_all()
            return result

        setattr(self.client, name, recorder)

    def start(self, data_port: int | None = None) -> None:
        if data_port is not None:
            self.client.data_port = data_port
        with contextlib.redirect_stdout(self.output):
            assert self.client.run()

    def wait(self, predicate, timeout: float = 10.0) -> bool:
        """Until ``predicate()`` holds, re-checked whenever a frame or a model definition arrives."""
        with self.got_frame:
            return self.got_frame.wait_for(predicate, timeout)

    @staticmethod
    def poll(predicate, timeout: float = 10.0, interval: float = 0.01) -> bool:
        """Until ``predicate()`` holds, re-checked every ``interval`` s: for the client's own state (its
        command thread handles the server's reply to the connect after the server has seen the client,
        so ``connected()`` can still be False when ``server.clients`` is not; CI saw that race)."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            time.sleep(interval)
        return True

    def request_model_definitions(self) -> None:
        c = self.client
        with contextlib.redirect_stdout(self.output):
            c.send_request(
                c.command_socket, c.NAT_REQUEST_MODELDEF, "", (c.server_ip_address, c.command_port)
            )

    def stop(self) -> None:
        """Stop its threads (each woken by a datagram it ignores) and close its sockets."""
        c = self.client
        c.stop_threads = True
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as waker:
            for sock in (c.data_socket, c.command_socket):
                host, port = sock.getsockname()
                waker.sendto(b"\x64\x00\x00\x00", ("127.0.0.1" if host == "0.0.0.0" else host, port))
        c.data_thread.join(10)
        c.command_thread.join(10)
        assert not c.data_thread.is_alive() and not c.command_thread.is_alive()
        c.command_socket.close()
        c.data_socket.close()
