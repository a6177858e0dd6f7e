"""meshcat itself: its import, its server process and the window the scene talks through.

meshcat (0.3.2) has quirks that are wrapped here and nowhere else (the rest of :mod:`jugglelib.viz` imports meshcat from this module):

* its import emits a ``DeprecationWarning`` (``zmq.eventloop.ioloop``): silenced at import, for that
  message only;
* ``Visualizer.close()`` raises ``AttributeError`` (its window has no ``close``): this module talks to the
  server through its own :class:`_Window`, which closes its socket;
* its server subprocess is cleaned up only at interpreter exit (a killed kernel leaves ports 6000+/7000+
  taken) and its output pipe is never drained: :class:`MeshcatServer` starts the server itself, drains the
  pipe in a thread, stops it in :meth:`MeshcatServer.close` (also a context manager, and a finaliser at
  garbage collection or exit), and the server process exits by itself within about a second once its
  parent process is gone, however that died.

"""

from __future__ import annotations

import atexit
import collections
import os
import subprocess
import sys
import threading
import warnings
import weakref

from jugglelib.validate import JugglelibError

with warnings.catch_warnings():
    warnings.filterwarnings(
        "ignore", message=r"zmq\.eventloop\.ioloop is deprecated", category=DeprecationWarning
    )
    # the rest of jugglelib.viz imports meshcat's names from here, after this filter (hence the re-exports)
    import meshcat
    import meshcat.geometry as mg  # noqa: F401  (re-exported)
    import meshcat.servers.zmqserver  # noqa: F401  (the import that warns; done here, once)
    import umsgpack
    import zmq
    from meshcat.animation import Animation, AnimationClip, AnimationTrack  # noqa: F401  (re-exported)
    from meshcat.commands import SetAnimation  # noqa: F401  (re-exported)

_SERVER_TAG = "jugglelib-meshcat"  # marks our server processes in their command line


class MeshcatError(JugglelibError, RuntimeError):
    """The meshcat server could not be started or did not answer."""


# Run as ``python -u -c _SERVER_CODE jugglelib-meshcat <parent pid>``: meshcat's own server, plus a watchdog
# thread that ends the process once its parent is gone (kernel killed, test runner crashed, ...).
_SERVER_CODE = r"""
import os, sys, threading, time, warnings
warnings.simplefilter("ignore", DeprecationWarning)
parent = int(sys.argv[2])
def watch():
    while os.getppid() == parent:
        time.sleep(0.25)
    os._exit(0)
threading.Thread(target=watch, daemon=True).start()
sys.argv = [sys.argv[0]]
from meshcat.servers.zmqserver import main
main()
"""

_LIVE: weakref.WeakSet[MeshcatServer] = weakref.WeakSet()  # weak: an unreferenced server is stopped at GC


def live_servers() -> tuple[MeshcatServer, ...]:
    """The servers this process started and has not closed yet."""
    return tuple(_LIVE)


def _stop_process(process: subprocess.Popen, reader: threading.Thread | None) -> None:
    """Terminate (then kill) a server process, reap it and close its pipe; safe to call twice."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    if reader is not None and reader is not threading.current_thread():
        reader.join(timeout=5.0)  # the pipe reaches its end once the process is gone
    if process.stdout is not None:
        process.stdout.close()


class MeshcatServer:
    """A meshcat server subprocess with a guaranteed shutdown.

    ``zmq_url`` is where commands go, ``web_url`` the page a browser opens. Stop it with :meth:`close` or use
    it as a context manager; it is also stopped when garbage-collected, at interpreter exit, and (by its
    own watchdog) when this process dies.
    """

    def __init__(self, *, start_timeout: float = 30.0):
        self.log: collections.deque[str] = collections.deque(maxlen=200)  # the server's last output lines
        self._process = subprocess.Popen(
            [sys.executable, "-u", "-c", _SERVER_CODE, _SERVER_TAG, str(os.getpid())],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # a Ctrl-C / kernel interrupt to our process group does not stop it
        )
        urls: dict[str, str] = {}
        ready = threading.Event()
        stdout, log = self._process.stdout, self.log  # the thread must not hold `self` (GC stops the server)

        def drain() -> None:
            for raw in stdout:
                line = raw.decode("utf-8", "replace").rstrip()
                log.append(line)
                for key in ("zmq_url", "web_url"):
                    if line.startswith(key + "="):
                        urls[key] = line.split("=", 1)[1]
                if len(urls) == 2:
                    ready.set()
            ready.set()  # the process ended

        self._reader = threading.Thread(target=drain, name="meshcat-server-output", daemon=True)
        self._reader.start()
        self._finalizer = weakref.finalize(self, _stop_process, self._process, self._reader)
        ready.wait(start_timeout)
        if len(urls) != 2:
            self.close()
            output = "\n".join(self.log) or "(no output)"
            raise MeshcatError(f"the meshcat server did not start within {start_timeout} s:\n{output}")
        self.zmq_url, self.web_url = urls["zmq_url"], urls["web_url"]
        _LIVE.add(self)

    @property
    def pid(self) -> int:
        return self._process.pid

    @property
    def alive(self) -> bool:
        return self._process.poll() is None

    @property
    def ports(self) -> tuple[int, int]:
        """(zmq port, web port) of the server."""
        return int(self.zmq_url.rsplit(":", 1)[1]), int(self.web_url.split(":")[2].split("/")[0])

    def close(self) -> None:
        """Stop the server process and close its pipe (idempotent)."""
        _LIVE.discard(self)
        self._finalizer()

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "running" if self.alive else "stopped"
        return f"<MeshcatServer pid={self.pid} {state} {getattr(self, 'web_url', '')}>"


@atexit.register
def _close_all_servers() -> None:
    for server in list(_LIVE):
        server.close()


class _Window:
    """What meshcat's ``Visualizer`` needs from a window: ``send``, ``get_scene``, ``web_url``; plus ``close``.

    Requests time out (``timeout`` s) instead of blocking forever on a dead server.
    """

    def __init__(self, server: MeshcatServer, timeout: float = 10.0):
        self.server = server
        self.web_url = server.web_url
        self.zmq_url = server.zmq_url
        self._timeout_ms = int(timeout * 1000)
        self._socket = None
        self._connect()

    def _connect(self) -> None:
        socket = zmq.Context.instance().socket(zmq.REQ)
        socket.setsockopt(zmq.LINGER, 0)
        socket.setsockopt(zmq.RCVTIMEO, self._timeout_ms)
        socket.setsockopt(zmq.SNDTIMEO, self._timeout_ms)
        socket.connect(self.zmq_url)
        self._socket = socket

    def _request(self, frames: list[bytes]) -> bytes:
        if self._socket is None:
            raise MeshcatError("the meshcat window is closed")
        try:
            self._socket.send_multipart(frames)
            return self._socket.recv()
        except zmq.Again as exc:
            self._socket.close()
            self._connect()  # a REQ socket that missed its reply cannot be reused
            raise MeshcatError(
                f"the meshcat server at {self.zmq_url} did not answer within {self._timeout_ms / 1000} s "
                f"(alive: {self.server.alive})"
            ) from exc

    def send(self, command) -> None:
        data = command.lower()
        self._request([data["type"].encode("utf-8"), data["path"].encode("utf-8"), umsgpack.packb(data)])

    def get_scene(self) -> str:
        return self._request([b"get_scene"]).decode("utf-8")

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None
