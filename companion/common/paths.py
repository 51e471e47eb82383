"""Where the shipped configuration lives: ``config/`` beside the packages in a checkout (or an editable
install); in a plain install, the copy the wheel puts under ``<prefix>/share/moving-platform-landing/``."""

from __future__ import annotations

import sys
from pathlib import Path

DIST_NAME = "moving-platform-landing"


def shipped_config_dir() -> Path:
    checkout = Path(__file__).resolve().parents[2] / "config"
    if checkout.is_dir():
        return checkout
    return Path(sys.prefix) / "share" / DIST_NAME / "config"
