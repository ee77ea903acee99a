"""server.store.tokens: token shape, salted hashing, constant-time verification, static tokens."""

from __future__ import annotations

import re

import pytest

from server.store.tokens import (
    format_token,
    generate_token,
    hash_secret,
    is_static_id,
    new_static_id,
    parse_token,
    static_token_problem,
    verify_secret,
)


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


@pytest.mark.parametrize(
    ("token", "problem"),
    [
        ("x" * 15, "16..1024 characters, not 15"),
        ("x" * 1025, "16..1024 characters, not 1025"),
        ("correct horse battery staple", "printable ASCII without spaces"),
        ("tab\tseparated-token-x", "printable ASCII without spaces"),
        ("ünicode-token-123456", "printable ASCII without spaces"),
        ("skr_my-own-admin-token", "must not start with 'skr'_"),
    ],
)
def test_static_tokens_are_long_printable_ascii_and_not_skr(token: str, problem: str) -> None:
    found = static_token_problem(token)
    assert found is not None and problem in found


def test_static_token_shapes_accepted_and_ids_unrelated() -> None:
    assert static_token_problem("x" * 16) is None
    assert static_token_problem("Op3rator!Chosen#Token~" * 3) is None
    assert static_token_problem(format_token(generate_token())) is not None  # generated shape is reserved
    a, b = new_static_id(), new_static_id()
    assert a != b and is_static_id(a) and re.fullmatch(r"static-[0-9a-f]{16}", a)
    assert len(a) <= 32  # api_tokens.id is String(32)
    assert not is_static_id(generate_token().token_id)
