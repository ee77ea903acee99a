"""Skyring numerics: the corrected control laws of CONTROL_SPEC (pure numpy, no I/O)."""

from sim_core.feasibility import InfeasibleMission
from sim_core.mission import MissionSpec

__all__ = ["InfeasibleMission", "MissionSpec"]
