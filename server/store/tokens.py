"""API token format and hashing (pure functions; the table is ``api_tokens``).

A token reads ``skr_<id>_<secret>``: ``id`` is 16 lowercase hex digits, public, the row's
primary key and the lookup key; ``secret`` is 43 URL-safe characters (256 random bits from
:mod:`secrets`). Only ``sha256$<salt hex>$<digest hex>`` is stored, with a random 16-byte
salt per token and ``digest = SHA-256(salt || secret)``; verification compares in constant
time.

Why not scrypt or PBKDF2: slow key-derivation functions protect low-entropy secrets
(passwords) against guessing. A 256-bit random secret cannot be guessed whatever the hash
speed, and a token is checked on every API request, where tens of milliseconds of KDF work
per request would cap the ground station's request rate for no gain. The scheme name is
stored with the hash, so another scheme can be added later next to this one.

*Static* tokens are chosen by the operator (``SKYRING_ADMIN_TOKEN``) and so are not of the
``skr_`` shape: the whole string is the secret, hashed the same way, and the row gets a random
id ``static-<16 hex>`` that is unrelated to the token (an id derived from the token would be an
unsalted hash of it, and ids are shown in listings and audit records). A presented token that
is not of the ``skr_`` shape is checked against the few active static rows. Static tokens are
16..1024 printable ASCII characters without whitespace (what an HTTP header carries
unchanged) and must not look like ``skr_`` tokens, so the two kinds never overlap; an operator
should still pick a high-entropy string (``openssl rand -hex 32``), because only the hash
protects it from someone who can read the table.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from typing import Final, NamedTuple

__all__ = [
    "STATIC_ID_PREFIX",
    "STATIC_TOKEN_MAX_CHARS",
    "STATIC_TOKEN_MIN_CHARS",
    "TOKEN_PREFIX",
    "ParsedToken",
    "format_token",
    "generate_token",
    "hash_secret",
    "is_static_id",
    "new_static_id",
    "parse_token",
    "static_token_problem",
    "verify_secret",
]

TOKEN_PREFIX: Final = "skr"
_ID_BYTES: Final = 8
_SECRET_BYTES: Final = 32
_SALT_BYTES: Final = 16
_SCHEME: Final = "sha256"
STATIC_ID_PREFIX: Final = "static-"
STATIC_TOKEN_MIN_CHARS: Final = 16
STATIC_TOKEN_MAX_CHARS: Final = 1024
_STATIC_RE: Final = re.compile(r"\A[\x21-\x7e]+\Z")
_TOKEN_RE: Final = re.compile(rf"\A{TOKEN_PREFIX}_([0-9a-f]{{{2 * _ID_BYTES}}})_([A-Za-z0-9_-]{{43}})\Z")


class ParsedToken(NamedTuple):
    """The two parts of a token string."""

    token_id: str
    secret: str


def generate_token() -> ParsedToken:
    """A new random token id and secret; ``format_token`` of them is what the user gets."""
    return ParsedToken(secrets.token_hex(_ID_BYTES), secrets.token_urlsafe(_SECRET_BYTES))


def format_token(parts: ParsedToken) -> str:
    """The token string handed to the user: ``skr_<id>_<secret>``."""
    return f"{TOKEN_PREFIX}_{parts.token_id}_{parts.secret}"


def parse_token(token: str) -> ParsedToken | None:
    """Split a token string into id and secret; ``None`` if it is not of the token shape."""
    m = _TOKEN_RE.match(token)
    return ParsedToken(m.group(1), m.group(2)) if m else None


def _digest(salt: bytes, secret: str) -> str:
    return hashlib.sha256(salt + secret.encode("ascii")).hexdigest()


def hash_secret(secret: str) -> str:
    """``sha256$<salt hex>$<digest hex>`` for a new random salt."""
    salt = secrets.token_bytes(_SALT_BYTES)
    return f"{_SCHEME}${salt.hex()}${_digest(salt, secret)}"


def verify_secret(secret: str, stored: str) -> bool:
    """Whether ``secret`` matches a stored hash (constant-time comparison of the digests)."""
    scheme, _, rest = stored.partition("$")
    salt_hex, _, digest = rest.partition("$")
    if scheme != _SCHEME or not digest:
        return False
    try:
        salt = bytes.fromhex(salt_hex)
        candidate = _digest(salt, secret)
    except (ValueError, UnicodeEncodeError):
        return False
    return hmac.compare_digest(candidate, digest)


def new_static_id() -> str:
    """A random row id for a static token: ``static-<16 hex>``."""
    return f"{STATIC_ID_PREFIX}{secrets.token_hex(_ID_BYTES)}"


def is_static_id(token_id: str) -> bool:
    """Whether a row id is that of a static (operator-chosen) token."""
    return token_id.startswith(STATIC_ID_PREFIX)


def static_token_problem(token: str) -> str | None:
    """Why ``token`` cannot be a static token (module docstring), or None if it can."""
    if not STATIC_TOKEN_MIN_CHARS <= len(token) <= STATIC_TOKEN_MAX_CHARS:
        return f"must be {STATIC_TOKEN_MIN_CHARS}..{STATIC_TOKEN_MAX_CHARS} characters, not {len(token)}"
    if not _STATIC_RE.match(token):
        return "must be printable ASCII without spaces or other whitespace"
    if token.startswith(f"{TOKEN_PREFIX}_"):
        return f"must not start with {TOKEN_PREFIX!r}_ (reserved for generated tokens)"
    return None
