"""PX4-style parameters: typed, range-checked, with change callbacks and MAVLink bytewise encoding.

Integers travel *bytewise* on the wire (the int32 bits sit in PARAM_VALUE's float field), which is what
PX4 advertises (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE) and what MAVSDK expects from a
non-ArduPilot autopilot. The store itself is pure: no sockets, no clocks.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from enum import IntEnum

from sitl.autopilot.indi import INDI_PARAM_FIELDS, INDI_PARAM_RANGES, IndiGains


class ParamType(IntEnum):
    """The MAV_PARAM_TYPE values this store uses."""

    INT32 = 6
    REAL32 = 9


class ParamError(Exception):
    """Base class of parameter errors."""


class UnknownParamError(ParamError, KeyError):
    """No parameter with that name or index."""


class ParamValueError(ParamError, ValueError):
    """Value of the wrong type, not finite, or out of range."""


@dataclass(frozen=True, slots=True)
class ParamDef:
    name: str
    type: ParamType
    default: float
    min_value: float
    max_value: float
    unit: str = ""
    doc: str = ""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"param name must be 1..16 chars: {self.name!r}")
        if not self.min_value <= self.default <= self.max_value:
            raise ValueError(f"{self.name}: default {self.default} outside "
                             f"[{self.min_value}, {self.max_value}]")


def _i(name: str, default: int, lo: int, hi: int, unit: str, doc: str) -> ParamDef:
    return ParamDef(name, ParamType.INT32, float(default), float(lo), float(hi), unit, doc)


def _f(name: str, default: float, lo: float, hi: float, unit: str, doc: str) -> ParamDef:
    return ParamDef(name, ParamType.REAL32, float(default), float(lo), float(hi), unit, doc)


INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1

DEFAULT_PARAMS: tuple[ParamDef, ...] = (
    _i("MAV_SYS_ID", 1, 1, 250, "", "MAVLink system id of this autopilot"),
    # MAVLink forwarding (sitl.mavlink.forwarding); instance 0 is the GCS link, 1 the API link, in PX4
    # SITL's start order. PX4's firmware default for MAV_1_FORWARD is 0, but PX4 SITL starts its API link
    # with -f (px4-rc.mavlink): this SITL's default is what PX4 SITL does. PX4 applies them at boot.
    _i("MAV_0_FORWARD", 1, 0, 1, "", "forward MAVLink from/to instance 0 (the GCS link, UDP 18570): 1 on"),
    _i("MAV_1_FORWARD", 1, 0, 1, "", "forward MAVLink from/to instance 1 (the API link, UDP 14580): 1 on"),
    _i("MAV_HB_FORW_EN", 1, 0, 1, "", "forward other components' HEARTBEATs between the links: 1 on"),
    _i("SYS_AUTOSTART", 4001, 0, 9_999_999, "", "airframe id (4001: generic quadrotor x, SITL)"),
    _i("_HASH_CHECK", 0, INT32_MIN, INT32_MAX, "", "parameter cache hash (QGC); informational"),
    _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s",
       "offboard loss timeout: OFFBOARD is available while the last setpoint is younger than this; in "
       "OFFBOARD, older triggers COM_OBL_RC_ACT"),
    _i("COM_OBL_RC_ACT", 5, 0, 7, "",
       "offboard loss action: 0 Position, 1 Altitude (as Position), 2 Stabilized (as Position), 3 Return, "
       "4 Land, 5 Hold, 6 Terminate (as Land), 7 Disarm (as Land)"),
    _f("COM_OBL_LAND_T", 10.0, 0.0, 600.0, "s",
       "(this SITL) seconds in the offboard-loss failsafe Hold without a new mode command before switching "
       "to Land"),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "auto-disarm this long after landing; <= 0 disables"),
    _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 1000.0, "m", "takeoff altitude above the takeoff point"),
    _f("MPC_TKO_SPEED", 1.5, 0.2, 10.0, "m/s", "takeoff climb speed"),
    _f("MPC_LAND_SPEED", 0.7, 0.1, 5.0, "m/s", "landing descent speed"),
    _f("MPC_XY_VEL_MAX", 12.0, 0.0, 40.0, "m/s",
       "maximum horizontal velocity (clamps OFFBOARD's velocity feed-forward; sitl.autopilot.commander)"),
    _f("MPC_XY_CRUISE", 5.0, 0.5, 20.0, "m/s", "horizontal speed in auto modes (RTL)"),
    _f("MPC_ACC_HOR", 3.0, 0.5, 15.0, "m/s^2", "horizontal deceleration used when braking into a hold"),
    _f("RTL_RETURN_ALT", 10.0, 0.0, 1000.0, "m", "return altitude above home"),
)

# the controller's gains and limits, one source of truth: defaults and ranges come from IndiGains
_INDI_UNITS = {"INDI_POS_KP": "1/s", "INDI_VEL_KP": "1/s", "INDI_ATT_KP": "1/s", "INDI_RATE_KP": "1/s",
               "INDI_FILT_HZ": "Hz", "MPC_TILTMAX_AIR": "deg", "INDI_YAW_KP": "1/s", "INDI_YAWR_KP": "1/s",
               "INDI_AFILT_HZ": "Hz", "INDI_AERR_XY": "m/s^2", "INDI_AERR_Z": "m/s^2",
               "INDI_RATE_MAX": "deg/s", "MPC_THR_XY_MARG": ""}
_PX4_DOCS = {"MPC_TILTMAX_AIR": "maximum tilt in air (the attitude setpoint's tilt limit)",
             "MPC_THR_XY_MARG": "horizontal thrust margin kept when the thrust saturates (fraction of full)"}
DEFAULT_PARAMS = DEFAULT_PARAMS + tuple(
    _f(name, float(getattr(IndiGains(), attr)), *INDI_PARAM_RANGES[name], _INDI_UNITS[name],
       _PX4_DOCS.get(name, f"cascade INDI (and the PID baseline): {attr}, see sitl/autopilot/indi.py "
                           "IndiGains"))
    for name, attr in INDI_PARAM_FIELDS.items())


def with_defaults(defs: Iterable[ParamDef], defaults: Mapping[str, float]) -> tuple[ParamDef, ...]:
    """``defs`` with some defaults replaced (what a PX4 airframe file's ``param set-default`` does): the
    vehicle's own values, which a parameter reset returns to. Raises ValueError for an unknown name or a
    default outside the parameter's range."""
    out = list(defs)
    names = {d.name: i for i, d in enumerate(out)}
    for name, value in defaults.items():
        if name not in names:
            raise ValueError(f"no parameter {name}")
        i = names[name]
        out[i] = dataclasses.replace(out[i], default=float(value))
    return tuple(out)

ChangeCallback = Callable[[str, float], None]


def int_to_wire(value: int) -> float:
    """int32 -> the float32 whose bits are the int (bytewise encoding)."""
    return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])


