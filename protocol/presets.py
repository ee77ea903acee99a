"""Mission presets shipped with the package (CONTROL_SPEC §12 scenarios, seed §V.A)."""

from __future__ import annotations

from importlib import resources

from protocol.mission import MissionSpec

__all__ = ["PRESET_DURATION_S", "load_preset", "preset_names"]

PRESET_DURATION_S: dict[str, float] = {
    "paper-4uav-chain": 1000.0,
    "paper-4uav-ring": 1000.0,
    "paper-2uav-moving": 3000.0,
    "single-uav-800": 400.0,
}
"""Recommended run length per preset (long enough for every §12 settle time)."""


def preset_names() -> list[str]:
    """Names of the shipped presets."""
    return sorted(PRESET_DURATION_S)


def load_preset(name: str) -> MissionSpec:
    """Load a preset by name; ``KeyError`` names the known ones."""
    if name not in PRESET_DURATION_S:
        raise KeyError(f"unknown preset {name!r}; known: {', '.join(preset_names())}")
    text = resources.files("protocol").joinpath("presets", f"{name}.json").read_text()
    return MissionSpec.model_validate_json(text)
