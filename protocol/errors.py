"""pydantic's validation errors as the one line an operator reads (DESIGN §5: a refusal names what is wrong).

Every package that validates with pydantic reports through here: the API's 422 ``detail``
(:mod:`server.api.errors`) and the feasibility route's per-condition list, the ``SKYRING_*``
settings errors (:mod:`server.settings`), the formation manager's refusals
(:mod:`server.formation.outcomes`) and the ``skyring sim|swarm|agent: error:`` lines. The shape is
always ``path: message`` with the field path dotted (``uavs.0.id``) and pydantic's
``"Value error, "`` prefix dropped. What differs between callers is a parameter of
:func:`one_line`: how a path is shown (``label``), whether the other errors are counted
(``(+2 more)``, the default) or all listed (``every``), and the line when there is none (``empty``).
The CLIs show an error of the whole object as ``(root): ...`` (:func:`path_or_root`)::

    >>> from protocol.mission import MissionSpec
    >>> try:
    ...     MissionSpec.model_validate({"uavs": [], "standoff_radius_m": -1})
    ... except ValueError as e:
    ...     one_line(e)
    'standoff_radius_m: Input should be greater than 0 (+1 more)'
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Final, TypeAlias

from pydantic import ValidationError

__all__ = ["VALUE_ERROR_PREFIX", "Errors", "field_errors", "one_line", "path_or_root"]

VALUE_ERROR_PREFIX: Final = "Value error, "
"""What pydantic puts before the message of a ``ValueError`` raised in a validator."""

Errors: TypeAlias = ValidationError | Sequence[Mapping[str, Any]]
"""A :class:`pydantic.ValidationError`, or the ``errors()`` list of one (FastAPI's request errors)."""


def field_errors(errors: Errors) -> list[tuple[str, str]]:
    """``(path, message)`` of each error, in pydantic's order: the path dotted (``""`` for the
    object itself), the message without :data:`VALUE_ERROR_PREFIX`."""
    items = errors.errors(include_url=False) if isinstance(errors, ValidationError) else errors
    return [
        (".".join(str(p) for p in e.get("loc", ())), str(e.get("msg", "invalid")).removeprefix(VALUE_ERROR_PREFIX))
        for e in items
    ]


def one_line(errors: Errors, *, label: Callable[[str], str] = str, every: bool = False, empty: str = "invalid") -> str:
    """``label(path): message`` of the first error, then `` (+N more)`` when there are others.

    ``label`` maps the dotted path to what the line shows (e.g. ``lambda p: p or "(root)"``, or a
    settings field to its ``SKYRING_*`` variable); when it gives ``""`` the line is the message
    alone. ``every=True`` lists every error instead, joined by ``"; "``. ``empty`` is the line for
    an empty error list.
    """
    fields = field_errors(errors)
    if not fields:
        return empty

    def line(path: str, message: str) -> str:
        shown = label(path)
        return f"{shown}: {message}" if shown else message

    if every:
        return "; ".join(line(p, m) for p, m in fields)
    more = f" (+{len(fields) - 1} more)" if len(fields) > 1 else ""
    return line(*fields[0]) + more


def path_or_root(path: str) -> str:
    """A ``label`` for :func:`one_line` that shows an error of the whole object as ``(root)``."""
    return path or "(root)"
