"""No secret in any log line (issue 14): a logging filter that redacts tokens and tickets (DESIGN §5 auth).

Scripts may still pass the API token as a ``?token=`` query parameter (and browsers a one-use
``?ticket=``), and uvicorn's access log writes every request line, query string included, at its
default level. :class:`RedactSecrets` rewrites a record's message before any handler writes it:

* ``token=`` and ``ticket=`` query values (``...?token=s3cret&x=1`` → ``...?token=[redacted]&x=1``);
* ``Bearer <token>`` and the WebSocket subprotocol ``bearer.<token>``;
* anything shaped like an API token (``skr_<id>_<secret>``, :mod:`server.store.tokens`): the
  public id is kept, the secret is not.

:func:`install` puts one filter on every handler of the root logger and of uvicorn's loggers (a
filter on a *handler* also sees the records propagated from child loggers, which a logger's own
filter does not); :func:`server.app.create_app`'s lifespan calls it, after uvicorn configured its
logging, so it holds for ``skyring serve`` and for an app run by uvicorn directly. Idempotent.
"""

from __future__ import annotations

import logging
import re
from typing import Final

__all__ = ["REDACTED", "RedactSecrets", "install", "redact"]

REDACTED: Final = "[redacted]"
_PATTERNS: Final = (
    (re.compile(r"(?i)([?&;](?:token|ticket)=)[^&#\s\"']+"), rf"\g<1>{REDACTED}"),
    (re.compile(r"(?i)\b(bearer[ .]+)(?!\[redacted\])[^\s,;\"']+"), rf"\g<1>{REDACTED}"),
    (re.compile(r"\b(skr_[0-9a-f]{16}_)[A-Za-z0-9_-]+"), rf"\g<1>{REDACTED}"),
)
_LOGGERS: Final = ("", "uvicorn", "uvicorn.error", "uvicorn.access", "uvicorn.asgi")


def redact(text: str) -> str:
    """``text`` with every token, ticket and bearer secret replaced by :data:`REDACTED`."""
    for pattern, replacement in _PATTERNS:
        text = pattern.sub(replacement, text)
    return text


class RedactSecrets(logging.Filter):
    """Rewrites each record's message with :func:`redact` (the record is kept, never dropped)."""

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            message = record.getMessage()
        except (TypeError, ValueError):  # a malformed record: logging reports it, leave it alone
            return True
        clean = redact(message)
        if clean != message:
            record.msg, record.args = clean, None
        return True


_FILTER: Final = RedactSecrets()


def install(loggers: tuple[str, ...] = _LOGGERS) -> int:
    """Put the filter on every handler of ``loggers`` (names; "" is the root) that lacks it; returns
    how many handlers got it. Handlers added later are not covered: call it once logging is set up."""
    added = 0
    for name in loggers:
        for handler in logging.getLogger(name).handlers:
            if _FILTER not in handler.filters:
                handler.addFilter(_FILTER)
                added += 1
    return added
