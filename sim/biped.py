"""The MuJoCo biped: the paper's pendulum as a rigid body standing on two real feet.

The model is generated from ``BipedParams`` as an MJCF string (no file I/O). Layout:

- ``body``: one free rigid body above the ankles (legs, pelvis, torso, arms and head as
  visual geoms). Its frame origin is the midpoint of the ankle axis, so rotating the free
  joint about its own y axis is rotating about the ankle axis, the paper's θ. The free
  joint sits on the body, not on a foot: the feet hang from it on hinges and touch the
  floor only through contacts, so either foot can rock on heel or toe, or lift.
- ``left_foot``/``right_foot``: one body per foot on a sagittal hinge; both hinges lie on
  the one ankle axis (world y), as the paper's model needs. The ankle is at mid-foot
  (the convention of ``sim.metrics``: heel and toe edges at ∓foot_length / 2) and
  ``ankle_height`` above the sole. One collision box per foot (named geom and site
  ``left_foot``/``right_foot``, menagerie style) and one torque motor per ankle.
- Each ankle has a ±0.4 rad range and 0.02 kg m^2 armature (an actuator's reflected
  inertia). Without it the 0.5 kg foot is so light that MuJoCo's soft joint limit cannot
  hold it against a diverging motor (case 3) and the foot spins through; with the feet
  flat the two armatures add 0.04 kg m^2 to I (0.08%).
- The hinge axis is -y and the motor gear +1, so a positive motor force is a torque on
  the body about +y, i.e. the paper's τ > 0 pushing the body forward (θ > 0 is a forward
  lean, rotation about +y). ``tests/test_mujoco.py`` checks this sign on the model.
- Scene (menagerie style, apart from the robot): a floor plane with friction, a light,
  and one support box per foot (a mocap body), parked below the floor until a
  support-change scenario raises it.

Mass distribution. The paper gives only m·l and I about the ankle axis; a point mass
(BalanceParams' reading) is not a body. We use human segment proportions (legs, pelvis,
torso, arms, head; fractions of mass and of height in ``SEGMENTS``) scaled by a height H
and a mass M. With a = Σ f_i z_i and b = Σ f_i (z_i² + k_i²) of the unit template
(k_i the segment's own radius of gyration about y), m·l = M H a and I = M H² b, so
H = (I / m l)(a / b) and M = m l / (H a). On Table I that is a body 2.33 m tall (ankle
axis to crown) of 27.4 kg, CoM 1.25 m above the ankles: I / (m l) = 1.528 m is the
pendulum length of a tall body. Feet (0.5 kg each) are not part of the pendulum. If
``BalanceParams.mass`` is given, M is that mass, H comes from m·l = M H a, and the
torso's pitch inertia absorbs the difference I - M H² b (it must stay > 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from footlab.sim.checks import FootlabError, check_positive
from footlab.sim.params import FALL_ANGLE, BalanceParams

if TYPE_CHECKING:
    import mujoco

# Unit template: (name, mass fraction, shape, centre z / H, size / H, lateral y / H).
# Shapes: capsule (half-length, radius), box (half x, half y, half z), sphere (radius).
# Fractions (of a pair, for legs and arms) follow human segment tables: legs 32%,
# trunk 50%, arms 9%, head 9%.
SEGMENTS: tuple[tuple[str, float, str, float, tuple[float, ...], float | None], ...] = (
    ("leg", 0.32, "capsule", 0.235, (0.215, 0.028), None),  # y from stance width
    ("pelvis", 0.12, "box", 0.505, (0.045, 0.0, 0.035), None),  # half-width from stance (no pitch effect)
    ("torso", 0.38, "box", 0.69, (0.06, 0.10, 0.15), 0.0),
    ("arm", 0.09, "capsule", 0.64, (0.16, 0.02), 0.125),
    ("head", 0.09, "sphere", 0.925, (0.065,), 0.0),
)


def _own_inertia(shape: str, size: tuple[float, ...], mass: float) -> np.ndarray:
    """Principal inertia (xx, yy, zz) of a segment about its own centre, kg m^2."""
    if shape == "sphere":
        return np.full(3, 0.4 * mass * size[0] ** 2)
    if shape == "box":
        hx, hy, hz = size
        return mass / 3 * np.array([hy**2 + hz**2, hx**2 + hz**2, hx**2 + hy**2])
    half, r = size  # capsule along z, as a solid cylinder of length 2 * (half + r)
    L = 2 * (half + r)
    side = mass * (L**2 / 12 + r**2 / 4)
    return np.array([side, side, mass * r**2 / 2])


@dataclass(frozen=True)
class Segment:
    """One segment of the body above the ankles, in the body frame (origin at the ankle axis)."""

    name: str
    mass: float  # kg
    shape: str  # capsule | box | sphere
    pos: tuple[float, float, float]  # centre, m
    size: tuple[float, ...]  # MJCF size, m (capsule: radius, half-length)
    inertia: tuple[float, float, float]  # own principal inertia about the centre, kg m^2


@dataclass(frozen=True)
class BipedParams:
    """The biped's parameters: the paper's pendulum plus feet, stance and contact.

    Stance: 20 cm between ankle centres (about hip width; Fig. 5's side-by-side feet).
    Sideways nothing is actuated: the body is passively stable while its CoM stays over
    the 28 cm wide base (stance + foot width), i.e. up to ~6° of roll at the CoM height.
    """

    balance: BalanceParams = field(default_factory=BalanceParams)  # m·l, I, g, ts, foot length
    foot_width: float = 0.08  # m
    stance_width: float = 0.20  # m between the ankle centres; the lateral base of support
    ankle_height: float = 0.08  # m, ankle axis above the sole
    foot_mass: float = 0.5  # kg per foot (carried by the floor, not part of the pendulum)
    friction: float = 1.0  # sliding friction coefficient, foot on floor
    ankle_range: float = 0.4  # rad, ankle joint limit either way (a human's is about 20-30°)
    ankle_armature: float = 0.02  # kg m^2, reflected actuator inertia at each ankle
    torque_limit: float | None = None  # N m per ankle; None: unlimited
    fall_angle: float = FALL_ANGLE  # rad, total tilt of the body past which it has fallen
    contact_timeconst: float = 0.02  # s, MuJoCo solref time constant of the foot contacts

    def __post_init__(self) -> None:
        if not isinstance(self.balance, BalanceParams):
            raise FootlabError(f"balance must be a BalanceParams; got {type(self.balance).__name__}")
        for name, unit in (
            ("foot_width", "m"),
            ("stance_width", "m"),
            ("ankle_height", "m"),
            ("foot_mass", "kg"),
            ("friction", ""),
            ("fall_angle", "rad"),
            ("ankle_range", "rad"),
            ("ankle_armature", "kg m^2"),
            ("contact_timeconst", "s"),
        ):
            check_positive(name, getattr(self, name), unit)
        if self.torque_limit is not None:
            check_positive("torque_limit", self.torque_limit, "N m")
        if self.stance_width <= self.foot_width:
            raise FootlabError(
                f"stance_width ({self.stance_width} m) must exceed foot_width ({self.foot_width} m) "
                "or the feet overlap"
            )
        if self.fall_angle >= math.pi / 2:
            raise FootlabError(f"fall_angle must be < pi/2 rad; got {self.fall_angle}")
        if self.contact_timeconst < 2 * self.balance.ts:
            raise FootlabError(
                f"contact_timeconst ({self.contact_timeconst} s) must be >= 2 ts "
                f"({2 * self.balance.ts} s) for a stable soft contact"
            )
        self.segments  # noqa: B018 -- raises FootlabError if no mass distribution fits

    # -- mass distribution -------------------------------------------------------------
    @property
    def segments(self) -> tuple[Segment, ...]:
        return _segments(self)

    @property
    def height(self) -> float:
        """Top of the head above the ankle axis, m."""
        return _scale(self)[0]

    @property
    def body_mass(self) -> float:
        """Mass above the ankles (the pendulum), kg."""
        return _scale(self)[1]

    @property
    def com_height(self) -> float:
        """Centre of mass of the body above the ankle axis, m (= m l / body_mass)."""
        return self.balance.ml / self.body_mass

    @property
    def total_mass(self) -> float:
        """Everything the floor carries: body and both feet, kg."""
        return self.body_mass + 2 * self.foot_mass

    def linear_params(self) -> BalanceParams:
        """The linear model of this robot: same m·l, I, g, ts, foot length, and the mass the
        floor carries, so the linear CoPs (-τ / load) are comparable with the measured ones."""
        b = self.balance
        return BalanceParams(b.ml, b.inertia, b.g, b.ts, self.total_mass, b.foot_length)

    @property
    def foot_length(self) -> float:
        return self.balance.foot_length


def _template() -> tuple[float, float]:
    """a = Σ f z and b = Σ f (z² + k_yy²) of the unit-height template."""
    a = b = 0.0
    for _, f, shape, z, size, _ in SEGMENTS:
        a += f * z
        b += f * z**2 + _own_inertia(shape, size, f)[1]
    return a, b


def _scale(p: BipedParams) -> tuple[float, float, float]:
    """(H, M, extra torso pitch inertia) of the template that matches m·l and I."""
    ml, inertia = p.balance.ml, p.balance.inertia
    a, b = _template()
    if p.balance.mass is None:
        H = inertia / ml * a / b
        return H, ml / (H * a), 0.0
    M = p.balance.mass
    H = ml / (M * a)
    return H, M, inertia - M * H**2 * b


def _segments(p: BipedParams) -> tuple[Segment, ...]:
    H, M, extra = _scale(p)
    half_stance = p.stance_width / 2
    out = []
    for name, f, shape, z, size, y in SEGMENTS:
        if name == "pelvis":
            size = (size[0], half_stance / H + 0.04, size[2])
        sz = tuple(s * H for s in size)
        m = f * M
        inert = _own_inertia(shape, sz, m)
        mjsize = (sz[1], sz[0]) if shape == "capsule" else sz  # MJCF capsule: radius, half-length
        ys = [half_stance] if name == "leg" else ([y * H] if y else [0.0])
        if name in ("leg", "arm"):  # a pair: half the fraction each side
            m /= 2
            inert = inert / 2
            for s in (1, -1):
                out.append(
                    Segment(
                        f"{name}_{'left' if s > 0 else 'right'}",
                        m,
                        shape,
                        (0.0, s * ys[0], z * H),
                        mjsize,
                        tuple(inert),
                    )
                )
            continue
        if name == "torso":
            if inert[1] + extra <= 0:
                # The torso's own pitch inertia scales as (m l)^2 / M, like M H^2 b: the
                # smallest mass is where they cancel the deficit I - M H^2 b.
                a, b = _template()
                c = inert[1] / (M * H**2)
                m_min = (b - c) * p.balance.ml**2 / (a**2 * p.balance.inertia)
                raise FootlabError(
                    f"no body of human proportions has m l = {p.balance.ml} kg m, I = "
                    f"{p.balance.inertia} kg m^2 and mass {M} kg: the torso would need a pitch "
                    f"inertia of {inert[1] + extra:.3g} kg m^2; the mass must exceed {m_min:.4g} kg "
                    "(or leave it None)"
                )
            inert = inert + np.array([extra, extra, 0.0])
        out.append(Segment(name, m, shape, (0.0, 0.0, z * H), mjsize, tuple(inert)))
    return tuple(out)


def body_inertial(p: BipedParams) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass kg, CoM in the body frame m, principal inertia about the CoM kg m^2)."""
    segs = p.segments
    m = np.array([s.mass for s in segs])
    r = np.array([s.pos for s in segs])
    M = m.sum()
    c = (m[:, None] * r).sum(0) / M
    d = r - c
    own = np.array([s.inertia for s in segs]).sum(0)
    # Parallel axis per principal axis; the layout is mirror-symmetric in x and y, so the
    # products of inertia vanish and these are the principal moments.
    par = np.array(
        [
            (m * (d[:, 1] ** 2 + d[:, 2] ** 2)).sum(),
            (m * (d[:, 0] ** 2 + d[:, 2] ** 2)).sum(),
            (m * (d[:, 0] ** 2 + d[:, 1] ** 2)).sum(),
        ]
    )
    return float(M), c, own + par


FEET = ("left", "right")
SUPPORT_DEPTH = 0.05  # m, thickness of a support box
SUPPORT_PARK = -1.0  # m, centre height of an unused support box (out of reach, below the floor)


def mjcf(p: BipedParams) -> str:
    """The MJCF of robot and scene for ``p``."""
    b = p.balance
    L, W, h = p.foot_length, p.foot_width, p.ankle_height
    M, com, inertia = body_inertial(p)
    lim = p.torque_limit if p.torque_limit is not None else 1e6
    rgba = {
        "leg": "0.35 0.4 0.5 1",
        "arm": "0.35 0.4 0.5 1",
        "pelvis": "0.25 0.28 0.35 1",
        "torso": "0.75 0.45 0.2 1",
        "head": "0.85 0.75 0.65 1",
    }
    vis = []
    for s in p.segments:
        size = " ".join(f"{v:.6g}" for v in s.size)
        pos = " ".join(f"{v:.6g}" for v in s.pos)
        vis.append(
            f'<geom name="{s.name}" class="visual" type="{s.shape}" size="{size}" pos="{pos}" rgba="{rgba[s.name.split("_")[0]]}"/>'
        )
    H = p.height
    feet = []
    for side, y in zip(FEET, (p.stance_width / 2, -p.stance_width / 2), strict=True):
        fi = (
            p.foot_mass
            / 3
            * np.array(
                [(W / 2) ** 2 + (h / 2) ** 2, (L / 2) ** 2 + (h / 2) ** 2, (L / 2) ** 2 + (W / 2) ** 2]
            )
        )
        feet.append(f"""
      <body name="{side}_foot" pos="0 {y:.6g} 0">
        <joint name="{side}_ankle" type="hinge" axis="0 -1 0" range="{-p.ankle_range:.6g} {p.ankle_range:.6g}"
               armature="{p.ankle_armature:.6g}" solimplimit="0.95 0.99 0.001"/>
        <inertial pos="0 0 {-h / 2:.6g}" mass="{p.foot_mass:.6g}" diaginertia="{fi[0]:.6g} {fi[1]:.6g} {fi[2]:.6g}"/>
        <geom name="{side}_foot" class="collision" type="box" size="{L / 2:.6g} {W / 2:.6g} {h / 2:.6g}" pos="0 0 {-h / 2:.6g}"/>
        <geom name="{side}_foot_visual" class="visual" type="box" size="{L / 2:.6g} {W / 2:.6g} {h / 2:.6g}" pos="0 0 {-h / 2:.6g}" rgba="0.2 0.2 0.25 1"/>
        <site name="{side}_foot" pos="0 0 {-h:.6g}" size="0.005"/>
        <site name="{side}_ankle" pos="0 0 0" size="0.005"/>
      </body>""")
    # Support boxes ride on mocap bodies (moved through mjData.mocap_pos: static world geoms
    # keep their compile-time bounding volumes). Parked at SUPPORT_PARK below the floor.
    supports = "".join(
        f'<body name="{side}_support" mocap="true" pos="0 {y:.6g} {SUPPORT_PARK:.6g}">'
        f'<geom name="{side}_support" class="support" type="box" size="{L:.6g} {W:.6g} {SUPPORT_DEPTH / 2:.6g}"/></body>'
        for side, y in zip(FEET, (p.stance_width / 2, -p.stance_width / 2), strict=True)
    )
    sensors = "".join(
        f'<contact name="{side}_contact" geom1="{side}_foot" num="1" data="found force torque pos" reduce="netforce"/>'
        f'<framepos name="{side}_ankle_pos" objtype="site" objname="{side}_ankle"/>'
        f'<actuatorfrc name="{side}_ankle_torque" actuator="{side}_ankle"/>'
        for side in FEET
    )
    return f"""<mujoco model="footlab_biped">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{b.ts:.9g}" gravity="0 0 {-b.g:.9g}"/>
  <visual><global offwidth="1280" offheight="720"/></visual>
  <default>
    <default class="visual"><geom contype="0" conaffinity="0" group="2" density="0"/></default>
    <default class="collision">
      <geom contype="1" conaffinity="1" group="3" condim="3" priority="1" friction="{p.friction:.6g} 0.005 0.0001"
            solref="{p.contact_timeconst:.6g} 1" rgba="0.5 0.2 0.2 0.3"/>
    </default>
    <default class="body_collision"><geom contype="1" conaffinity="0" group="3" density="0" rgba="0.5 0.2 0.2 0.3"/></default>
    <default class="support"><geom contype="1" conaffinity="1" group="1" priority="1" rgba="0.55 0.5 0.4 1"/></default>
  </default>
  <worldbody>
    <light name="sun" pos="0 -2 4" dir="0 0.4 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" friction="{p.friction:.6g} 0.005 0.0001" rgba="0.8 0.8 0.8 1"/>
    {supports}
    <body name="body" pos="0 0 {h:.6g}">
      <freejoint name="root"/>
      <inertial pos="{com[0]:.9g} {com[1]:.9g} {com[2]:.9g}" mass="{M:.9g}" diaginertia="{inertia[0]:.9g} {inertia[1]:.9g} {inertia[2]:.9g}"/>
      {"".join(vis)}
      <geom name="body_collision" class="body_collision" type="capsule" fromto="0 0 {0.3 * H:.6g} 0 0 {0.95 * H:.6g}" size="{0.07 * H:.6g}"/>
      {"".join(feet)}
    </body>
  </worldbody>
  <actuator>
    <motor name="left_ankle" joint="left_ankle" gear="1" ctrlrange="{-lim:.9g} {lim:.9g}"/>
    <motor name="right_ankle" joint="right_ankle" gear="1" ctrlrange="{-lim:.9g} {lim:.9g}"/>
  </actuator>
  <sensor>
    <framezaxis name="body_zaxis" objtype="xbody" objname="body"/>
    <frameangvel name="body_angvel" objtype="xbody" objname="body"/>
    <framepos name="body_com" objtype="body" objname="body"/>
    {sensors}
  </sensor>
</mujoco>"""


def build(p: BipedParams | None = None) -> mujoco.MjModel:
    """Compile the model of ``p`` (default parameters): a ``mujoco.MjModel``."""
    import mujoco

    from footlab.sim import mujoco_log

    mujoco_log.install()  # MuJoCo's warnings to footlab's log, not to ./MUJOCO_LOG.TXT
    p = p or BipedParams()
    try:
        return mujoco.MjModel.from_xml_string(mjcf(p))
    except ValueError as e:  # compiler errors: bad geometry from extreme parameters
        raise FootlabError(f"the biped model does not compile for these parameters: {e}") from None
