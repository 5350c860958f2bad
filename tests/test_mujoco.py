"""The MuJoCo biped: it is the paper's model, it senses what a force plate would, and the
four controller cases of Section III do on it what they did on the linear model and the
Sarcos Primus."""

from __future__ import annotations

import logging
import math

import mujoco
import numpy as np
import pytest

from footlab.sim import mujoco_log
from footlab.sim.biped import BipedParams, body_inertial, build
from footlab.sim.checks import FootlabError
from footlab.sim.design import design
from footlab.sim.disturbances import Noise, Push, Scenario
from footlab.sim.linear_sim import simulate
from footlab.sim.metrics import series, summarise
from footlab.sim.mujoco_sim import STEPPINGS, BipedSim, run
from footlab.sim.params import BalanceParams

P = BipedParams()
TABLE_I = BalanceParams()


COUPLED = design("coupled", P.balance).K  # the gain every live-sim test below runs


@pytest.fixture(scope="module")
def designs():
    return {case: design(case, P.balance).K for case in ("coupled", "sum", "difference", "independent")}


def settled(model, seconds=0.3):
    data = mujoco.MjData(model)
    for _ in range(int(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    return data


# -- the model is the paper's pendulum ----------------------------------------------------


def test_body_has_table_one_ml_and_inertia_about_the_ankle_axis():
    m = build(P)
    body = m.body("body").id
    mass, z = m.body_mass[body], m.body_ipos[body][2]
    assert m.opt.timestep == TABLE_I.ts
    assert mass * z == pytest.approx(TABLE_I.ml, rel=1e-6), (
        "m times CoM height above the ankle must be Table I's m l"
    )
    # The body frame origin is on the ankle axis: parallel axis from the CoM to it.
    assert m.body_inertia[body][1] + mass * z**2 == pytest.approx(TABLE_I.inertia, rel=1e-6)
    M, com, _ = body_inertial(P)
    assert M == pytest.approx(P.body_mass) and com[2] == pytest.approx(P.com_height)
    assert 2.0 < P.height < 2.6, f"Table I's I / (m l) = 1.528 m makes a tall body; got H = {P.height:.2f} m"


def test_a_given_mass_puts_the_rest_of_the_inertia_in_the_torso():
    p = BipedParams(balance=BalanceParams(mass=30.0))
    m = build(p)
    b = m.body("body").id
    assert m.body_mass[b] == pytest.approx(30.0)
    assert m.body_mass[b] * m.body_ipos[b][2] == pytest.approx(TABLE_I.ml, rel=1e-6)
    assert m.body_inertia[b][1] + 30.0 * m.body_ipos[b][2] ** 2 == pytest.approx(TABLE_I.inertia, rel=1e-6)


def test_linearised_about_quiet_stance_it_is_eq_3_and_4():
    """mjd_transitionFD at the mj_inverse setpoint; the fast contact modes are cut off by
    modal truncation, leaving the pendulum's two modes in (θ, θ̇) coordinates."""
    m = build(P)
    d = settled(m)
    d.qvel[:] = 0
    mujoco.mj_inverse(m, d)
    ankles = [m.joint(f"{s}_ankle").dofadr[0] for s in ("left", "right")]
    d.ctrl[:] = d.qfrc_inverse[ankles]  # the torques that hold quiet stance (≈ 0: CoM over the ankles)
    assert np.abs(d.ctrl).max() < 1e-6, "upright with the CoM above the ankle axis needs no ankle torque"
    nv, h = m.nv, m.opt.timestep
    A, B = np.zeros((2 * nv, 2 * nv)), np.zeros((2 * nv, m.nu))
    mujoco.mjd_transitionFD(m, d, 1e-6, True, A, B, None, None)
    lam, V = np.linalg.eig(A)
    up = int(np.argmax(lam.real))
    down = int(np.argmin(np.abs(lam - (2 - lam[up].real))))  # the stable twin, 1 - h ω
    idx = [up, down]
    W = np.linalg.inv(V)[idx].real
    pitch = 3 + 1  # free joint dofs: x y z, then the body's angular velocity about its own y
    T = np.array([V[pitch, idx].real, V[nv + pitch, idx].real])  # (θ, θ̇) of the two modes
    A_red = T @ np.diag(lam[idx].real) @ np.linalg.inv(T)
    B_red = T @ W @ B
    mgl_I = TABLE_I.ml * TABLE_I.g / TABLE_I.inertia
    assert A_red[1, 0] / h == pytest.approx(mgl_I, rel=0.02), (
        f"the upright body must fall with θ̈ = (m g l / I) θ = {mgl_I:.3f} θ; got {A_red[1, 0] / h:.3f}"
    )
    for k, side in enumerate(("left", "right")):
        assert B_red[1, k] / h == pytest.approx(1 / TABLE_I.inertia, rel=0.02), (
            f"a unit {side} ankle torque must give θ̈ = 1/I = {1 / TABLE_I.inertia:.5f}; got {B_red[1, k] / h:.5f}"
        )


def test_positive_paper_torque_pushes_the_body_forward_and_the_cop_back():
    """Sign of the motor, tested rather than assumed: τ > 0 (paper) on the body pushes it
    forward, so the foot carries -τ and the floor moves its CoP behind the ankle."""
    sim = BipedSim(P, np.zeros((2, 4)), offsets=(2.0, 2.0), auto_reset=False)
    sim.step(50)
    s = sim.sensors()
    assert s.tau == pytest.approx((2.0, 2.0)), "the actuator force must be the commanded paper torque"
    assert s.theta_dot > 0, f"τ > 0 must tip the body forward; θ̇ = {s.theta_dot:.4g} rad/s"
    for name, f in s.feet.items():
        # Moments on the (light) foot about its ankle: -τ from the motor, and the ground
        # force (Fx, Fz) acting ankle_height below at the CoP: x_cop = -(τ + h Fx) / Fz.
        want = -(2.0 + P.ankle_height * f.grf[0]) / f.load
        assert want < 0 and f.cop == pytest.approx(want, rel=0.02), (
            f"{name} CoP {f.cop * 1e3:.2f} mm: a foot carrying -2 N m under {f.load:.0f} N "
            f"has its CoP at {want * 1e3:.2f} mm (behind the ankle)"
        )


# -- sensing ----------------------------------------------------------------------------------

BOX = """<mujoco><option timestep="0.001"/><worldbody>
  <geom name="floor" type="plane" size="1 1 .1"/>
  <body name="box" pos="0.3 0.1 0.05"><freejoint/>
    <geom name="box" type="box" size="0.05 0.03 0.05" mass="2"/></body>
</worldbody><sensor>
  <contact name="net" geom1="box" num="1" data="found force torque pos" reduce="netforce"/>
</sensor></mujoco>"""


def test_contact_sensor_on_a_box_on_a_plane():
    """The semantics the biped relies on: 'found' counts the corners, 'force' is what geom1
    exerts on the other geom, in world axes, and 'pos' is the centre of pressure."""
    m = mujoco.MjModel.from_xml_string(BOX)
    d = settled(m, 0.5)
    found, force, pos = d.sensordata[0], d.sensordata[1:4], d.sensordata[7:10]
    assert found == 4, "a resting box touches the plane at its 4 bottom corners"
    assert -force[2] == pytest.approx(2 * 9.81, rel=1e-6), "the floor carries m g"
    assert pos[:2] == pytest.approx([0.3, 0.1], abs=1e-9), "a symmetric box has its CoP at its centre"
    # A pitch moment shifts the CoP by τ / (m g), in world x.
    d.xfrc_applied[1, 4] = 0.3
    for _ in range(1000):
        mujoco.mj_step(m, d)
    assert d.sensordata[7] - 0.3 == pytest.approx(0.3 / (2 * 9.81), rel=0.02), (
        "a 0.3 N m moment about +y must move the CoP 15 mm forward"
    )
    # Friction shows in world x too: the box pushes the floor the way it is pushed.
    d.xfrc_applied[1] = [5, 0, 0, 0, 0, 0]
    for _ in range(200):
        mujoco.mj_step(m, d)
    assert d.sensordata[1] == pytest.approx(5.0, rel=1e-3)


def test_quiet_stance_sensing():
    s = BipedSim(P, COUPLED, offsets=(0.0, 0.0)).sensors()
    w = (P.body_mass / 2 + P.foot_mass) * P.balance.g
    for name, f in s.feet.items():
        assert f.contact == "flat" and f.contacts == 4, f"{name} foot must stand flat on its 4 corners"
        assert f.load == pytest.approx(w, rel=1e-3), f"each foot carries half the body and itself: {w:.1f} N"
        assert f.grf[2] == pytest.approx(f.load) and abs(f.cop) < 1e-6
    assert s.com_height == pytest.approx(P.com_height + P.ankle_height, abs=2e-3)


# -- the four cases of Section III, on the defaults (right ankle offset -0.5 N m) ----------


def test_case4_coupled_aligns_the_feet_despite_the_offset(designs):
    r = run(designs["coupled"], P, duration=10.0)
    gap = abs(r.cop[-1, 0] - r.cop[-1, 1])
    assert gap < 1e-3, (
        f"coupled integrators must bring the CoPs together: |CoP_L - CoP_R| = {gap * 1e3:.3f} mm"
    )
    assert abs(r.theta[-1]) < 1e-3 and not r.events, "the body stays upright, the feet flat"


def test_case1_sum_keeps_a_cop_difference_like_the_linear_model(designs):
    d = designs["sum"]
    r = run(d, P, duration=5.0)
    lin = simulate(d, P.linear_params(), duration=5.0)
    assert abs(r.cop_joint[-1]) < 1e-4, (
        f"the summed integrator zeroes the joint CoP; got {r.cop_joint[-1] * 1e3:.3f} mm"
    )
    got, want = r.cop[-1, 0] - r.cop[-1, 1], lin.cop[-1, 0] - lin.cop[-1, 1]
    assert abs(want) > 2e-3 and got == pytest.approx(want, rel=0.15), (
        f"nothing integrates the torque difference, so the offset splits the feet: "
        f"CoP difference {got * 1e3:.2f} mm vs linear {want * 1e3:.2f} mm"
    )


def test_case2_difference_keeps_a_joint_offset_and_lean_like_the_linear_model(designs):
    d = designs["difference"]
    r = run(d, P, duration=4.0)
    lin = simulate(d, P.linear_params(), duration=4.0)
    assert abs(r.tau[-1, 0] - r.tau[-1, 1]) < 1e-2, "the difference integrator equalises the torques"
    assert r.cop_joint[-1] == pytest.approx(lin.cop_joint[-1], rel=0.15), (
        f"nothing integrates the summed torque, so the offset moves the joint CoP: "
        f"{r.cop_joint[-1] * 1e3:.2f} mm vs linear {lin.cop_joint[-1] * 1e3:.2f} mm"
    )
    assert abs(lin.theta[-1]) > 1e-3 and r.theta[-1] == pytest.approx(lin.theta[-1], rel=0.15), (
        f"and the body leans to balance it: θ = {r.theta[-1]:.5f} vs linear {lin.theta[-1]:.5f} rad"
    )


def test_case3_independent_rocks_one_foot_onto_its_heel_and_the_other_onto_its_toe(designs):
    r = run(designs["independent"], P, duration=3.6)
    first = {}
    for e in r.events:
        first.setdefault(e["kind"], e)
    assert "fall" not in first or first["fall"]["t"] > max(first["toe_lift"]["t"], first["heel_lift"]["t"])
    assert first["toe_lift"]["foot"] == "left" and first["heel_lift"]["foot"] == "right", (
        f"as on the robot, the left foot rocks back on its heel and the right forward onto its toe: {r.events}"
    )
    k = int(first["toe_lift"]["t"] / P.balance.ts)
    assert r.tau[k, 0] > 5 and r.tau[k, 1] < -5, (
        f"the torques diverge in opposite directions until a foot's CoP reaches its edge: {r.tau[k]} N m"
    )
    assert abs(r.theta[k]) < 1e-3, "the body, seeing only their sum, stays upright meanwhile"
    assert (
        r.extra_series["contact_left"][k + 20] == "heel" and r.extra_series["contact_right"][k + 20] == "toe"
    )


def test_torque_limit_clamps_and_the_integrators_see_the_clamped_torque():
    sim = BipedSim(BipedParams(torque_limit=0.2), np.zeros((2, 4)), offsets=(0.0, -0.5), auto_reset=False)
    sim.step(100)
    s = sim.sensors()
    assert s.tau == pytest.approx((0.0, -0.2)), "the -0.5 N m offset is clamped to the 0.2 N m limit"
    assert s.integrators[1] == pytest.approx(-0.2 * 100 * P.balance.ts), (
        "the integrator accumulates the applied (clamped) torque, not the command"
    )


def test_an_initial_lean_keeps_the_feet_flat_and_is_caught(designs):
    r = run(designs["coupled"], P, x0=[0.01, 0.0], duration=3.0, offsets=(0.0, 0.0))
    assert r.theta[0] == pytest.approx(0.01, rel=1e-6)
    assert r.extra_series["contact_left"][0] == "flat" and abs(r.theta[-1]) < 2e-3
    assert not [e for e in r.events if e["kind"] == "fall"]


# -- pushes, falls, scenarios -----------------------------------------------------------------


def test_coupled_survives_a_2_newton_second_push(designs):
    """20 N for 0.1 s at l = I/(m l): within the ~3.6 N s that feet of ±5 cm can catch."""
    r = run(designs["coupled"], P, duration=5.0, pushes=[Push(0.2, 0.1, 20.0)])
    assert not [e for e in r.events if e["kind"] == "fall"], f"it must not fall: {r.events}"
    assert abs(r.theta).max() > 2e-3, "the push must be felt"
    assert abs(r.theta[-1]) < 1e-3 and all(
        v == "flat" for v in (r.extra_series["contact_left"][-1], r.extra_series["contact_right"][-1])
    )


def test_sideways_it_is_passively_stable_through_the_stance_width():
    """No ankle acts in the frontal plane (Sec. V): a sideways shove rolls the body onto
    one foot, and the 20 cm stance brings it back by gravity alone."""
    sim = BipedSim(P, COUPLED, offsets=(0.0, 0.0), auto_reset=False)
    sim.step(100)
    sim.push(0.0, 0.1, lateral=60.0)
    sim.step(600)
    assert ("airborne", "right") in [(e["kind"], e["foot"]) for e in sim.events], "the push must lift a foot"
    sim.step(2400)
    R = sim.data.body("body").xmat.reshape(3, 3)
    assert abs(R[1, 2]) < 1e-3 and not sim.sensors().fallen, "back level on both feet"
    assert not [e for e in sim.events if e["kind"] == "fall"]


def test_a_big_push_is_a_fall_and_the_sim_resets_itself():
    sim = BipedSim(P, COUPLED, reset_delay=0.3)
    sim.step(100)
    sim.push(300.0, 0.2)
    sim.step(2500)
    kinds = [e["kind"] for e in sim.events]
    assert "fall" in kinds and "reset" in kinds, f"a 60 N s shove must topple it, then reset: {sim.events}"
    fall = next(e for e in sim.events if e["kind"] == "fall")
    reset = next(e for e in sim.events if e["kind"] == "reset")
    assert reset["t"] == pytest.approx(fall["t"] + 0.3, abs=2e-3) and sim.fall_reason == "tilt"
    assert abs(sim.state()["theta"]) < 0.01 and not sim.sensors().fallen, "standing again after the reset"


@pytest.mark.parametrize("blow_up", [False, True])
def test_the_compiled_steps_are_the_python_loop_bit_for_bit(blow_up):
    """``sim.mujoco_kernel``: the compiled standing steps, the Python loop through ctypes and
    the Python loop through the bindings give the same records, to the bit, through a shove
    and its fall, the reset, a raised support (a ramp: the Python loop), and a state that
    blows up (MuJoCo resets its data itself: the compiled steps' other way to stop)."""
    runs = []
    for path in STEPPINGS:
        sim = BipedSim(P, COUPLED, reset_delay=0.3)
        assert sim._stand is not None, "this platform runs the compiled steps"
        sim.set_stepping(path)
        assert (sim._stand is not None) == (path == "compiled")
        assert (sim._steps_c[0].func is mujoco.mj_step1) == (path == "bindings")
        rows = []
        sim.step(100)
        sim.push(300.0, 0.2)  # topples it: a fall, then a reset
        for i in range(36):
            if i == 26:
                sim.set_scenario(Scenario("raised_support", foot="left"))
            if blow_up and i == 20:
                sim.data.qvel[0] = np.nan  # MuJoCo's check resets the data on the next step
            sim.step(97)
            rows.append(sim._last.copy())
        runs.append((np.array(rows), [(e["kind"], e["t"]) for e in sim.events], sim.fall_reason))
    with pytest.raises(FootlabError, match="stepping must be one of compiled, ctypes, bindings"):
        sim.set_stepping("fast")
    (a, ev, why), *others = runs
    kinds = [k for k, _ in ev]
    assert "fall" in kinds and "reset" in kinds, kinds
    assert why == ("non-finite state" if blow_up else "tilt"), why
    for b, ev_b, why_b in others:
        assert ev_b == ev and why_b == why
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    "scenario", [None, *[Scenario(k, foot="left") for k in ("raised_support", "short_foot")]]
)
def test_the_contacts_use_a_small_part_of_mujocos_arena(scenario, designs):
    """Why ``c_steps`` may skip the bindings' error handling: mj_step's one error is its arena
    running out, and the worst contacts (a raised support, a fall on a shove) stay far from it."""
    sim = BipedSim(P, designs["independent"], scenario=scenario, reset_delay=0.2)
    for i in range(20):
        sim.push(200.0 if i % 2 else -200.0, 0.2)
        sim.step(400)
    assert "fall" in [e["kind"] for e in sim.events]
    assert sim.data.maxuse_arena < 0.01 * sim.model.narena, (sim.data.maxuse_arena, sim.model.narena)


def test_a_non_finite_state_is_a_fall_not_a_crash():
    sim = BipedSim(P, COUPLED, auto_reset=False)
    sim._a = [math.nan, 0.0]  # as if the integrators had blown up (without making MuJoCo log)
    sim.step(5)
    assert [e["kind"] for e in sim.events] == ["fall"] and sim.fall_reason == "non-finite state"
    assert np.all(np.isfinite(sim.data.qpos))


def test_support_scenarios_switch_mid_run():
    sim = BipedSim(P, COUPLED, offsets=(0.0, 0.0), reset_delay=0.2)
    sim.step(200)
    sim.set_scenario(Scenario("short_foot", foot="left", heel_cut=0.03))
    sim.step(500)
    g = sim.model.geom("left_foot")
    assert g.size[0] == pytest.approx(0.035) and g.pos[0] == pytest.approx(0.015), "sole now 7 cm, heel cut"
    s = sim.sensors()
    assert s.feet["left"].contact == "flat" and -0.02 < s.feet["left"].cop < 0.05
    sim.set_scenario(Scenario("compliant_pad", foot="left"))
    sim.step(1500)
    sink = sim.data.site("right_foot").xpos[2] - sim.data.site("left_foot").xpos[2]
    assert 1e-3 < sink < 5e-3, (
        f"on the compliant pad the left foot sinks in a few mm; got {sink * 1e3:.2f} mm"
    )
    assert all(f.contact == "flat" for f in sim.sensors().feet.values()), "and both feet stay flat"
    sim.set_scenario(Scenario("raised_support", foot="right", height=0.003, ramp=0.5))
    sim.step(1500)
    s = sim.sensors()
    z = {side: sim.data.site(f"{side}_foot").xpos[2] for side in ("left", "right")}
    assert z["right"] - z["left"] == pytest.approx(0.003, abs=1e-3), "the right foot stands 3 mm higher"
    assert s.feet["right"].load + s.feet["left"].load > 250 and not s.fallen
    assert not [e for e in sim.events if e["kind"] == "fall"], f"no fall so far: {sim.events}"
    sim.set_scenario(Scenario("removed_support", foot="right"))
    sim.step(2000)
    kinds = [(e["kind"], e["foot"]) for e in sim.events]
    assert ("airborne", "right") in kinds, f"with its support gone the right foot loses contact: {kinds}"
    assert ("fall", None) in kinds, "standing on one sagittal hinge, the body tips over sideways"
    sim.set_scenario(None)
    sim.reset()
    sim.step(500)
    assert all(f.contact == "flat" for f in sim.sensors().feet.values())


def test_run_is_a_metrics_run_with_contact_series(designs):
    r = run(designs["coupled"], P, duration=0.5, noise=Noise(theta=1e-4, torque=0.01))
    summ, ser = summarise(r), series(r, max_points=50)
    assert summ["finite"] and not summ["fell"] and summ["events"] == r.events
    assert set(ser["contact_left"]) == {"flat"} and len(ser["contact_right"]) == len(ser["t"]) <= 50
    assert r.load.shape == r.cop.shape == (501, 2)


def test_run_switches_scenarios_at_their_times():
    r = run(COUPLED, TABLE_I, duration=1.0, scenarios=[Scenario("removed_support", foot="left", t=0.4)])
    air = [e for e in r.events if e["kind"] == "airborne"]
    assert air and air[0]["foot"] == "left" and 0.4 <= air[0]["t"] < 0.5, (
        f"left foot airborne after 0.4 s: {r.events}"
    )
    assert r.extra_series["contact_left"][300] == "flat" and r.extra_series["contact_left"][600] == "air"
    assert np.isnan(r.cop[600, 0]) and r.load[600, 0] == 0.0, "no load, no CoP under a foot in the air"


def test_gains_and_offsets_change_live():
    sim = BipedSim(P, design("sum", P.balance).K)
    sim.step(3000)
    assert abs(sim.sensors().feet["left"].cop - sim.sensors().feet["right"].cop) > 2e-3
    sim.set_controller(COUPLED)
    sim.set_offsets((0.0, -0.5))
    sim.step(8000)
    s = sim.sensors()
    assert abs(s.feet["left"].cop - s.feet["right"].cop) < 1e-3, "switched to coupled, the CoPs realign"


# -- bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            dict(stance_width=0.05),
            "stance_width (0.05 m) must exceed foot_width (0.08 m) or the feet overlap",
        ),
        (dict(foot_mass=-1.0), "foot_mass must be finite and > 0 kg; got -1.0"),
        (dict(fall_angle=2.0), "fall_angle must be < pi/2 rad; got 2.0"),
        (dict(contact_timeconst=0.001), "contact_timeconst (0.001 s) must be >= 2 ts (0.002 s)"),
        (dict(balance=BalanceParams(mass=20.0)), "no body of human proportions has m l = 34.29 kg m"),
        (dict(balance={"ml": 1.0}), "balance must be a BalanceParams; got dict"),
    ],
)
def test_bad_parameters_raise(kwargs, message):
    with pytest.raises(FootlabError, match=None) as err:
        BipedParams(**kwargs)
    assert message in str(err.value)


