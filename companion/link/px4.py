"""PX4 custom-mode encoding (px4_custom_mode.h): custom_mode = (sub << 24) | (main << 16)."""

from __future__ import annotations

MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7}
AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6,
            "FOLLOW_TARGET": 8, "PRECLAND": 9}


def encode(name: str) -> tuple[int, int]:
    """'AUTO.LOITER' -> (main, sub); 'OFFBOARD' -> (6, 0)."""
    main, _, sub = name.partition(".")
    return MAIN[main], (AUTO_SUB[sub] if sub else 0)


def custom_mode(name: str) -> int:
    m, s = encode(name)
    return (s << 24) | (m << 16)


def decode(custom: int) -> str:
    """custom_mode word -> 'AUTO.LOITER', 'OFFBOARD', ... ('UNKNOWN(n)' otherwise)."""
    main = (custom >> 16) & 0xFF
    sub = (custom >> 24) & 0xFF
    for k, v in MAIN.items():
        if v == main:
            if k == "AUTO":
                for sk, sv in AUTO_SUB.items():
                    if sv == sub:
                        return f"AUTO.{sk}"
                return f"AUTO.UNKNOWN({sub})"
            return k
    return f"UNKNOWN({custom})"
