"""Where built textures persist between processes: a store of uint8 array tuples, get/put by key.

Building the ground's mip pyramid is slow enough (FFT noise on a large tile) that every render process
(one per lockstep vision landing) would pay it before its first frame; a ``DiskTextureStore`` keeps the
arrays in files, checksummed, so a process loads instead. The key names everything the arrays depend on
(``textures.ground_texture_key``): the store only keeps and returns bytes. ``NullTextureStore`` keeps
nothing, ``MemoryTextureStore`` keeps them in the process. ``store_for_environment`` is the one
reading of the store's settings (``SITL_TEXTURE_CACHE``, ``XDG_CACHE_HOME``).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from typing import Protocol

import numpy as np

Levels = tuple[np.ndarray, ...]


class TextureStore(Protocol):
    def get(self, key: str) -> Levels | None:
        """The arrays stored under ``key``, byte for byte as put, or None."""
        ...

    def put(self, key: str, levels: Levels) -> None:
        """Keep ``levels`` under ``key``; a failure only leaves nothing stored."""
        ...


class NullTextureStore:
    """Keeps nothing: every process builds its textures."""

    def get(self, key: str) -> Levels | None:
        return None

    def put(self, key: str, levels: Levels) -> None:
        pass


class MemoryTextureStore:
    """Keeps the arrays in this process (tests; no files)."""

    def __init__(self) -> None:
        self._items: dict[str, Levels] = {}

    def get(self, key: str) -> Levels | None:
        return self._items.get(key)

    def put(self, key: str, levels: Levels) -> None:
        self._items[key] = levels


def _digest(levels: Levels) -> str:
    return hashlib.sha256(b"".join(lv.tobytes() for lv in levels)).hexdigest()


class DiskTextureStore:
    """``<directory>/<key>.npz`` (arrays ``l0``, ``l1``, ...) with the SHA-256 of their bytes in
    ``<key>.sha256``, written last: a file whose bytes do not match (torn, tampered) reads as absent."""

    def __init__(self, directory: str) -> None:
        self.directory = directory

    def _path(self, key: str) -> str:
        return os.path.join(self.directory, f"{key}.npz")

    def get(self, key: str) -> Levels | None:
        path = self._path(key)
        try:
            with np.load(path, allow_pickle=False) as z:
                levels = tuple(z[f"l{i}"] for i in range(len(z.files)))
                digest = _digest(levels)
        except (OSError, ValueError, KeyError, EOFError):
            return None
        side = path.rsplit(".", 1)[0] + ".sha256"
        try:
            with open(side) as fh:
                if fh.read().strip() != digest:
                    return None
        except OSError:
            return None
        return levels

    def put(self, key: str, levels: Levels) -> None:
        """Atomically (tmp file + rename, the checksum last); any failure just leaves no cache."""
        path = self._path(key)
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            tmp = f"{path}.{os.getpid()}.tmp"
            with open(tmp, "wb") as fh:
                arrays: dict[str, np.ndarray] = {f"l{i}": lv for i, lv in enumerate(levels)}
                np.savez(fh, **arrays)  # type: ignore[arg-type]
            os.replace(tmp, path)
            digest = _digest(levels)
            side = path.rsplit(".", 1)[0] + ".sha256"
            with open(f"{side}.{os.getpid()}.tmp", "w") as fh:
                fh.write(digest)
            os.replace(f"{side}.{os.getpid()}.tmp", side)
        except OSError:
            pass


def texture_cache_dir(environ: Mapping[str, str]) -> str | None:
    """The store's directory from ``environ``: ``$SITL_TEXTURE_CACHE`` ("off", "0", "no", "false" or
    empty: none), else ``$XDG_CACHE_HOME/moving-platform-landing`` (``~/.cache/...``)."""
    env = environ.get("SITL_TEXTURE_CACHE")
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "no", "false") else env
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "moving-platform-landing")


def store_for_environment(environ: Mapping[str, str]) -> TextureStore:
    """A ``DiskTextureStore`` in ``texture_cache_dir(environ)``, or a ``NullTextureStore`` when off."""
    d = texture_cache_dir(environ)
    return NullTextureStore() if d is None else DiskTextureStore(d)