def test_bad_controller_scenario_and_run_arguments():
    with pytest.raises(FootlabError, match=r"Incompatible dimensions of K matrix; expected \(2, 4\)"):
        BipedSim(P, np.zeros((2, 3)))
    with pytest.raises(FootlabError, match="unknown scenario 'flood'"):
        Scenario("flood")
    with pytest.raises(FootlabError, match="unknown scenario foot 'middle'; choose one of 'left', 'right'"):
        Scenario("short_foot", foot="middle")
    with pytest.raises(FootlabError, match="offsets must have length 2"):
        run(COUPLED, offsets=(1.0,), duration=0.01)
    with pytest.raises(FootlabError, match="short_foot leaves"):
        BipedSim(P, COUPLED).set_scenario(Scenario("short_foot", heel_cut=0.06, toe_cut=0.04))


# -- the full state, noise, pushes that overlap, the torque limit of the parameters ------------


def test_run_starts_from_a_full_four_state_x0(designs):
    K = designs["coupled"]
    x0 = [0.0, 0.0, 1.0, -1.0]  # integrators only: the first command is -K x0
    r = run(K, P, x0=x0, duration=0.05, offsets=(0.0, 0.0), auto_reset=False)
    np.testing.assert_allclose(r.tau[0], -K @ np.array(x0), rtol=1e-3, atol=1e-3)
    assert r.integrators[0] == pytest.approx(x0[2:]), "the first command reads x0's integrators"
    assert r.integrators[1] == pytest.approx(np.array(x0[2:]) + TABLE_I.ts * r.tau[0], rel=1e-9), (
        "which then add the torque applied"
    )
    lean = run(K, P, x0=[0.01, 0.0, 0.0, 0.0], duration=0.01, auto_reset=False)
    assert lean.theta[0] == pytest.approx(0.01, rel=1e-3)
    with pytest.raises(
        FootlabError, match=r"x0 must have length 2 \(\[θ0, θ̇0\] or 4 states\); got shape \(3,\)"
    ):
        run(K, P, x0=[0.0, 0.0, 1.0], duration=0.01)


