"""The companion's own config file in the SITL: ``sitl fly --config FILE`` and ``sitl campaign --config FILE``
fly the guidance of the ``companion.toml`` the service reads, loaded by the service's loader
(``companion.appconfig.load_app_config``: the same validation, the same ``ConfigError`` naming the file and
the key). The default is the shipped ``config/companion.toml``, whose guidance keys are commented out: it
flies ``GuidanceConfig()``'s defaults.

Only the guidance comes from the file: ``[link]``, ``[gimbal]`` and ``[service]`` are the service's;
``[camera] source`` is the service's camera (here ``--vision`` / ``--dgps-only`` and the scenario decide, and
the guidance factory turns the mission's vision rules on when it flies on the SITL's camera); the landing
report judges the scenario's ``[limits]``, not the file's.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path

from companion.appconfig import load_app_config
from companion.common.paths import shipped_config_dir
from companion.guidance import GuidanceConfig, GuidanceKind


def default_config_path() -> Path:
    return shipped_config_dir() / "companion.toml"


@dataclass(frozen=True)
class GuidanceFile:
    """The guidance a config file flies, with where it came from: ``path`` (resolved) and ``sha256`` (hex
    digest of the file's bytes, what a campaign records to refuse resuming with another config)."""

    path: Path
    sha256: str
    guidance: GuidanceConfig


def load_guidance_file(path: str | Path | None = None, kind: str | None = None) -> GuidanceFile:
    """Load and validate ``path`` (None: the shipped config); ``kind`` (``--guidance``) overrides its
    ``[guidance] kind``. Raises ``ConfigError`` (file, key, expected) on a bad file."""
    p = Path(path) if path is not None else default_config_path()
    app = load_app_config(p)
    digest = hashlib.sha256(p.read_bytes()).hexdigest()
    g = app.guidance
    g = dataclasses.replace(g, mission=dataclasses.replace(g.mission, use_vision=False))
    if kind is not None:
        g = dataclasses.replace(g, kind=GuidanceKind(kind))
    return GuidanceFile(p.resolve(), digest, g)


__all__ = ["GuidanceFile", "default_config_path", "load_guidance_file"]
