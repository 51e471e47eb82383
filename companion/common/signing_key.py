"""MAVLink 2 signing-key files, read alike by the companion and the SITL (``sitl run --signing-key``).

Key file: exactly 32 raw bytes, or 64 hexadecimal characters (optionally followed by a newline), in a
file readable by its owner only (``chmod 600``; group/other permission bits set = refused with a
``SigningKeyError`` naming the file). Create one with ``head -c 32 /dev/urandom > key && chmod 600 key``.
"""

from __future__ import annotations

import stat
from pathlib import Path
from typing import Any

from companion.common.configio import ConfigError

KEY_BYTES = 32


class SigningKeyError(ConfigError):
    """The key file is missing, unreadable, readable by others or not a 32-byte key."""

    def __init__(self, file: str, expected: str, got: Any = None) -> None:
        super().__init__(file, "(signing key)", expected, got)


def load_key(path: str | Path) -> bytes:
    """The 32-byte secret from ``path`` (32 raw bytes or 64 hex characters); owner-only file required."""
    p = Path(path).expanduser()
    try:
        st = p.stat()
    except FileNotFoundError:
        raise SigningKeyError(str(p), "an existing key file", "no such file") from None
    except OSError as e:
        raise SigningKeyError(str(p), "a readable key file", e.strerror) from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningKeyError(str(p), "a regular file", "not a regular file")
    if st.st_mode & 0o077:
        raise SigningKeyError(str(p), "a file readable only by its owner (chmod 600)",
                              f"mode {stat.S_IMODE(st.st_mode):04o}")
    try:
        with p.open("rb") as fh:
            data = fh.read(1024)
    except OSError as e:
        raise SigningKeyError(str(p), "a readable key file", e.strerror) from None
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningKeyError(str(p), "32 raw bytes or 64 hexadecimal characters", f"{len(data)} bytes")