def test_noise_is_reproducible_from_its_seed_and_from_any_split_of_the_steps(designs):
    K, noise = designs["coupled"], Noise(theta=2e-4, theta_dot=1e-3, torque=0.05)
    a = run(K, P, duration=0.6, noise=noise, seed=7)
    b = run(K, P, duration=0.6, noise=noise, seed=7)
    c = run(K, P, duration=0.6, noise=noise, seed=8)
    np.testing.assert_array_equal(a.tau, b.tau)
    np.testing.assert_array_equal(a.integrators, b.integrators)
    assert np.abs(a.tau - c.tau).max() > 1e-3, "another seed, other noise"
    quiet = run(K, P, duration=0.6)
    assert np.abs(a.tau - quiet.tau).max() > 1e-3, "the noise reaches the controller"
    # A live sim stepped in lab ticks draws the same noise as one long step.
    s1, s2 = BipedSim(P, K, noise=noise, seed=3), BipedSim(P, K, noise=noise, seed=3)
    s1.step(31 * 20)
    for _ in range(20):
        s2.step(31)
    assert s1.state() == s2.state()


def test_overlapping_pushes_add_up_as_on_the_linear_engine(designs):
    K = designs["coupled"]
    twice = run(K, P, duration=1.0, pushes=[Push(0.2, 0.1, 10.0), Push(0.2, 0.1, 10.0)])
    once = run(K, P, duration=1.0, pushes=[Push(0.2, 0.1, 20.0)])
    np.testing.assert_array_equal(twice.theta, once.theta)
    staggered = run(K, P, duration=1.0, pushes=[Push(0.2, 0.1, 10.0), Push(0.25, 0.1, 10.0)])
    peak = {name: np.abs(r.theta).max() for name, r in (("once", once), ("staggered", staggered))}
    lone = np.abs(run(K, P, duration=1.0, pushes=[Push(0.2, 0.1, 10.0)]).theta).max()
    assert lone < peak["staggered"] < peak["once"], f"the second push adds to the first: {peak}, lone {lone}"


