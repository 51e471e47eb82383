"""MAVLink field conversions shared by the endpoint's parts: clamped integer fields, finiteness, names.

Integer fields saturate at their type's range: an absurd value in the state must not make pymavlink's
struct packing raise."""

from __future__ import annotations

import math
from typing import Any

# POSITION_TARGET_LOCAL_NED / SET_POSITION_TARGET_LOCAL_NED type_mask bits (set = ignore)
TM_X, TM_Y, TM_Z, TM_VX, TM_VY, TM_VZ, TM_AX, TM_AY, TM_AZ = 1, 2, 4, 8, 16, 32, 64, 128, 256
TM_FORCE_SET, TM_YAW, TM_YAW_RATE = 512, 1024, 2048


def param_name(raw: Any) -> str:
    """A ``char[16]`` name field (bytes or str, NUL-padded or not) as a str."""
    if isinstance(raw, bytes | bytearray):
        raw = bytes(raw).split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


def finite(x: float) -> bool:
    """A finite number (a wire field may be NaN/inf, or not a number at all)."""
    return isinstance(x, float | int) and math.isfinite(x)


def i32(x: float) -> int:
    return max(-(2**31), min(2**31 - 1, int(round(x))))


def i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


def u16(x: float) -> int:
    return max(0, min(65535, int(round(x))))
