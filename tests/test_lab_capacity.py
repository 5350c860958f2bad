"""What keeps many lab sessions in real time on one core: the cheap per-tick paths give the
same answers as the general ones, plots are spread over the scheduler's ticks, and a
frame with nothing new sends nothing."""

from __future__ import annotations

import math

import numpy as np
from live_server import free_port

from footlab.server.gui import Panels
from footlab.server.scene import Scene
from footlab.server.scheduler import Scheduler, Ticker
from footlab.server.session import LabSession
from footlab.sim.design import design
from footlab.sim.mujoco_sim import CONTACT_STATES, BipedSim


def same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def rocking_run() -> tuple[BipedSim, np.ndarray]:
    """Independent ankles with a large miscalibration: the feet rock onto heel and toe,
    lift, the biped falls and is reset: every contact state appears."""
    sim = BipedSim(controller=design("independent").K, offsets=(0.0, -6.0))
    rec = np.zeros((20_000, sim._ns + 3))
    for c in range(0, len(rec), 1000):
        sim._advance(rec[c : c + 1000])
    return sim, rec


def test_contact_states_are_decodes_states_on_every_step():
    sim, rec = rocking_run()
    full = sim.decode(rec)["state"]
    assert set(np.unique(full)) == {0, 1, 2, 3}, "the run must visit flat, heel, toe and air"
    assert np.array_equal(sim._contact_states(rec), full)


def test_one_row_sensors_agree_with_the_vectorised_decode():
    sim = BipedSim(controller=design("independent").K, offsets=(0.0, -6.0))
    seen = set()
    for _ in range(3000):
        sim.step(7)
        dec, s = sim.decode(sim._last[None, :]), sim.sensors()
        assert same(s.cop_joint, float(dec["cop_joint"][0]))
        assert same(s.theta, float(dec["theta"][0])) and same(s.com_height, float(dec["com_height"][0]))
        for j, foot in enumerate(("left", "right")):
            f = s.feet[foot]
            seen.add(f.contact)
            assert f.contact == CONTACT_STATES[int(dec["state"][0, j])]
            assert f.contacts == int(dec["found"][0, j])
            assert same(f.load, float(dec["load"][0, j])) and same(f.cop, float(dec["cop"][0, j]))
            assert all(same(a, float(b)) for a, b in zip(f.grf, dec["grf"][0, j], strict=True))
            assert all(same(a, float(b)) for a, b in zip(f.cop_world, dec["cop_world"][0, j], strict=True))
    assert seen == set(CONTACT_STATES), f"only {seen} seen: the check must cover every contact state"


def test_plots_are_spread_over_the_ticks():
    sch = Scheduler("t", scene_hz=32.0, plot_hz=10.0)
    tickers = [Ticker(LabSession(f"s{i}"), None) for i in range(7)]
    for t in tickers:
        sch.add(t)
    phases = [t.phase for t in tickers]
    assert sch.plot_every == 3
    assert sorted(phases.count(p) for p in range(3)) == [2, 2, 3], f"phases {phases}"


def test_a_frame_with_nothing_new_sends_nothing():
    """Quiet stance, paused: after the first frame, the real scene and panels (on a real viser
    server, no browser needed) collect nothing more to send, so no batch is opened."""
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        s = LabSession("q")
        s.set_paused(True)
        scene = Scene(server.scene, s)
        panels = Panels(server, s, scene)

        def collect() -> list:
            ops: list = []
            f = s.frame()
            scene.draw(f, ops.append)
            panels.draw(s, f, ops.append)
            return ops

        first = collect()
        sent = {(type(h).__name__, prop) for h, prop, _ in first}
        assert ("FrameHandle", "position") in sent and ("FrameHandle", "wxyz") in sent, sent
        assert any(prop == "content" for _, prop, _ in first), "the first frame writes the status text"
        assert collect() == [] and collect() == [], "an unchanged frame must send nothing"
        s.set_paused(False)
        s.advance(50)
        assert collect(), "a moving biped sends its poses again"
    finally:
        server.stop()


def test_the_flat_fast_path_gives_the_same_events(monkeypatch):
    """Ticks where both soles keep 3+ contact points skip the per-step contact rule; the
    events (heel and toe lifts, falls) must be exactly those of the full rule."""

    def events(fast: bool) -> list[dict]:
        sim = BipedSim(controller=design("independent").K, offsets=(0.0, -6.0))
        if not fast:
            monkeypatch.setattr(sim, "_c_found_min", lambda rec: 0.0)
        for _ in range(600):
            sim.step(31)
        return list(sim.events)

    fast, full = events(True), events(False)
    assert full and {e["kind"] for e in full} >= {"heel_lift", "toe_lift", "fall"}, full
    assert fast == full


def test_a_body_is_sent_where_it_moved_more_than_its_tolerance_from_what_was_last_sent():
    """Over a rocking run (case independent), the scene sends a body's position (orientation)
    exactly when some component moved more than ``POSE_TOL`` from the value last sent, every
    body again after ``resend``, and nothing of a support parked below the floor."""
    import viser

    from footlab.server.scene import POSE_TOL

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        s = LabSession("m")
        s.set_case("independent")
        scene = Scene(server.scene, s)
        names = {id(node): name for name, node in scene.frames.items()}
        last: dict[tuple[str, str], np.ndarray] = {}
        sent_any = 0
        for i in range(150):
            if i == 100:
                scene.resend()
                last.clear()
            s.advance(31)
            f = s.frame()
            ops: list = []
            scene.draw(f, ops.append)
            got = {
                (names[id(h)], prop): np.array(v)
                for h, prop, v in ops
                if id(h) in names and prop != "visible"
            }
            expected = {}
            for name, (pos, quat) in f.poses.items():
                if name.endswith("_support") and pos[2] <= -0.5:
                    continue
                for prop, v, tol in (("position", pos, POSE_TOL[0]), ("wxyz", quat, POSE_TOL[1])):
                    old = last.get((name, prop))
                    if old is None or np.max(np.abs(v - old)) > tol:
                        expected[(name, prop)] = last[(name, prop)] = v.copy()
            assert got.keys() == expected.keys(), (i, sorted(got), sorted(expected))
            for key, v in expected.items():
                np.testing.assert_array_equal(got[key], v)
            sent_any += bool(got)
            if i == 100:
                assert len(got) == 2 * sum(
                    1 for n, (p, _) in f.poses.items() if not n.endswith("_support") or p[2] > -0.5
                )
        assert 10 < sent_any < 150, f"{sent_any} of 150 frames sent a pose: the run should rock and rest"
    finally:
        server.stop()
