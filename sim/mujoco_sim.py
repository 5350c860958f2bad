"""The headless MuJoCo simulator: a linear state-feedback gain on the biped of ``sim.biped``.

One ``BipedSim`` is one robot: create it from ``BipedParams`` and a gain K (a ``Design``'s
``K``: the caller designs it, this module never does), ``step(n)``,
read ``state()``/``sensors()``, change the gains, offsets or scenario live, ``push``, ``reset``.
``run`` wraps it into a ``sim.metrics.Run`` so the linear and MuJoCo engines share metrics.

Control at every 1 ms step, as in the paper: τ = -K x + d on x = [θ, θ̇, a_left, a_right],
d the per-ankle offsets (the right-ankle miscalibration), clamped by the torque limit; the
integrators accumulate the torque each motor actually applied (its actuator force, which
includes offset and clamp), as the robot did with force sensing. Each step is
``mj_step1`` (positions, velocities, pose sensors), the control law on those fresh
sensors, then ``mj_step2`` (forces, contact sensors, integration): no sensing delay.

Sensing comes from MuJoCo's contact sensor, one per foot (``reduce="netforce"``): the
number of contacts, the net force the foot exerts on what it touches and its point of
application (the CoP), all in the world frame (checked on a box on a plane in
``tests/test_mujoco.py``). The ground reaction on the foot is minus that force. A foot's
CoP is reported forward of its ankle (world x), as ``sim.metrics`` expects; its contact
state (flat, heel, toe, air) follows ``sim.contact``'s rule. A state must
hold ``DWELL_STEPS`` steps to count, so contact chatter at an edge does not flood the
events. Falls (tilt past ``fall_angle``, CoM below half its standing height, or a
non-finite state) are events too; the motors then go limp and, with ``auto_reset``, the
robot is put back in quiet stance ``reset_delay`` later.

The per-step Python work is kept to a few float operations: the control law uses
precomputed indices into numpy views of mjData, and each step's sensordata row is copied
into a buffer; CoPs, states and events are computed from that buffer with numpy afterwards.
A standing biped's steps run compiled, without the GIL, and the others call libmujoco
through ctypes (``sim.mujoco_kernel`` says why: a lab worker's other threads).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from footlab.sim.biped import FEET, SUPPORT_DEPTH, SUPPORT_PARK, BipedParams, build
from footlab.sim.checks import (
    FootlabError,
    check_finite,
    check_matrix,
    check_positive,
    check_type,
    check_vector,
)
from footlab.sim.contact import AIR, CONTACT_STATES, HEEL, TOE, contact_code
from footlab.sim.disturbances import DEFAULT_OFFSETS, Noise, Push, Scenario, check_pushes, push_forces
from footlab.sim.disturbances import SCENARIOS as SCENARIOS  # re-exported: server/gui.py reads it here
from footlab.sim.metrics import Event, Run, joint_cop
from footlab.sim.mujoco_kernel import BLOWN, c_steps, kernel, time_view
from footlab.sim.params import BalanceParams

_ENTER_EVENT = {HEEL: "toe_lift", TOE: "heel_lift", AIR: "airborne"}  # on the heel only: the toe lifted
DWELL_STEPS = 10  # a contact state counts once it has held this many steps (10 ms)
LOW_FRACTION = 0.5  # fallen if the body's CoM drops below this fraction of its standing height
MAX_STEPS = 600_000  # longest run (10 min at 1 kHz)
CHUNK = 8192  # steps per inner loop call (bounds the buffers)
MAX_EVENTS = 10_000  # a live sim keeps the latest events only
STEPPINGS = ("compiled", "ctypes", "bindings")  # BipedSim.set_stepping


@dataclass(frozen=True)
class FootSensors:
    """What one foot feels, world frame."""

    contact: str  # flat | heel | toe | air
    contacts: int  # number of contact points
    grf: tuple[float, float, float]  # ground reaction force on the foot, N
    load: float  # vertical load, N
    cop: float  # CoP forward of the ankle, m (nan when airborne)
    cop_world: tuple[float, float, float]  # m


@dataclass(frozen=True)
class Sensors:
    """One step's readings."""

    t: float  # s
    theta: float  # rad, body pitch (+ forward)
    theta_dot: float  # rad/s
    tau: tuple[float, float]  # applied ankle torques (paper sign), N m
    integrators: tuple[float, float]  # a_left, a_right, N m s
    feet: dict[str, FootSensors]
    cop_joint: float  # m forward of the ankle axis (nan when both airborne)
    com_height: float  # m above the floor
    fallen: bool


