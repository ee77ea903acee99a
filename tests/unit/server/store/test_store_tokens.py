"""server.store.tokens: token shape, salted hashing, constant-time verification."""

from __future__ import annotations

import re

from server.store.tokens import format_token, generate_token, hash_secret, parse_token, verify_secret


def test_tokens_have_a_public_id_and_a_256_bit_secret() -> None:
    parts = generate_token()
    token = format_token(parts)
    assert re.fullmatch(r"skr_[0-9a-f]{16}_[A-Za-z0-9_-]{43}", token)
    assert parse_token(token) == parts
    assert len({generate_token().secret for _ in range(100)}) == 100


def test_parse_refuses_anything_else() -> None:
    good = format_token(generate_token())
    for bad in ["", good + "x", good[:-1], good.replace("skr_", "sk_"), good.upper(), " " + good, good + "\n"]:
        assert parse_token(bad) is None, bad


def test_hash_is_salted_and_is_not_the_secret() -> None:
    secret = generate_token().secret
    a, b = hash_secret(secret), hash_secret(secret)
    assert a != b  # a fresh salt each time
    assert secret not in a and secret not in b
    scheme, salt, digest = a.split("$")
    assert scheme == "sha256" and len(salt) == 32 and len(digest) == 64


def test_verify_accepts_only_the_right_secret() -> None:
    secret = generate_token().secret
    stored = hash_secret(secret)
    assert verify_secret(secret, stored)
    assert not verify_secret(secret[:-1] + ("a" if secret[-1] != "a" else "b"), stored)
    assert not verify_secret("", stored)
    assert not verify_secret(generate_token().secret, stored)


def test_verify_refuses_malformed_stored_hashes() -> None:
    secret = generate_token().secret
    stored = hash_secret(secret)
    for bad in ["", "sha256", "sha256$zz$00", "md5" + stored[6:], stored.replace("$", "", 1), "sha256$$"]:
        assert not verify_secret(secret, bad), bad
    assert not verify_secret("é", stored)
