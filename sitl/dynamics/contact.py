"""Touchdown, ground reaction and the landing-gear magnets (pure logic, no integration).

Geometry: the vehicle's landing gear bottom is ``GEAR_HEIGHT_M`` below its reference point
(position z + GEAR_HEIGHT_M in NED) and spans +-``GEAR_HALF_EXTENT_M`` horizontally. The platform is
a box from the ground up to its roof (NED z = platform z), with the roof footprint (length along
its heading x width) centred on the roof centre.

The simulation loop calls ``update`` after each dynamics step near a surface (``sitl.simulation``: within
``CONTACT_CHECK_HEIGHT_M`` of the ground or the roof, or while in contact). While the result carries a
``forced_state`` (latched on the roof, resting on the ground), the loop replaces the integrated state
with it. ``reaction_force_ned_n`` is the support force, for a loop that integrates it in the next step
(``Environment.external_force_ned_n``); ``sitl.simulation`` instead gives the accelerometer the
support's specific force directly.

Outcomes:
* roof touch with the centre inside the footprint: ON_ROOF (magnets latch) unless violent (relative to
  the roof: vertical speed > 3 m/s or horizontal speed > 3 m/s, or tilt > 45 deg: CRASHED); only the
  velocity relative to the roof counts, however fast the platform drives; the quality is judged later
  from the event. Once latched the vehicle moves with the roof (the magnets hold it against the drag of
  the platform's air speed too: 4.5 N at 30 m/s with 0.005 N s^2/m^2), armed or not, until ``release``;
* gear entering the platform box other than through the roof: CRASHED ("platform_side");
* ground touch: ON_GROUND if gentle (descent <= 1 m/s, horizontal <= 0.5 m/s, tilt < 20 deg),
  else CRASHED; ON_GROUND lifts off (AIRBORNE) once rotor thrust exceeds the weight.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from companion.common.frames import Vec3, euler_to_quat, quat_rotate, quat_to_euler, wrap_pi
from sitl.dynamics.quadrotor import rotor_wrench
from sitl.platform import heading_rate_rad_s
from sitl.types import GRAVITY_M_S2, ContactEvent, PlatformState, QuadrotorParams, RigidBodyState

GEAR_HEIGHT_M = 0.08          # gear bottom below the reference point (radar then reads >= its 0.05 m min)
GEAR_HALF_EXTENT_M = 0.15     # horizontal half-extent of the landing gear
ROOF_MAX_VERTICAL_SPEED_M_S = 3.0
# the gear stops on the roof (magnets, friction) while the body carries on: it tips over the leading feet
# when 1/2 m v^2 (h/r)^2 > m g (r - h), h = 0.08 m the reference point above the gear bottom and
# r = hypot(h, 0.15 m): beyond v = 2.8 m/s
ROOF_MAX_HORIZONTAL_SPEED_M_S = 3.0
ROOF_MAX_TILT_RAD = math.radians(45.0)
GROUND_MAX_VERTICAL_SPEED_M_S = 1.0
GROUND_MAX_HORIZONTAL_SPEED_M_S = 0.5
GROUND_MAX_TILT_RAD = math.radians(20.0)
ROOF_ENTRY_TOLERANCE_M = 0.10  # first call only: gear this far below the roof still counts as on it
GROUND_TOLERANCE_M = 1e-6    # while resting, gear this close above the ground still touches it
RELEASE_CLEARANCE_M = 0.02     # after release() the roof is ignored until the gear is this high above it


class ContactStatus(enum.Enum):
    AIRBORNE = "airborne"
    ON_ROOF = "on_roof"        # latched by the magnets
    ON_GROUND = "on_ground"
    CRASHED = "crashed"


@dataclass(frozen=True, slots=True)
class ContactResult:
    """Outcome of one contact update.

    event: the event that started the current contact status (None while airborne).
    forced_state: the state the simulation must impose (ON_ROOF, ON_GROUND), else None.
    reaction_force_ned_n: support force (N, NED) to apply in the next dynamics step.
    """

    status: ContactStatus
    event: ContactEvent | None = None
    forced_state: RigidBodyState | None = None
    reaction_force_ned_n: Vec3 = (0.0, 0.0, 0.0)
    new_event: bool = False


_AIRBORNE_RESULT = ContactResult(ContactStatus.AIRBORNE)   # immutable: one for every airborne update


def tilt_rad(q: tuple[float, float, float, float]) -> float:
    """Angle between body z and world z (rad)."""
    _, x, y, _ = q
    c = 1.0 - 2.0 * (x * x + y * y)
    return math.acos(max(-1.0, min(1.0, c)))


@dataclass(slots=True)
class _Latch:
    offset_along_m: float     # reference point relative to roof centre, platform axes
    offset_across_m: float
    yaw_offset_rad: float     # vehicle yaw - platform heading at touch


@dataclass  # not slotted: keeps ``ContactModel.gear_height_m`` readable as a class-level default
class ContactModel:
    """Stateful contact logic for one vehicle and one platform.

    params: vehicle (mass and rotor coefficients, for lift-off and the reaction force).
    roof_size_m: (length along heading, width) of the roof footprint, m.
    """

    params: QuadrotorParams
    roof_size_m: tuple[float, float]
    gear_height_m: float = GEAR_HEIGHT_M
    gear_half_extent_m: float = GEAR_HALF_EXTENT_M
    status: ContactStatus = field(default=ContactStatus.AIRBORNE, init=False)
    events: list[ContactEvent] = field(default_factory=list, init=False)
    _event: ContactEvent | None = field(default=None, init=False)
    _latch: _Latch | None = field(default=None, init=False)
    _prev_gear_above_roof_m: float | None = field(default=None, init=False)
    _released: bool = field(default=False, init=False)

    # ------------------------------------------------------------------------------------------
    def release(self) -> None:
        """Open the magnets: the vehicle is free again (the roof is ignored until it climbs clear)."""
        if self.status is ContactStatus.ON_ROOF:
            self.status = ContactStatus.AIRBORNE
            self._latch = None
            self._event = None
            self._released = True

    @property
    def first_roof_event(self) -> ContactEvent | None:
        return next((e for e in self.events if e.kind == "roof"), None)

    # ------------------------------------------------------------------------------------------
    def _make_event(self, t_s: float, kind: str, state: RigidBodyState, platform: PlatformState,
                    along: float, across: float, crashed: bool) -> ContactEvent:
        p, v, pp, pv = state.position_ned_m, state.velocity_ned_m_s, platform.position_ned_m, \
            platform.velocity_ned_m_s
        rel_v = (v[0] - pv[0], v[1] - pv[1], v[2] - pv[2])
        roll, pitch, yaw = quat_to_euler(state.attitude_q)
        half_l, half_w = 0.5 * self.roof_size_m[0], 0.5 * self.roof_size_m[1]
        ev = ContactEvent(
            time_s=t_s, kind=kind,
            relative_position_ned_m=(p[0] - pp[0], p[1] - pp[1], p[2] - pp[2]),
            relative_velocity_ned_m_s=rel_v,
            attitude_q=state.attitude_q,
            extra={
                "offset_along_m": along, "offset_across_m": across,
                "footprint_margin_m": min(half_l - abs(along), half_w - abs(across)),
                "vertical_speed_m_s": rel_v[2] if kind != "ground" else v[2],
                "horizontal_speed_m_s": math.hypot(rel_v[0], rel_v[1]) if kind != "ground"
                else math.hypot(v[0], v[1]),
                "tilt_deg": math.degrees(tilt_rad(state.attitude_q)),
                "roll_deg": math.degrees(roll), "pitch_deg": math.degrees(pitch),
                "relative_yaw_deg": math.degrees(wrap_pi(yaw - platform.heading_rad)),
                "crashed": 1.0 if crashed else 0.0,
            })
        self.events.append(ev)
        self._event = ev
        return ev

    def _crash(self, ev: ContactEvent) -> ContactResult:
        self.status = ContactStatus.CRASHED
        self._latch = None
        return ContactResult(ContactStatus.CRASHED, ev, None, (0.0, 0.0, 0.0), True)

    def _reaction(self, state: RigidBodyState, accel_ned_m_s2: Vec3) -> Vec3:
        """Support force making the body follow ``accel_ned_m_s2`` given gravity and rotor thrust."""
        m = self.params.mass_kg
        thrust, _ = rotor_wrench(self.params, state.rotor_speed_rad_s)
        tn, te, td = quat_rotate(state.attitude_q, (0.0, 0.0, -thrust))
        return (m * accel_ned_m_s2[0] - tn, m * accel_ned_m_s2[1] - te,
                m * (accel_ned_m_s2[2] - GRAVITY_M_S2) - td)

    def _latched_state(self, state: RigidBodyState, platform: PlatformState) -> RigidBodyState:
        la = self._latch
        assert la is not None
        h = platform.heading_rad
        ch, sh = math.cos(h), math.sin(h)
        # platform axes: along = (cos h, sin h), across (right) = (-sin h, cos h) in NED
        rn = la.offset_along_m * ch - la.offset_across_m * sh
        re = la.offset_along_m * sh + la.offset_across_m * ch
        pp, pv = platform.position_ned_m, platform.velocity_ned_m_s
        w = heading_rate_rad_s(platform)
        return RigidBodyState(
            position_ned_m=(pp[0] + rn, pp[1] + re, pp[2] - self.gear_height_m),
            velocity_ned_m_s=(pv[0] - w * re, pv[1] + w * rn, pv[2]),
            attitude_q=euler_to_quat(0.0, 0.0, wrap_pi(h + la.yaw_offset_rad)),
            angular_velocity_frd_rad_s=(0.0, 0.0, w),
            rotor_speed_rad_s=state.rotor_speed_rad_s,
        )

    def _roof_result(self, state: RigidBodyState, platform: PlatformState, new: bool) -> ContactResult:
        forced = self._latched_state(state, platform)
        w = heading_rate_rad_s(platform)
        pa = platform.acceleration_ned_m_s2
        # acceleration of the latched point: platform + centripetal of the offset
        rel = (forced.position_ned_m[0] - platform.position_ned_m[0],
               forced.position_ned_m[1] - platform.position_ned_m[1])
        acc = (pa[0] - w * w * rel[0], pa[1] - w * w * rel[1], pa[2])
        return ContactResult(ContactStatus.ON_ROOF, self._event, forced, self._reaction(forced, acc), new)

    # ------------------------------------------------------------------------------------------
    def update(self, t_s: float, state: RigidBodyState, platform: PlatformState) -> ContactResult:
        """Classify contact for the vehicle's true ``state`` at ``t_s`` against ``platform``."""
        if self.status is ContactStatus.CRASHED:
            return ContactResult(ContactStatus.CRASHED, self._event)
        if self.status is ContactStatus.ON_ROOF:
            return self._roof_result(state, platform, False)

        p = state.position_ned_m
        pp = platform.position_ned_m
        gear_z = p[2] + self.gear_height_m
        above_roof = pp[2] - gear_z             # > 0: gear above the roof plane
        h = platform.heading_rad
        dn, de = p[0] - pp[0], p[1] - pp[1]
        ch, sh = math.cos(h), math.sin(h)
        along = dn * ch + de * sh
        across = -dn * sh + de * ch
        half_l, half_w = 0.5 * self.roof_size_m[0], 0.5 * self.roof_size_m[1]
        centre_inside = abs(along) <= half_l and abs(across) <= half_w
        gear_overlaps = (abs(along) <= half_l + self.gear_half_extent_m
                         and abs(across) <= half_w + self.gear_half_extent_m)
        prev_above = self._prev_gear_above_roof_m
        self._prev_gear_above_roof_m = above_roof
        if self._released and above_roof > RELEASE_CLEARANCE_M:
            self._released = False

        # --- platform: roof or side (only if the gear is inside the box's height range)
        # the box spans ground..roof; a roof at (or near) ground level must still win over the ground for
        # the step that crosses it, so allow the gear one step's worth of penetration below ground level
        box_bottom_z = max(0.0, pp[2] + ROOF_ENTRY_TOLERANCE_M) + 1e-9
        if above_roof <= 0.0 and gear_overlaps and gear_z <= box_bottom_z and not self._released:
            from_above = (prev_above > 0.0) if prev_above is not None else (
                above_roof >= -ROOF_ENTRY_TOLERANCE_M)
            if centre_inside and from_above:
                v, pv = state.velocity_ned_m_s, platform.velocity_ned_m_s
                crashed = (v[2] - pv[2] > ROOF_MAX_VERTICAL_SPEED_M_S
                           or math.hypot(v[0] - pv[0], v[1] - pv[1]) > ROOF_MAX_HORIZONTAL_SPEED_M_S
                           or tilt_rad(state.attitude_q) > ROOF_MAX_TILT_RAD)
                ev = self._make_event(t_s, "roof", state, platform, along, across, crashed)
                if crashed:
                    return self._crash(ev)
                _, _, yaw = quat_to_euler(state.attitude_q)
                self._latch = _Latch(along, across, wrap_pi(yaw - h))
                self.status = ContactStatus.ON_ROOF
                return self._roof_result(state, platform, True)
            ev = self._make_event(t_s, "platform_side", state, platform, along, across, True)
            return self._crash(ev)

        # --- ground (a resting vehicle sits exactly at gear_z = 0: allow rounding)
        if gear_z >= (-GROUND_TOLERANCE_M if self.status is ContactStatus.ON_GROUND else 0.0):
            v = state.velocity_ned_m_s
            thrust, _ = rotor_wrench(self.params, state.rotor_speed_rad_s)
            weight = self.params.mass_kg * GRAVITY_M_S2
            if self.status is ContactStatus.ON_GROUND and thrust > weight:
                # lift-off: let the dynamics take over from the ground level
                self.status = ContactStatus.AIRBORNE
                self._event = None
                return _AIRBORNE_RESULT
            new = self.status is not ContactStatus.ON_GROUND
            if new:
                gentle = (v[2] <= GROUND_MAX_VERTICAL_SPEED_M_S
                          and math.hypot(v[0], v[1]) <= GROUND_MAX_HORIZONTAL_SPEED_M_S
                          and tilt_rad(state.attitude_q) < GROUND_MAX_TILT_RAD)
                ev = self._make_event(t_s, "ground", state, platform, along, across, not gentle)
                if not gentle:
                    return self._crash(ev)
                self.status = ContactStatus.ON_GROUND
            _, _, yaw = quat_to_euler(state.attitude_q)
            forced = RigidBodyState((p[0], p[1], -self.gear_height_m), (0.0, 0.0, 0.0),
                                    euler_to_quat(0.0, 0.0, yaw), (0.0, 0.0, 0.0), state.rotor_speed_rad_s)
            react = self._reaction(forced, (0.0, 0.0, 0.0))
            # the ground only pushes (up = -z) and holds horizontally by friction
            react = (react[0], react[1], min(react[2], 0.0))
            return ContactResult(ContactStatus.ON_GROUND, self._event, forced, react, new)

        if self.status is ContactStatus.ON_GROUND:
            # climbed off the ground without the thrust check (e.g. forced state moved): airborne
            self.status = ContactStatus.AIRBORNE
            self._event = None
        return _AIRBORNE_RESULT
