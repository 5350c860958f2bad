"""Run an app under a real uvicorn server on a free loopback port, in a thread (for tests
that need real sockets: the lab's WebSocket proxy, a browser)."""

from __future__ import annotations

import socket
import threading
import time
from contextlib import contextmanager

import uvicorn

from footlab.server.relay import LabWebSocketProtocol
from footlab.server.serve import listen_socket


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def live_server(app, timeout: float = 20.0, **options):
    """Yield the base URL (http://127.0.0.1:PORT) while uvicorn serves ``app`` (lifespan
    included); stop it on exit. ``options`` override uvicorn's settings (``ws="websockets-sansio"``:
    uvicorn's own WebSocket protocol, so the proxy relays through ASGI). The port is bound
    here and its socket handed to uvicorn, which binds only after the app's startup (the
    lab workers' warm-up, seconds): a port merely picked could be taken meanwhile."""
    sock = listen_socket("127.0.0.1", 0)  # as footlab serve binds its own
    port = sock.getsockname()[1]
    config = uvicorn.Config(
        app,
        **{
            "host": "127.0.0.1",
            "port": port,
            "log_level": "warning",
            "ws_ping_interval": 2.0,
            "ws_ping_timeout": 3.0,
            "ws": LabWebSocketProtocol,  # as footlab serve runs it: the lab's raw relay
            **options,
        },
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    end = time.monotonic() + timeout
    while not server.started:
        if not thread.is_alive() or time.monotonic() > end:
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout)
        sock.close()
