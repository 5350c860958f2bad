"""Where the app's proxy and the lab workers' viser servers meet: the paths the proxy opens
(viser serves its WebSocket on any path, so the path says what a connection is for), the
close codes, and closing one viser client with a code (viser 1.1 has no public call for it).
"""

from __future__ import annotations

import asyncio
import base64
import re

SESSION_PATH = "/s/"  # + a session's reservation token + "/" + the page's origin, encoded
VIEWER_PATH = "/v/"  # + a viewer's reservation token (on a session's watch server)
FULL_PATH = "/full/"  # + the whole lab's cap: the "lab is full" page, then close 1013
TRY_AGAIN_LATER, POLICY, INTERNAL = 1013, 1008, 1011  # WebSocket close codes
CLOSE_REASON_BYTES = 123  # a close frame's reason is at most 123 bytes of UTF-8


def frame_head(opcode: int, n: int, masked: bool = False) -> bytes:
    """The header of a final WebSocket frame of ``n`` payload bytes (RFC 6455, 5.2), without
    the mask key that follows it when ``masked`` (a client's frames are)."""
    first, mask = 0x80 | opcode, 0x80 if masked else 0
    if n < 126:
        return bytes((first, mask | n))
    if n < 1 << 16:
        return bytes((first, mask | 126)) + n.to_bytes(2, "big")
    return bytes((first, mask | 127)) + n.to_bytes(8, "big")


def close_reason(text: str) -> str:
    """``text`` cut to what a close frame can carry (bytes, whole characters)."""
    return text.encode()[:CLOSE_REASON_BYTES].decode(errors="ignore")


def request_path(server, cid: int) -> str:
    """The path a viser client's WebSocket was opened at ('' if unknown). viser keeps the
    connection privately (viser 1.1); tests/test_lab_proxy.py checks this still works."""
    conn = getattr(server._websock_server, "_live_connections", {}).get(cid)
    request = getattr(conn, "request", None)
    return str(getattr(request, "path", "") or "").partition("?")[0]


def close_client(server, cid: int, code: int, reason: str, delay: float = 0.0) -> None:
    """Close one viser client's WebSocket with ``code``, after ``delay`` s."""
    ws = server._websock_server
    conn, loop = getattr(ws, "_live_connections", {}).get(cid), ws._background_event_loop
    if conn is None or loop is None:
        return

    def close() -> None:
        asyncio.ensure_future(conn.close(code, close_reason(reason)))

    loop.call_soon_threadsafe(loop.call_later, delay, close)


def origin_segment(scheme: str, host: str) -> str:
    """The page's origin (``http://host:port``) as one path segment, for the worker to build
    the session's watch link with (it only ever shows it back to that page)."""
    return base64.urlsafe_b64encode(f"{scheme}://{host}".encode()[:300]).decode()


def page_origin(segment: str) -> str:
    """The origin ``origin_segment`` encoded, or "" if it is not a plain http(s) origin."""
    try:
        origin = base64.urlsafe_b64decode(segment.encode()).decode()
    except (ValueError, UnicodeDecodeError):
        return ""
    return origin if re.fullmatch(r"https?://[A-Za-z0-9.\-\[\]:]{1,260}", origin) else ""