def test_run_keeps_the_torque_limit_of_its_parameters():
    r = run(
        np.zeros((2, 4)), BipedParams(torque_limit=0.2), offsets=(0.0, -0.5), duration=0.05, auto_reset=False
    )
    assert r.tau[-1] == pytest.approx((0.0, -0.2)), "the -0.5 N m offset is clamped to the 0.2 N m limit"


def test_a_case_name_is_designed_by_the_caller():
    with pytest.raises(FootlabError, match=r"design case 'coupled' first \(footlab.design\(...\).K\)"):
        BipedSim(P, "coupled")
    with pytest.raises(FootlabError, match="BipedSim needs a gain K"):
        BipedSim(P)


# -- MuJoCo's warnings: footlab's log, rate-limited, no MUJOCO_LOG.TXT ---------------------------


def test_a_diverging_gain_writes_no_mujoco_log_file_and_logs_a_bounded_number_of_records(
    tmp_path, monkeypatch, caplog, capfd
):
    monkeypatch.chdir(tmp_path)
    mujoco_log.SINK.reset()
    caplog.set_level(logging.WARNING, logger="footlab.mujoco")
    sim = BipedSim(P, -np.full((2, 4), 1e12), reset_delay=0.5)  # blows up, resets, blows up, ...
    sim.step(4000)
    falls = [e for e in sim.events if e["kind"] == "fall"]
    assert len(falls) >= 5, f"the gain must fall again and again: {sim.events}"
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists(), "MuJoCo must not write its log file into the cwd"
    records = [r for r in caplog.records if r.name == "footlab.mujoco"]
    assert 1 <= len(records) <= 3, f"{len(records)} records for {len(falls)} blow-ups: not rate-limited"
    assert "Nan, Inf or huge value" in records[0].getMessage()
    assert "Nan, Inf" not in capfd.readouterr().err, "nor print it raw to stderr"


