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
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from typing import Final, NamedTuple

__all__ = [
    "TOKEN_PREFIX",
    "ParsedToken",
    "format_token",
    "generate_token",
    "hash_secret",
    "parse_token",
    "verify_secret",
]

TOKEN_PREFIX: Final = "skr"
_ID_BYTES: Final = 8
_SECRET_BYTES: Final = 32
_SALT_BYTES: Final = 16
_SCHEME: Final = "sha256"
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