def wire_to_int(value: float) -> int:
    """float32 field of PARAM_VALUE/PARAM_SET -> the int32 its bits hold (bytewise encoding)."""
    return int(struct.unpack("<i", struct.pack("<f", float(value)))[0])


class ParamStore:
    """Named, typed parameters with validation and on_change callbacks.

    Values are stored as Python floats for REAL32 and ints for INT32. ``index`` order is the order of
    the definitions (stable; PARAM_VALUE.param_index uses it).
    """

    def __init__(self, defs: Iterable[ParamDef] = DEFAULT_PARAMS,
                 overrides: Mapping[str, float] | None = None) -> None:
        self._defs: list[ParamDef] = list(defs)
        self._by_name: dict[str, int] = {}
        for i, d in enumerate(self._defs):
            if d.name in self._by_name:
                raise ValueError(f"duplicate param {d.name}")
            self._by_name[d.name] = i
        self._values: dict[str, float | int] = {
            d.name: (int(d.default) if d.type is ParamType.INT32 else float(d.default)) for d in self._defs}
        self._callbacks: list[tuple[str | None, ChangeCallback]] = []
        for name, value in (overrides or {}).items():
            self.set(name, value)

    # -- lookup -------------------------------------------------------------------------------
    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __len__(self) -> int:
        return len(self._defs)

    @property
    def count(self) -> int:
        return len(self._defs)

    def names(self) -> list[str]:
        return [d.name for d in self._defs]

    def definition(self, name: str) -> ParamDef:
        try:
            return self._defs[self._by_name[name]]
        except KeyError:
            raise UnknownParamError(name) from None

    def index_of(self, name: str) -> int:
        try:
            return self._by_name[name]
        except KeyError:
            raise UnknownParamError(name) from None

    def name_at(self, index: int) -> str:
        if not 0 <= index < len(self._defs):
            raise UnknownParamError(f"index {index}")
        return self._defs[index].name

    def get(self, name: str) -> float | int:
        try:
            return self._values[name]
        except KeyError:
            raise UnknownParamError(name) from None

    def get_float(self, name: str) -> float:
        return float(self.get(name))

    def get_int(self, name: str) -> int:
        return int(self.get(name))

    # -- mutation -----------------------------------------------------------------------------
    def validate(self, name: str, value: float) -> float | int:
        """The value ``set`` would store, or raise ParamValueError."""
        d = self.definition(name)
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamValueError(f"{name}: not a number: {value!r}") from None
        if not math.isfinite(v):
            raise ParamValueError(f"{name}: not finite: {value!r}")
        if d.type is ParamType.INT32 and v != math.floor(v):
            raise ParamValueError(f"{name}: INT32 needs an integer, got {value!r}")
        if not d.min_value <= v <= d.max_value:
            raise ParamValueError(
                f"{name}: {v:g} outside [{d.min_value:g}, {d.max_value:g}] {d.unit}".rstrip())
        if d.type is ParamType.INT32:
            return int(v)
        return float(struct.unpack("<f", struct.pack("<f", v))[0])  # what a float32 can hold

    def set(self, name: str, value: float) -> float | int:
        """Validate and store; fires callbacks when the value changed. Returns the stored value."""
        v = self.validate(name, value)
        old = self._values[name]
        self._values[name] = v
        if v != old:
            for wanted, cb in list(self._callbacks):
                if wanted is None or wanted == name:
                    cb(name, float(v))
        return v

    def on_change(self, callback: ChangeCallback, name: str | None = None) -> None:
        """Call ``callback(name, value)`` after a change (of ``name`` only, if given)."""
        if name is not None:
            self.definition(name)
        self._callbacks.append((name, callback))

    def reset(self, name: str) -> None:
        self.set(name, self.definition(name).default)

    # -- wire encoding (bytewise) -------------------------------------------------------------
    def to_wire(self, name: str) -> tuple[float, int]:
        """(param_value, param_type) for PARAM_VALUE."""
        d = self.definition(name)
        v = self._values[name]
        if d.type is ParamType.INT32:
            return int_to_wire(int(v)), int(ParamType.INT32)
        return float(v), int(ParamType.REAL32)

    def from_wire(self, name: str, wire_value: float, wire_type: int) -> float:
        """Decode a PARAM_SET value sent with ``wire_type`` for param ``name`` (bytewise ints).

        A REAL32 sent for an INT32 param (some GCSs do) is taken as the numeric value.
        """
        d = self.definition(name)
        int_types = {1, 2, 3, 4, 5, 6}   # UINT8 .. INT32: bytewise int32 bits
        if wire_type in int_types:
            return float(wire_to_int(wire_value))
        if d.type is ParamType.INT32 and wire_type != int(ParamType.REAL32):
            raise ParamValueError(f"{name}: unsupported param_type {wire_type}")
        return float(wire_value)


def gains_from_params(store: ParamStore) -> IndiGains:
    """The controller's gains and limits as the parameters hold them."""
    return IndiGains(**{attr: store.get_float(name) for name, attr in INDI_PARAM_FIELDS.items()})
