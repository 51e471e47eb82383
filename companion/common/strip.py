"""The SITL camera's frame strip: frame id and exposure time coded into the top image rows.

``cv2.VideoCapture`` cannot see an MJPEG part's headers, so the SITL (``sitl.camera.stream``) overwrites
the top ``STRIP_ROWS`` = 8 image rows with 80 blocks, each ``width // 80`` px wide (8 px at 640 px) and
8 rows tall, black = bit 0, white = bit 1, left to right:

    bits 0-3   sync 1 0 1 0
    bits 4-27  frame_id mod 2**24, most significant bit first
    bits 28-67 exposure_mid_s in microseconds, unsigned 40 bits, MSB first
    bits 68-75 CRC-8 (poly 0x07, init 0) of the 8 bytes (frame_id 24 bits << 40 | time 40 bits), big endian
    bits 76-79 sync 0 1 0 1

8x8 blocks aligned to the JPEG DCT grid survive JPEG quality >= 30. The exposure time is on the SITL's
simulation clock (= the autopilot's boot clock, ``time_boot_ms``). The rows carry no image content:
``blank_strip`` replaces them by the first image row below them before detection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STRIP_ROWS = 8
STRIP_BLOCKS = 80
SYNC_HEAD = (1, 0, 1, 0)
SYNC_TAIL = (0, 1, 0, 1)


class StripError(ValueError):
    """A frame strip that cannot be written (image too small, time out of range)."""


@dataclass(frozen=True, slots=True)
class StripInfo:
    """What the frame strip carries: ``frame_id`` (mod 2**24) and ``exposure_mid_s`` (s, 1 us resolution)."""

    frame_id: int
    exposure_mid_s: float


def crc8(data: bytes) -> int:
    crc = 0
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def strip_bits(frame_id: int, exposure_mid_s: float) -> list[int]:
    fid = int(frame_id) % (1 << 24)
    us = int(round(exposure_mid_s * 1e6))
    if not 0 <= us < (1 << 40):
        raise StripError(f"exposure_mid_s {exposure_mid_s} outside the strip's 0..12.7 day range")
    payload = (fid << 40) | us
    crc = crc8(payload.to_bytes(8, "big"))
    bits = list(SYNC_HEAD)
    bits += [(fid >> (23 - i)) & 1 for i in range(24)]
    bits += [(us >> (39 - i)) & 1 for i in range(40)]
    bits += [(crc >> (7 - i)) & 1 for i in range(8)]
    bits += list(SYNC_TAIL)
    return bits


def decode_frame_strip(image: np.ndarray | None) -> StripInfo | None:
    """Read the strip from a (possibly JPEG-degraded) BGR or gray image; None if absent or corrupt."""
    if image is None or not isinstance(image, np.ndarray) or image.ndim not in (2, 3):
        return None
    h, w = image.shape[:2]
    bw = w // STRIP_BLOCKS
    if bw < 4 or h < STRIP_ROWS:
        return None
    rows = image[2 : STRIP_ROWS - 2].astype(np.float32)
    if rows.ndim == 3:
        rows = rows.mean(axis=2)
    blocks = rows[:, : bw * STRIP_BLOCKS].reshape(rows.shape[0], STRIP_BLOCKS, bw)[:, :, 1 : bw - 1]
    bits = (blocks.mean(axis=(0, 2)) > 127.5).astype(int).tolist()
    if tuple(bits[:4]) != SYNC_HEAD or tuple(bits[76:80]) != SYNC_TAIL:
        return None
    fid = int("".join(map(str, bits[4:28])), 2)
    us = int("".join(map(str, bits[28:68])), 2)
    crc = int("".join(map(str, bits[68:76])), 2)
    if crc8(((fid << 40) | us).to_bytes(8, "big")) != crc:
        return None
    return StripInfo(fid, us * 1e-6)


def blank_strip(image: np.ndarray) -> None:
    """Overwrite the strip rows (in place) with the first image row below them."""
    if image.shape[0] > STRIP_ROWS:
        image[:STRIP_ROWS] = image[STRIP_ROWS]