def test_the_rate_limit_counts_repeats_and_tells_them_later():
    clock = [0.0]
    logger = logging.getLogger("footlab.test_rate_limit")
    records: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record):
            records.append(record.getMessage())

    logger.addHandler(Keep())
    logger.propagate = False
    sink = mujoco_log.RateLimitedLog(logger, interval=60.0, clock=lambda: clock[0])
    for i in range(1000):  # one kind: the numbers differ, the text does not
        clock[0] = i * 0.05
        sink(f"Nan, Inf or huge value in QACC at DOF {i % 3}. Time = {i * 0.05:.4f}.")
    sink("another warning")
    assert records == [
        "MuJoCo: Nan, Inf or huge value in QACC at DOF 0. Time = 0.0000.",
        "MuJoCo: another warning",
    ]
    clock[0] = 61.0
    sink("Nan, Inf or huge value in QACC at DOF 1. Time = 61.0000.")
    assert records[-1].endswith("(and 999 like it in the 61 s before)"), records[-1]
    sink("Nan, Inf or huge value in QACC at DOF 2. Time = 61.5.")
    sink.flush()
    assert records[-1].endswith("(repeated 1 more times)") and len(records) == 4
    logger.propagate = True


def test_a_broken_log_does_not_break_the_simulation():
    class Broken(logging.Logger):
        def warning(self, *a, **k):
            raise RuntimeError("disk full")

    mujoco_log.RateLimitedLog(Broken("x"))("Nan, Inf or huge value")  # must not raise
