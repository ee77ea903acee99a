"""Decimation rule for telemetry queries (pure; the SQL in :mod:`server.store.repo` follows it).

A UAV with ``n`` samples in the queried window and a budget of ``max_points`` (≥ 2) keeps
every sample if ``n <= max_points``. Otherwise it keeps the samples at positions
``0, s, 2s, ...`` (0-based, in time order) with the uniform stride
``s = ceil((n - 1) / (max_points - 1))``, plus the last sample, ``n - 1``, if the stride
does not land on it. The first and last samples are always kept and at most
``max_points`` are returned: the grid has at most ``floor((n - 1) / s) + 1 <= max_points``
points, and when ``n - 1`` is off the grid that floor is at most ``max_points - 2``.
"""

from __future__ import annotations

__all__ = ["MIN_MAX_POINTS", "decimated_indices", "decimation_stride"]

MIN_MAX_POINTS = 2
"""The smallest budget: room for the first and the last sample."""


def decimation_stride(n: int, max_points: int) -> int:
    """The stride for ``n`` samples and a budget of ``max_points`` (1 = keep all)."""
    if max_points < MIN_MAX_POINTS:
        raise ValueError(f"max_points must be >= {MIN_MAX_POINTS} (first and last sample), got {max_points}")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if n <= max_points:
        return 1
    return -(-(n - 1) // (max_points - 1))


def decimated_indices(n: int, max_points: int) -> list[int]:
    """The 0-based positions kept out of ``n`` time-ordered samples."""
    stride = decimation_stride(n, max_points)
    kept = list(range(0, n, stride))
    if kept and kept[-1] != n - 1:
        kept.append(n - 1)
    return kept
