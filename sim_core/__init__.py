"""Skyring numerics: the corrected control laws of CONTROL_SPEC (pure numpy, no I/O).

DESIGN §2: imports numpy and its own modules only. The mission specification and the §8
feasibility conditions are contracts and live in :mod:`protocol`; these functions take plain
numbers, arrays and :class:`~sim_core.closed_loop.LoopParams`.
"""
