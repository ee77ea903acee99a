"""The mission presets shipped with the server (``GET /api/v1/presets[/{name}]``; CONTROL_SPEC §12 scenarios).

A thin service over :mod:`protocol.presets`' public functions: the names with their recommended
run length, and one preset's MissionSpec (DESIGN §3), ready to ``POST /api/v1/missions``.
Refusal: :class:`~server.services.errors.PresetNotFound`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from protocol.presets import PRESET_DURATION_S, load_preset, preset_names
from server.services.errors import PresetNotFound

__all__ = ["PresetInfo", "preset", "presets"]


@dataclass(frozen=True)
class PresetInfo:
    """A preset: its name, its recommended run length (mission s) and its MissionSpec as JSON."""

    name: str
    duration_s: float
    spec: dict[str, Any]


def presets() -> list[PresetInfo]:
    """Every shipped preset, by name."""
    return [preset(name) for name in preset_names()]


def preset(name: str) -> PresetInfo:
    """One preset; :class:`PresetNotFound` (naming the known ones) for another name."""
    if name not in preset_names():
        raise PresetNotFound(f"no preset {name[:100]!r}; known: {', '.join(preset_names())}")
    return PresetInfo(name, PRESET_DURATION_S[name], load_preset(name).model_dump(mode="json"))