def _gain(K: ArrayLike) -> np.ndarray:
    """The 2 x 4 gain on [θ, θ̇, a_left, a_right]; a case name is designed by the caller."""
    if isinstance(K, str):
        raise FootlabError(
            f"the controller must be a 2 x 4 gain K; design case {K!r} first (footlab.design(...).K)"
        )
    try:
        shape = np.shape(K)
    except ValueError:  # ragged: check_matrix says so
        shape = ()
    if len(shape) == 2 and shape[0] != 2 and shape[1] == shape[0] + 2:
        raise FootlabError(f"the biped has 2 feet; the gain K is for {shape[0]} feet (shape {shape})")
    return check_matrix(
        "K", K, (2, 4), context="(one row per ankle, states theta, theta_dot, a_left, a_right)"
    )


class BipedSim:
    """A live MuJoCo biped under linear state feedback u = -K x + d. Never raises from ``step``.

    ``controller`` is the gain K [2, 4] on [θ, θ̇, a_left, a_right] (required); ``case``
    names it for readouts (the case it was designed for; default "custom").
    """

    def __init__(
        self,
        params: BipedParams | None = None,
        controller: ArrayLike | None = None,
        offsets: ArrayLike = DEFAULT_OFFSETS,
        scenario: Scenario | None = None,
        noise: Noise | None = None,
        seed: int = 0,
        auto_reset: bool = True,
        reset_delay: float = 0.5,
        case: str = "custom",
    ) -> None:
        import mujoco

        self._mj = mujoco
        self.params = params or BipedParams()
        self.model = build(self.params)
        self.data = mujoco.MjData(self.model)
        self._time = time_view(self.data)
        self.set_stepping("compiled" if self._time is not None and kernel() is not None else "ctypes")
        m = self.model
        self.ts = float(m.opt.timestep)
        self.auto_reset = bool(auto_reset)
        self.reset_delay = check_positive("reset_delay", reset_delay, "s") if reset_delay else 0.0
        self._rng = np.random.default_rng(seed)
        self.set_noise(noise)

        adr = {m.sensor(i).name: int(m.sensor_adr[i]) for i in range(m.nsensor)}
        self._ns = int(m.nsensordata)
        self._i_zx, self._i_zz = adr["body_zaxis"], adr["body_zaxis"] + 2
        self._i_wy = adr["body_angvel"] + 1
        self._i_comz = adr["body_com"] + 2
        self._i_contact = [adr[f"{s}_contact"] for s in FEET]
        self._i_ankle = [adr[f"{s}_ankle_pos"] for s in FEET]
        self._c_found = np.array(self._i_contact)  # column indices for _contact_states
        self._c_copx = self._c_found + 7
        self._c_ankle = np.array(self._i_ankle)
        self._geom = {
            n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)
            for n in ("left_foot", "right_foot", "left_support", "right_support")
        }
        self._foot_defaults = {
            s: (
                m.geom_size[self._geom[f"{s}_foot"]].copy(),
                m.geom_pos[self._geom[f"{s}_foot"]].copy(),
                m.geom_solref[self._geom[f"{s}_foot"]].copy(),
            )
            for s in FEET
        }
        self.body_id = int(m.body("body").id)  # the pendulum body (what pushes act on)
        self._bodies = [(i, m.body(i).name) for i in range(1, m.nbody)]  # what frames() reports
        self._mocap = {s: int(m.body_mocapid[m.body(f"{s}_support").id]) for s in FEET}
        self._i_tau = [adr[f"{s}_ankle_torque"] for s in FEET]
        self._idx = np.array((self._i_zx, self._i_zz, self._i_wy, self._i_comz, *self._i_tau))  # for stand
        jnt = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{s}_ankle") for s in FEET]
        self._ankle_dof = [int(m.jnt_dofadr[j]) for j in jnt]
        self._ankle_qpos = [int(m.jnt_qposadr[j]) for j in jnt]

        self._home_qpos, self._home_ctrl = self._settle()
        self._com_home = None
        self.events: list[Event] = []
        self.fall_reason: str | None = None  # of the last fall: tilt | body too low | non-finite state
        self.scenario: Scenario | None = None
        self._ramp: tuple[int, int, int, float] | None = None  # mocap body, first step, steps, m
        self._push_until = -1
        self._scheduled_force = 0.0  # N, the last force of a run's push schedule applied
        self._steps = 0
        self._buf = np.zeros((CHUNK, self._ns + 3))
        self._last: np.ndarray | None = None  # the last step's record row
        self._state_run = [[0, 0] for _ in FEET]  # per foot: candidate state, steps held
        self._stable = [0, 0]
        self.set_controller(controller, case)
        self.set_offsets(offsets)
        self._reset_state()
        self._com_home = float(self.data.sensordata[self._i_comz])
        self._low_z = LOW_FRACTION * self._com_home
        self._cos_fall = math.cos(self.params.fall_angle)
        if scenario is not None:
            self.set_scenario(scenario)

    # -- set-up -------------------------------------------------------------------------
    def _settle(self) -> tuple[np.ndarray, np.ndarray]:
        """Quiet stance: let the contacts settle from the exact upright pose, then ask
        ``mj_inverse`` (MuJoCo's LQR tutorial) for the ankle torques that hold it."""
        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        for _ in range(int(round(0.3 / self.ts))):
            mj.mj_step(m, d)
        d.qvel[:] = 0
        d.qacc[:] = 0
        mj.mj_inverse(m, d)
        ctrl = np.array([d.qfrc_inverse[i] for i in self._ankle_dof])
        return d.qpos.copy(), ctrl

    def _reset_state(self, x0: ArrayLike | None = None) -> None:
        mj, m, d = self._mj, self.model, self.data
        t = self._steps * self.ts
        mocap = d.mocap_pos.copy()  # the scenario's supports stay where they are
        mj.mj_resetData(m, d)
        d.mocap_pos[:] = mocap
        d.qpos[:] = self._home_qpos
        if x0 is not None:
            th, thd = (float(v) for v in np.asarray(x0, float)[:2])
            # Tilt the body about the ankle axis, feet kept flat (ankle hinge about -y).
            d.qpos[3:7] = (math.cos(th / 2), 0.0, math.sin(th / 2), 0.0)
            # The body frame origin is the ankle axis, so this keeps the ankles in place;
            # the hinges (axis -y) turn back by θ so the soles stay flat and still.
            for iq, iv in zip(self._ankle_qpos, self._ankle_dof, strict=True):
                d.qpos[iq] = th
                d.qvel[iv] = thd
            d.qvel[4] = thd  # body angular velocity about its own y axis
        d.time = t
        mj.mj_forward(m, d)
        self._a = [0.0, 0.0]
        self._fallen_at = -1
        self._last = None
        self._state_run = [[0, 0] for _ in FEET]
        self._stable = [0, 0]

    # -- live controls --------------------------------------------------------------------
    def set_controller(self, controller: ArrayLike | None, case: str = "custom") -> None:
        """New gains: a 2 x 4 K (e.g. a ``Design``'s ``K``), named ``case``; the integrators
        carry over."""
        if controller is None:
            raise FootlabError("BipedSim needs a gain K (2 x 4), e.g. footlab.design('coupled').K")
        self.K = K = _gain(controller)
        self.case = str(case)
        self._k = [float(v) for v in K.ravel()]
        self._k_array = np.array(self._k)  # the compiled steps' copy

    def set_stepping(self, how: str) -> None:
        """How the steps call MuJoCo (``sim.mujoco_kernel``): ``compiled`` (a standing
        biped's steps without the GIL; the default where numba and libmujoco are found),
        ``ctypes`` (every step in Python, libmujoco through ctypes) or ``bindings`` (through
        ``mujoco.mj_step1/2``). The same records either way, bit for bit: this is for
        comparing them."""
        if how not in STEPPINGS:
            raise FootlabError(f"stepping must be one of {', '.join(STEPPINGS)}; got {how!r}")
        self._steps_c = c_steps(self.model, self.data, bindings=how == "bindings")
        self._stand = kernel() if how == "compiled" and self._time is not None else None
        if how == "compiled" and self._stand is None:
            raise FootlabError(
                "the compiled steps need numba, libmujoco and its mjData layout; one is missing here"
            )

    def set_offsets(self, offsets: ArrayLike) -> None:
        d = check_vector("offsets", offsets, 2, context="(left, right offset torque, N m)")
        self.offsets = (float(d[0]), float(d[1]))

    def set_torque_limit(self, limit: float | None) -> None:
        lim = 1e6 if limit is None else check_positive("torque_limit", limit, "N m")
        self.model.actuator_ctrlrange[:] = (-lim, lim)

    def set_noise(self, noise: Noise | None) -> None:
        if noise is not None:
            check_type("noise", noise, Noise, "footlab.sim.disturbances.Noise or None")
        self.noise = noise or Noise()

    def push(self, force: float, duration: float = 0.1, lateral: float = 0.0) -> None:
        """Start a horizontal push now: ``force`` N forward (and ``lateral`` N to the left)
        for ``duration`` s, at height l = I / (m l) above the ankle axis, as the linear
        engine pushes. The point and moment are fixed at the push's start (the body turns
        by far less than a degree during a push it survives)."""
        Push(0.0, duration, force)  # validates force and duration
        self._apply_push(force, check_finite("push lateral", lateral))
        self._push_until = self._steps + max(1, int(round(duration / self.ts)))

    def _apply_push(self, force: float, lateral: float = 0.0) -> None:
        """Apply a horizontal force (N) at height l above the ankle axis from now on."""
        d, body, l = self.data, self.body_id, self.params.balance.length
        # The point: the body origin plus l along the body's z axis (column 2 of its rotation).
        # xfrc_applied acts at the CoM, so it carries the moment (point - CoM) x F. Python
        # floats: a run's schedule calls this wherever the summed push force changes.
        R = d.xmat[body].tolist()
        x, y, z = d.xpos[body].tolist()
        cx, cy, cz = d.xipos[body].tolist()
        rx, ry, rz = x + R[2] * l - cx, y + R[5] * l - cy, z + R[8] * l - cz
        fx, fy = float(force), float(lateral)
        d.xfrc_applied[body] = (fx, fy, 0.0, -rz * fy, rz * fx, rx * fy - ry * fx)

    def set_scenario(self, scenario: Scenario | None) -> None:
        """Switch the support change now (None: back to two flat feet on the floor)."""
        if scenario is not None:
            check_type("scenario", scenario, Scenario, "footlab.sim.disturbances.Scenario or None")
        m = self.model
        for s in FEET:
            g = self._geom[f"{s}_foot"]
            size, pos, solref = self._foot_defaults[s]
            m.geom_size[g], m.geom_pos[g], m.geom_solref[g] = size, pos, solref
            m.geom_contype[g] = m.geom_conaffinity[g] = 1
            self.data.mocap_pos[self._mocap[s], 2] = SUPPORT_PARK
        self._ramp = None
        self.scenario = scenario
        if scenario is None:
            return
        g = self._geom[f"{scenario.foot}_foot"]
        size, pos, _ = self._foot_defaults[scenario.foot]
        if scenario.kind == "short_foot":
            keep = 2 * size[0] - scenario.heel_cut - scenario.toe_cut
            if keep <= 0.005:
                raise FootlabError(
                    f"short_foot leaves {keep * 100:.1f} cm of a {2 * size[0] * 100:.0f} cm sole; keep at least 0.5 cm"
                )
            m.geom_size[g, 0] = keep / 2
            m.geom_pos[g, 0] = pos[0] + (scenario.heel_cut - scenario.toe_cut) / 2
        elif scenario.kind == "compliant_pad":
            m.geom_solref[g] = (scenario.pad_timeconst, scenario.pad_dampratio)
        elif scenario.kind == "removed_support":
            m.geom_contype[g] = m.geom_conaffinity[g] = 0
        elif scenario.kind == "raised_support":
            n = max(1, int(round(scenario.ramp / self.ts)))
            self._ramp = (self._mocap[scenario.foot], self._steps, n, scenario.height)

    def reset(self, x0: ArrayLike | None = None) -> None:
        """Back to quiet stance (optionally tilted: x0 = [θ0, θ̇0]), integrators zero. The
        clock, gains, offsets and scenario carry on; a ``reset`` event is logged."""
        if x0 is not None:
            x0 = check_vector("x0", x0, 2, context="([θ0 rad, θ̇0 rad/s])")
        self._reset_state(x0)
        self._clear_push()
        self.events.append({"t": float(self._steps * self.ts), "kind": "reset", "foot": None})

    def _clear_push(self) -> None:
        self.data.xfrc_applied[:] = 0
        self._push_until = -1

    # -- stepping ---------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self._steps * self.ts

    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps of ts. Falls are events (and resets, if ``auto_reset``)."""
        n = int(n)
        while n > 0:
            k = min(n, CHUNK)
            self._advance(self._buf[:k])
            n -= k

    def _advance(self, rec: np.ndarray, force: list[float] | None = None) -> None:
        """Run len(rec) control steps, writing each step's sensordata, integrators and a
        fallen flag into ``rec``; then derive contact events from it. ``force``: the push
        force (N) on each of these steps, applied where it changes (``run``'s schedule)."""
        d = self.data
        step1, step2 = self._steps_c
        sd, ctrl = d.sensordata, d.ctrl
        item = sd.item  # Python floats: arithmetic on numpy scalars costs several times more
        ns = self._ns
        izx, izz, iwy, icom = self._i_zx, self._i_zz, self._i_wy, self._i_comz
        itL, itR = self._i_tau
        k00, k01, k02, k03, k10, k11, k12, k13 = self._k
        dL, dR = self.offsets
        aL, aR = self._a
        ts = self.ts
        cos_fall, low_z = self._cos_fall, self._low_z
        base = self._steps
        n = rec.shape[0]
        nz = self.noise
        noise = None
        if nz.active:
            noise = self._rng.standard_normal((n, 4)) * (nz.theta, nz.theta_dot, nz.torque, nz.torque)
        fallen_at = self._fallen_at
        reset_steps = max(1, int(round(self.reset_delay / ts)))
        push_until, ramping = self._push_until, self._ramp is not None
        atan2 = math.atan2
        extra: list[tuple[float, float, float]] = []  # (aL, aR, fallen) per step, into rec below
        keep = extra.append
        f_now = self._scheduled_force
        i0 = 0  # the steps before i0 ran compiled
        if self._stand is not None and fallen_at < 0 and noise is None and force is None and not ramping:
            end = push_until - base if base <= push_until < base + n else n
            if end > 0:
                i0, aL, aR, fell = self._stand(
                    self.model._address, d._address, sd, ctrl, self._time, rec, 0, end, base,
                    self._k_array, np.array((dL, dR)), np.array((aL, aR)), ts, cos_fall, low_z, self._idx,
                )  # fmt: skip
                if fell:
                    fallen_at = self._fell(base + i0 - 1, fell == BLOWN, aL + aR, reset_steps)
        for i in range(i0, n):
            s = base + i
            if s == push_until:
                self._clear_push()
            if force is not None and force[i] != f_now:
                f_now = force[i]
                self._apply_push(f_now)
            if ramping:
                ramping = self._ramp_support(s)
            step1()
            if fallen_at < 0:
                th = atan2(item(izx), item(izz))
                thd = item(iwy)
                if noise is not None:
                    th += noise[i, 0]
                    thd += noise[i, 1]
                uL = dL - (k00 * th + k01 * thd + k02 * aL + k03 * aR)
                uR = dR - (k10 * th + k11 * thd + k12 * aL + k13 * aR)
                if uL - uL == 0.0 and uR - uR == 0.0:  # finite: NaN never reaches MuJoCo
                    ctrl[0] = uL
                    ctrl[1] = uR
                else:
                    ctrl[0] = ctrl[1] = 0.0
                    aL = math.nan
            step2()
            rec[i, :ns] = sd
            if fallen_at < 0:
                keep((aL, aR, 0.0))
                tL, tR = item(itL), item(itR)
                if noise is not None:
                    tL += noise[i, 2]
                    tR += noise[i, 3]
                aL += ts * tL
                aR += ts * tR
                # MuJoCo resets mjData (time 0) when its state blows up; we keep time running.
                blown = d.time < s * ts
                if (
                    blown
                    or item(izz) < cos_fall
                    or item(icom) < low_z
                    or not (aL - aL == 0.0 and aR - aR == 0.0)
                ):
                    fallen_at = self._fell(s, blown, aL + aR, reset_steps)
            else:
                keep((aL, aR, 1.0))
                if self.auto_reset and s - fallen_at >= reset_steps:
                    self._steps = s + 1
                    self.reset()
                    aL = aR = 0.0
                    fallen_at = -1
                    push_until = -1
        if i0 < n:
            rec[i0:, ns:] = extra
        self._scheduled_force = f_now
        self._a = [aL, aR]
        self._fallen_at = fallen_at
        self._steps = base + n
        self._last = rec[n - 1].copy()
        self._contact_events(rec, base)
        if len(self.events) > MAX_EVENTS:
            del self.events[:-MAX_EVENTS]

    def _fell(self, s: int, blown: bool, a_sum: float, reset_steps: int) -> int:
        """The biped fell on step s: motors limp, the reason, the event; returns the step
        the fall counts from (earlier when the state blew up: reset at once)."""
        ctrl, sd = self.data.ctrl, self.data.sensordata
        ctrl[0] = ctrl[1] = 0.0  # fallen: the motors go limp
        self.fall_reason = (
            "non-finite state"
            if blown or not math.isfinite(a_sum)
            else ("tilt" if sd[self._i_zz] < self._cos_fall else "body too low")
        )
        self.events.append({"t": float((s + 1) * self.ts), "kind": "fall", "foot": None})
        return s - reset_steps if blown else s  # the state is gone already: reset now

    def _ramp_support(self, s: int) -> bool:
        """Move a rising support to its height at step s; False once it is there."""
        if self._ramp is None:
            return False
        k, start, n, height = self._ramp
        frac = min(1.0, (s - start) / n)
        self.data.mocap_pos[k, 2] = height * frac - SUPPORT_DEPTH / 2
        if frac >= 1.0:
            self._ramp = None
        return self._ramp is not None

    # -- sensing ------------------------------------------------------------------------------
    def decode(self, rec: np.ndarray) -> dict[str, np.ndarray]:
        """Per-step quantities from sensordata rows [T, ns+3] (vectorised)."""
        ns = self._ns
        out = {
            "theta": np.arctan2(rec[:, self._i_zx], rec[:, self._i_zz]),
            "theta_dot": rec[:, self._i_wy],
            "com_height": rec[:, self._i_comz],
            "integrators": rec[:, ns : ns + 2],
            "tau": rec[:, self._i_tau],  # applied (actuator force = paper sign, gear 1)
            "fallen": rec[:, ns + 2] > 0.5,
        }
        founds, grfs, cops, copws, loads = [], [], [], [], []
        for c, a in zip(self._i_contact, self._i_ankle, strict=True):
            n = rec[:, c]
            f = -rec[:, c + 1 : c + 4]  # the sensor gives the foot's force on the floor
            p = rec[:, c + 7 : c + 10]
            founds.append(n)
            grfs.append(f)
            loads.append(np.where(n > 0, f[:, 2], 0.0))
            copws.append(p)
            cops.append(np.where(n > 0, p[:, 0] - rec[:, a], np.nan))
        found, cop, load = np.stack(founds, 1), np.stack(cops, 1), np.stack(loads, 1)
        out.update(
            found=found,
            grf=np.stack(grfs, 1),
            load=load,
            cop=cop,
            cop_world=np.stack(copws, 1),
            state=contact_code(found, cop, self.params.foot_length),
            cop_joint=joint_cop(cop, load),
        )
        return out

    def _c_found_min(self, rec: np.ndarray) -> float:
        """The fewest contact points either sole had over ``rec``'s steps."""
        return float(min(rec[:, c].min() for c in self._i_contact))

    def _contact_states(self, rec: np.ndarray) -> np.ndarray:
        """``decode(rec)["state"]`` alone, [T, 2] codes of CONTACT_STATES: the same rule,
        computed from the contact counts and CoP x only (the events of every chunk of steps
        need it, and none of the rest of a decode)."""
        found = rec[:, self._c_found]
        cop = rec[:, self._c_copx] - rec[:, self._c_ankle]  # where found == 0 the state is air anyway
        return contact_code(found, cop, self.params.foot_length)

    def _contact_events(self, rec: np.ndarray, base: int) -> None:
        n = len(rec)
        if self._c_found_min(rec) >= 3:  # both soles on 3+ corners all along: flat (the usual tick)
            st = None
        else:
            st = self._contact_states(rec)
        if st is None or (n > 1 and not (st[1:] != st[:-1]).any()):  # one state per foot all along
            s0 = [0, 0] if st is None else st[0].tolist()
            fallen = None
            for j, name in enumerate(FEET):
                v = s0[j]
                cand, held = self._state_run[j]
                held = held + n if v == cand else n
                cand = v
                if held >= DWELL_STEPS and cand != self._stable[j]:
                    self._stable[j] = cand
                    first = base + n - held
                    k = min(max(first - base, 0), n - 1)
                    if fallen is None:
                        fallen = rec[:, self._ns + 2] > 0.5
                    if cand in _ENTER_EVENT and not fallen[k]:
                        self.events.append(
                            {"t": float(first * self.ts), "kind": _ENTER_EVENT[cand], "foot": name}
                        )
                self._state_run[j] = [cand, held]
            if self.events:
                self.events.sort(key=lambda e: e["t"])
            return
        fallen = rec[:, self._ns + 2] > 0.5
        for j, name in enumerate(FEET):
            cand, held = self._state_run[j]
            col = st[:, j]
            change = np.flatnonzero(np.diff(col)) + 1
            starts = np.r_[0, change]
            ends = np.r_[change, len(col)]
            for s0, s1 in zip(starts, ends, strict=True):
                v = int(col[s0])
                if v == cand:
                    held += s1 - s0
                else:
                    cand, held = v, s1 - s0
                if held >= DWELL_STEPS and cand != self._stable[j]:
                    self._stable[j] = cand
                    first = base + s1 - held  # the step where this state began
                    k = min(max(first - base, 0), len(col) - 1)
                    if cand in _ENTER_EVENT and not fallen[k]:
                        self.events.append(
                            {"t": float(first * self.ts), "kind": _ENTER_EVENT[cand], "foot": name}
                        )
            self._state_run[j] = [cand, held]
        self.events.sort(key=lambda e: e["t"])

    def frames(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World pose (position m, quaternion wxyz) of each body, for a viewer: ``body``,
        ``left_foot``, ``right_foot``, ``left_support``, ``right_support``. Copies."""
        d = self.data
        return {name: (d.xpos[i].copy(), d.xquat[i].copy()) for i, name in self._bodies}

    def state(self) -> dict[str, float]:
        """The controller's state x = [θ, θ̇, a_left, a_right] now (noise-free)."""
        sd = self.data.sensordata
        return {
            "theta": math.atan2(sd[self._i_zx], sd[self._i_zz]),
            "theta_dot": float(sd[self._i_wy]),
            "a_left": self._a[0],
            "a_right": self._a[1],
        }

    def sensors(self) -> Sensors:
        """The readings of the last step (before any step: of quiet stance)."""
        if self._last is None:
            row = np.r_[self.data.sensordata, self._a, 0.0]
        else:
            row = self._last
        # One row: decode()'s quantities on Python floats (numpy on 1-row arrays costs more);
        # the contact rule and the joint CoP are the same functions decode() calls.
        r = row.tolist()
        foot_length = self.params.foot_length
        feet, loads, cops = {}, [], []
        for name, c, a in zip(FEET, self._i_contact, self._i_ankle, strict=True):
            n = r[c]
            grf = (-r[c + 1], -r[c + 2], -r[c + 3])  # the sensor gives the foot's force on the floor
            load = grf[2] if n > 0 else 0.0
            cop = r[c + 7] - r[a] if n > 0 else math.nan
            feet[name] = FootSensors(
                contact=CONTACT_STATES[contact_code(n, cop, foot_length)],
                contacts=int(n),
                grf=grf,
                load=load,
                cop=cop,
                cop_world=(r[c + 7], r[c + 8], r[c + 9]),
            )
            loads.append(load)
            cops.append(cop)
        joint = joint_cop(tuple(cops), tuple(loads))
        tau = tuple(float(v) for v in self.data.actuator_force[:2])
        return Sensors(
            t=self.t,
            theta=float(np.arctan2(r[self._i_zx], r[self._i_zz])),
            theta_dot=r[self._i_wy],
            tau=tau,  # type: ignore[arg-type]  # a tuple of the two motors' forces
            integrators=(self._a[0], self._a[1]),
            feet=feet,
            cop_joint=joint,
            com_height=r[self._i_comz],
            fallen=self._fallen_at >= 0,
        )


def run(
    controller: ArrayLike,
    params: BipedParams | BalanceParams | None = None,
    offsets: ArrayLike | None = None,
    x0: ArrayLike | None = None,
    duration: float = 10.0,
    pushes: Sequence[Push] = (),
    scenarios: Sequence[Scenario] = (),
    noise: Noise | None = None,
    seed: int = 0,
    auto_reset: bool = True,
    torque_limit: float | None = None,
) -> Run:
    """Simulate the gain ``controller`` (K, 2 x 4) for ``duration`` s on the biped; a ``sim.metrics.Run``.

    Arguments as ``sim.linear_sim.simulate`` plus ``scenarios`` (each switched on at its
    ``t``; a later one replaces an earlier one), ``noise`` (drawn from ``seed``),
    ``auto_reset`` and ``torque_limit`` (N m per ankle; default that of ``params``). Pushes
    add up where they overlap, as on the linear engine. The Run's ``tau`` is the applied
    ankle torque, ``cop``/``load`` the measured per-foot CoP and vertical load, ``events``
    the contact and fall events, and ``extra_series`` holds ``contact_left``/``contact_right``
    (flat | heel | toe | air per sample).

    ``params`` may be a ``BalanceParams`` (the biped's other fields at their defaults), as
    the linear engine takes; default Table I. ``x0`` is [θ0, θ̇0] or the full
    [θ0, θ̇0, a_left0, a_right0].
    """
    if isinstance(params, BalanceParams):
        params = BipedParams(balance=params)
    params = params or BipedParams()
    duration = check_positive("duration", duration, "s")
    steps = int(round(duration / params.balance.ts))
    if steps < 1:
        raise FootlabError(f"duration {duration} s is shorter than one time step ({params.balance.ts} s)")
    if steps > MAX_STEPS:
        raise FootlabError(f"duration / ts = {steps} steps exceeds the limit of {MAX_STEPS}")
    pushes = check_pushes(pushes)
    for sc in scenarios:
        check_type("each scenario", sc, Scenario, "footlab.sim.disturbances.Scenario")
    sim = BipedSim(
        params,
        controller,
        DEFAULT_OFFSETS if offsets is None else offsets,
        noise=noise,
        seed=seed,
        auto_reset=auto_reset,
    )
    if torque_limit is not None:
        sim.set_torque_limit(torque_limit)
    if x0 is not None:
        x0 = np.asarray(x0, float)
        x0 = check_vector("x0", x0, x0.size if x0.size in (2, 4) else 2, context="([θ0, θ̇0] or 4 states)")
        sim._reset_state(x0[:2])
        if x0.size == 4:
            sim._a = [float(x0[2]), float(x0[3])]
    ts = sim.ts
    T = steps + 1
    # The summed push force per step, as the linear engine applies it (set where it changes).
    force = push_forces(pushes, ts, T).tolist()
    actions: dict[int, list[Scenario]] = {}
    for sc in scenarios:
        actions.setdefault(int(round(sc.t / ts)), []).append(sc)
    cuts = sorted({0, T, *(k for k in actions if 0 <= k < T)})
    rec = np.empty((T, sim._ns + 3))
    for s0, s1 in zip(cuts[:-1], cuts[1:], strict=True):
        for sc in actions.get(s0, []):
            sim.set_scenario(replace(sc))
        for c0 in range(s0, s1, CHUNK):
            c1 = min(s1, c0 + CHUNK)
            sim._advance(rec[c0:c1], force[c0:c1])
    dec = sim.decode(rec)
    cont = {
        f"contact_{name}": [CONTACT_STATES[int(v)] for v in dec["state"][:, j]] for j, name in enumerate(FEET)
    }
    return Run(
        t=np.arange(T) * ts,
        theta=dec["theta"],
        theta_dot=dec["theta_dot"],
        tau=dec["tau"],
        cop=dec["cop"],
        cop_joint=dec["cop_joint"],
        load=dec["load"],
        integrators=dec["integrators"],
        foot_length=params.foot_length,
        events=list(sim.events),
        extra_series=cont,
    )
