"""The action queue: the latest value of a slot wins, sessions take turns, a flooding
session cannot starve another, a closed session's waiting actions are dropped, and an
action that raises does not stop the thread."""

from __future__ import annotations

import threading

from footlab.server.actions import Actions


def blocked(actions: Actions) -> threading.Event:
    """Occupy the action thread until the returned event is set (so submissions queue)."""
    release, started = threading.Event(), threading.Event()

    def hold() -> None:
        started.set()
        release.wait(5)

    actions.submit("blocker", "hold", hold)
    assert started.wait(5)
    return release


def test_the_latest_value_wins_and_a_click_is_queued_once():
    a = Actions()
    ran: list = []
    try:
        release = blocked(a)
        for v in range(5000):  # a fast slider drag
            a.submit("s", "weights", ran.append, ("weights", v))
        for _ in range(1000):  # a button held down
            a.submit("s", "compare", ran.append, ("compare",))
        assert a.pending("s") == 2
        release.set()
        assert a.idle()
        assert ran == [("weights", 4999), ("compare",)], ran
        assert a.dropped == 4999 + 999
    finally:
        a.stop()


def test_sessions_take_turns_so_a_flood_does_not_starve_another():
    a = Actions()
    order: list[str] = []
    try:
        release = blocked(a)
        for k in range(50):
            a.submit("flood", f"action {k}", order.append, "flood")
        a.submit("quiet", "case", order.append, "quiet")
        release.set()
        assert a.idle(10)
        assert order.index("quiet") <= 1, f"the quiet session waited behind {order.index('quiet')} floods"
        assert order.count("flood") == 50
    finally:
        a.stop()


def test_a_closed_sessions_actions_are_dropped_and_errors_contained():
    a = Actions()
    ran: list = []
    try:
        release = blocked(a)
        a.submit("gone", "x", ran.append, "gone")
        a.submit("boom", "x", lambda: 1 / 0)
        a.submit("after", "x", ran.append, "after")
        a.forget("gone")
        release.set()
        assert a.idle()
        assert ran == ["after"], (
            "a forgotten session's action must not run; an error must not stop the thread"
        )
    finally:
        a.stop()
