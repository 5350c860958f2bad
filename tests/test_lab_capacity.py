"""What keeps many lab sessions in real time on one core: the cheap per-tick paths give the
same answers as the general ones, plots are spread over the scheduler's ticks, and a
frame with nothing new sends nothing."""

from __future__ import annotations

import math
import threading

import numpy as np

from footlab.server.lab import LabView
from footlab.server.session import LabSession, Scheduler, Ticker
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


class FakeHandle:
    def __init__(self) -> None:
        self.assigned: list[str] = []

    def __setattr__(self, name, value) -> None:
        if name != "assigned":
            self.assigned.append(name)
        object.__setattr__(self, name, value)


class FakeClient:
    def __init__(self) -> None:
        self.atomics = 0

    def atomic(self):
        client = self

        class Batch:
            def __enter__(self):
                client.atomics += 1

            def __exit__(self, *exc):
                return False

        return Batch()

    def add_notification(self, *a, **k) -> None:
        pass


def test_a_frame_with_nothing_new_sends_nothing():
    """Quiet stance, paused: after the first frame, no node, text or batch is sent."""
    s = LabSession("q")
    s.set_paused(True)
    view = LabView.__new__(LabView)  # the render path only, on fake handles
    view.client, view.session, view.closed, view.renders = FakeClient(), s, False, 0
    view.magnification, view.show_markers, view.show_arrows, view.show_plots = 20.0, True, True, False
    view._sent, view._texts, view._contact, view._busy = (
        {},
        {},
        {"left": "flat", "right": "flat"},
        threading.Lock(),
    )
    view.frames = {name: FakeHandle() for name in s.sim.frames()}
    view.cop_nodes = {f: FakeHandle() for f in ("left", "right")}
    view.arrows = {f: FakeHandle() for f in ("left", "right")}
    view.joint_node, view.status, view.readout, view.event_log = (FakeHandle() for _ in range(4))
    view.render(s, True)
    assert view.client.atomics == 1 and view.frames["body"].assigned == ["position", "wxyz"]
    before = {id(h): len(h.assigned) for h in (*view.frames.values(), view.status, view.readout)}
    view.render(s, True)
    view.render(s, False)
    assert view.client.atomics == 1, "an unchanged frame must not open a batch (nor wake viser)"
    assert {id(h): len(h.assigned) for h in (*view.frames.values(), view.status, view.readout)} == before
