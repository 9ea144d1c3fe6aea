"""Habitat for R2R-CE: the paper's 100 val-unseen episodes in VLN-CE's simulator (optional).

Nothing of it is imported by the core. ``HabitatEnvironment`` runs episodes through a small
backend seam: in-process when ``import habitat_sim`` works, or through a bridge to another
interpreter (VLN-CE's Python 3.8) speaking over stdin/stdout. See ``docs/habitat.md``.
"""

from __future__ import annotations

import json
from pathlib import Path

from .backend import (
    BRIDGE_SCRIPT,
    BridgeBackend,
    HabitatBackend,
    TopDownBackend,
    in_process_backend,
)
from .environment import HabitatConfig, HabitatEnvironment, HabitatFactory, resolve_scene

__all__ = [
    "BRIDGE_SCRIPT",
    "BridgeBackend",
    "HabitatBackend",
    "HabitatConfig",
    "HabitatEnvironment",
    "HabitatFactory",
    "TopDownBackend",
    "in_process_backend",
    "opennav100_ids",
    "resolve_scene",
]


def opennav100_ids() -> list[str]:
    """The ids of the 100 val-unseen episodes the paper (and Open-Nav, SmartWay) evaluate on."""
    data = json.loads(Path(__file__).with_name("opennav100.json").read_text(encoding="utf-8"))
    return [str(i) for i in data["episode_ids"]]
