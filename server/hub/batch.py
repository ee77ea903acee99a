"""How the hub reads a batch of UAV state samples (:meth:`server.hub.fanout.Hub.publish_states`).

A batch is what the relay delivers at once: on the live path, :class:`protocol.UavState` structs of
one instant, as an agent host sends a mission's round. :func:`state_ids` gives each sample's
``uav_id`` and :func:`batch_round` the round of the whole batch, for such a batch in a few C passes
over it (a loop of checks per sample cost ~0.2 µs a state for the ids and ~0.35 µs for the rounds,
measured 2026-12-18 with ``bench/hub.py``, docs/capacity.md); dicts, mixed batches and anything odd
take the loop, with the same outcome.
"""

from __future__ import annotations

import operator
from collections.abc import Mapping, Sequence
from typing import Any

import msgspec

from server.hub.buffers import round_key

__all__ = ["batch_round", "state_ids"]

_UAV_ID = operator.attrgetter("uav_id")
_T_S = operator.attrgetter("t_s")


def state_ids(samples: Sequence[Any]) -> tuple[list[str], bool]:
    """``(ids, structs)``: each sample's ``uav_id`` (a dict's key or a struct's attribute), and whether
    every sample is a msgspec Struct. ValueError naming the first sample without a ``uav_id`` string."""
    structs = all(issubclass(t, msgspec.Struct) for t in set(map(type, samples)))
    if structs:
        try:
            ids: list[str] = list(map(_UAV_ID, samples))
        except AttributeError:
            pass
        else:
            if set(map(type, ids)) <= {str}:
                return ids, True
    ids = []
    for sample in samples:
        uav_id = sample.get("uav_id") if isinstance(sample, Mapping) else getattr(sample, "uav_id", None)
        if not isinstance(uav_id, str):
            raise ValueError(f"a state sample needs a 'uav_id' string, got {sample!r:.80}")
        ids.append(uav_id)
    return ids, structs


def batch_round(samples: Sequence[Any], *, structs: bool) -> tuple[int | None, list[int | None]]:
    """``(key, keys)``: the :func:`~server.hub.buffers.round_key` every sample shares, or None when
    they do not all share one (or a sample has none); ``keys`` each sample's own, worked out only when
    ``key`` is None (``[]`` otherwise). ``structs``: every sample is a struct (:func:`state_ids`), so
    that structs carrying the very same ``t_s`` are found one round in one pass."""
    if structs and samples:
        try:
            instants = set(map(_T_S, samples))
        except AttributeError:
            instants = set()
        if len(instants) == 1:
            key = round_key(samples[0])
            if key is not None:
                return key, []
    keys = [round_key(sample) for sample in samples]
    first = keys[0] if keys else None
    if first is not None and keys.count(first) == len(keys):
        return first, keys
    return None, keys
