"""A headless client of the lab's viser WebSocket: what a browser sends and receives, without
the browser. It sends the viewer's camera hello, decodes every message the server sends
(viser's wire format: zstd-compressed msgpack), finds widgets by their label, and sends GUI
updates exactly as the browser's widgets do (``GuiUpdateMessage``), so tests drive the same
code path as a student, or an attacker speaking the protocol, with any value they like."""

from __future__ import annotations

import threading
import time

import msgspec
import viser
from websockets.sync.client import connect

from footlab.server.wire import window_messages

HELLO = {
    "type": "ViewerCameraMessage",
    "wxyz": [1.0, 0.0, 0.0, 0.0],
    "position": [3.0, -2.5, 2.6],
    "fov": 0.7,
    "near": 0.01,
    "far": 100.0,
    "image_height": 768,
    "image_width": 574,
    "look_at": [0.0, 0.0, 1.2],
    "up_direction": [0.0, 0.0, 1.0],
}


def hello() -> bytes:
    """The first message a viser client sends (its camera); viser registers the client, and
    the lab opens its session, when it arrives."""
    return msgspec.msgpack.encode(HELLO)


def wait_for(pred, timeout: float = 10.0, step: float = 0.05):
    """pred() until it returns something truthy (then that), or its value at ``timeout`` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if v := pred():
            return v
        time.sleep(step)
    return pred()


class LabClient:
    """One headless tab on the lab's viser server at ``port``, in the place ``token`` reserved
    (``registry.reserve()``: what the app's proxy does before it opens a browser's socket), or
    at ``url`` (e.g. the app's own ``ws://.../lab`` or a watch link)."""

    def __init__(self, port: int | None = None, token: str | None = None, url: str | None = None) -> None:
        self.ws = connect(
            url or f"ws://127.0.0.1:{port}/s/{token}",
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,
            open_timeout=20,
        )
        self.messages: list[dict] = []
        self._lock = threading.Lock()
        self.ws.send(hello())
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        try:
            for frame in self.ws:
                if isinstance(frame, bytes):
                    msgs = window_messages(frame)
                    with self._lock:
                        self.messages.extend(msgs)
        except Exception:  # the connection closed
            return

    def close(self) -> None:
        self.ws.close()

    def snapshot(self) -> list[dict]:
        with self._lock:
            return list(self.messages)

    def wait(self, pred, timeout: float = 20.0):
        """pred(messages) until it returns something truthy (then that), or raise."""
        if v := wait_for(lambda: pred(self.snapshot()), timeout):
            return v
        raise TimeoutError(f"no message matched in {timeout} s")

    def widget(self, label: str, timeout: float = 30.0) -> str:
        """The uuid of the widget created with ``label``."""

        def find(msgs):
            for m in msgs:
                props = m.get("props")
                if isinstance(props, dict) and props.get("label") == label and "uuid" in m:
                    return m["uuid"]
            return None

        return self.wait(find, timeout)

    def send(self, uuid: str, value) -> None:
        """What a widget sends when the student changes it (a button: value True)."""
        self.ws.send(
            msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})
        )

    def set(self, label: str, value) -> None:
        self.send(self.widget(label), value)

    def notifications(self, since: int = 0) -> list[dict]:
        """(title, body) of the notifications shown, from message index ``since``."""
        return [
            m["props"]
            for m in self.snapshot()[since:]
            if m.get("type") in ("NotificationShowMessage", "NotificationUpdateMessage")
        ]

    def texts(self, since: int = 0) -> list[str]:
        """Every Markdown or HTML text the server sent, from message index ``since``."""
        out = []
        for m in self.snapshot()[since:]:
            if m.get("type") == "GuiUpdateMessage":
                u = m.get("updates", {})
                out += [u[k] for k in ("_markdown", "content") if isinstance(u.get(k), str)]
        return out

    def updates(self, uuid: str, prop: str, since: int = 0) -> list:
        """The values the server sent for property ``prop`` of widget ``uuid``."""
        return [
            m["updates"][prop]
            for m in self.snapshot()[since:]
            if m.get("type") == "GuiUpdateMessage" and m.get("uuid") == uuid and prop in m.get("updates", {})
        ]
