"""``server.wire.apply`` queues exactly the messages viser's own property setters queue (it
only skips their validation), for every kind of update the lab sends per frame."""

from __future__ import annotations

import numpy as np
import pytest
import viser
from live_server import free_port

from footlab.server import wire


@pytest.fixture(scope="module")
def server():
    s = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield s
    s.stop()


def queued(server, assign) -> list:
    """The messages ``assign`` queues."""
    got = []
    ws = server._websock_server
    original = ws.queue_message
    ws.queue_message = lambda m: (got.append(m), original(m))[1]
    try:
        assign()
    finally:
        ws.queue_message = original
    return got


def serial(messages: list) -> list:
    """(type, serialisable form, binary buffers) of each message, as viser sends it."""
    out = []
    for m in messages:
        buffers: list = []
        d = m.as_serializable_dict(buffers)
        out.append((type(m).__name__, d, [bytes(b) for b in buffers]))
    return out


def both(server, make, prop, value):
    """What viser's setter and ``wire.apply`` queue for the same update, on twin handles."""
    a, b = make("a"), make("b")
    viser_way = serial(queued(server, lambda: setattr(a, prop, value)))
    ours = serial(queued(server, lambda: wire.apply([(b, prop, value)])))
    for m in viser_way + ours:  # the node's name differs; nothing else may
        m[1].pop("name", None)
        m[1].pop("uuid", None)
    return viser_way, ours, a, b


def test_pose_visibility_points_text_colour_plots_and_markdown_match_viser(server):
    sc, gui = server.scene, server.gui
    cases = [
        (lambda n: sc.add_frame(f"/f_{n}", show_axes=False), "position", np.array([0.1, -0.2, 0.3])),
        (lambda n: sc.add_frame(f"/g_{n}", show_axes=False), "wxyz", np.array([0.9, 0.1, 0.2, 0.3])),
        (lambda n: sc.add_icosphere(f"/s_{n}", radius=0.1), "visible", False),
        (
            lambda n: sc.add_arrows(
                f"/a_{n}",
                points=np.zeros((1, 2, 3)),
                colors=(1, 2, 3),
                shaft_radius=0.01,
                head_radius=0.02,
                head_length=0.03,
            ),
            "points",
            np.array([[[0.0, 0.1, 0.2], [0.3, 0.4, 0.5]]]),
        ),
        (lambda n: sc.add_label(f"/l_{n}", "x"), "text", "left: on its heel"),
        (lambda n: sc.add_box(f"/b_{n}", color=(1, 2, 3), dimensions=(1, 1, 1)), "color", (230, 180, 0)),
        (lambda n: gui.add_markdown("x"), "content", "t = 1.00 s · case **coupled**"),
        (
            lambda n: gui.add_uplot(
                tuple(np.zeros(1) for _ in range(3)), ({"label": "t"}, {"label": "a"}, {"label": "b"})
            ),
            "data",
            (np.linspace(0, 1, 50), np.sin(np.linspace(0, 1, 50)), np.cos(np.linspace(0, 1, 50))),
        ),
    ]
    for make, prop, value in cases:
        viser_way, ours, a, b = both(server, make, prop, value)
        assert viser_way, f"{prop}: viser queued nothing; the comparison would be empty"
        assert ours == viser_way, f"{prop}: wire.apply queued {ours}, viser {viser_way}"
        got_a, got_b = getattr(a, prop), getattr(b, prop)
        if isinstance(got_a, tuple) and got_a and isinstance(got_a[0], np.ndarray):
            assert all(np.array_equal(x, y) for x, y in zip(got_a, got_b, strict=True))
        else:
            assert np.array_equal(np.asarray(got_a), np.asarray(got_b)), f"{prop}: the handle's state differs"


def test_the_queued_array_is_a_copy(server):
    arrows = server.scene.add_arrows(
        "/copy",
        points=np.zeros((1, 2, 3)),
        colors=(1, 2, 3),
        shaft_radius=0.01,
        head_radius=0.02,
        head_length=0.03,
    )
    pts = np.ones((1, 2, 3), dtype=np.float32)
    got = queued(server, lambda: wire.apply([(arrows, "points", pts)]))
    pts[:] = 7.0  # the caller reuses its buffer before viser has sent the message
    assert serial(got)[0][2] == [np.ones((1, 2, 3), dtype=np.float32).tobytes()]
