"""server.settings: environment, .env, validation with the variable named, unsafe combinations."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.settings import Settings, SettingsError, is_loopback_host, load_settings


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    for k in list(os.environ):
        if k.startswith("SKYRING_"):
            monkeypatch.delenv(k)


def test_defaults_are_the_embedded_single_machine_setup() -> None:
    s = load_settings()
    assert (s.host, s.port) == ("127.0.0.1", 8000)
    assert s.database_url == "sqlite:///var/skyring.db"
    assert s.embedded_router and s.zenoh_listen == ["tcp/127.0.0.1:7447"]
    assert s.auth_enabled and s.admin_token is None
    assert (s.stale_after_s, s.lost_after_s) == (1.0, 3.0)


def test_environment_and_env_file(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    env = tmp_path / ".env"
    env.write_text("SKYRING_PORT=9001\nSKYRING_DATABASE_URL=postgresql+psycopg://postgres@127.0.0.1:5432/test\n")
    monkeypatch.setenv("SKYRING_ZENOH_CONNECT", '["tcp/127.0.0.1:7448"]')
    monkeypatch.setenv("SKYRING_ADMIN_TOKEN", "a" * 20)
    s = load_settings(env_file=env)
    assert s.port == 9001
    assert s.database_url.startswith("postgresql+psycopg://")
    assert s.zenoh_connect == ["tcp/127.0.0.1:7448"] and not s.embedded_router
    assert s.admin_token is not None and s.admin_token.get_secret_value() == "a" * 20
    assert "aaaa" not in repr(s)  # the secret is not printed


def test_a_dot_env_in_the_working_directory_is_read_and_the_environment_wins(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.chdir(tmp_path)
    assert load_settings().port == 8000  # no .env here: the defaults
    (tmp_path / ".env").write_text("# the operator's file\nSKYRING_PORT=9123\nSKYRING_STALE_AFTER_S=1.5\nOTHER_APP=1\n")
    s = load_settings()
    assert (s.port, s.stale_after_s) == (9123, 1.5)  # keys of other programs are left alone
    monkeypatch.setenv("SKYRING_PORT", "9200")
    assert load_settings().port == 9200  # the environment wins over the file
    assert load_settings(port=9300).port == 9300  # and flags over both
    named = tmp_path / "other.env"
    named.write_text("SKYRING_STALE_AFTER_S=2.0\n")
    assert load_settings(env_file=named).stale_after_s == 2.0  # a named file replaces ./.env
    (tmp_path / ".env").write_text("SKYRING_PROT=9123\n")  # misspelt: refused, named
    with pytest.raises(SettingsError, match=r"^SKYRING_PROT: Extra inputs are not permitted$"):
        load_settings()


@pytest.mark.parametrize(
    ("env", "message"),
    [
        ({"SKYRING_PORT": "70000"}, "SKYRING_PORT: Input should be less than or equal to 65535"),
        ({"SKYRING_STALE_AFTER_S": "nan"}, "SKYRING_STALE_AFTER_S"),
        ({"SKYRING_LOST_AFTER_S": "0.5"}, "lost_after_s (0.5) must be greater than stale_after_s (1.0)"),
        ({"SKYRING_DATABASE_URL": "mysql://x/y"}, "SKYRING_DATABASE_URL: unsupported database URL scheme 'mysql'"),
        ({"SKYRING_ZENOH_CONNECT": '["udp/nowhere"]'}, "SKYRING_ZENOH_CONNECT"),
        ({"SKYRING_KEY_PREFIX": "Bad/Prefix"}, "SKYRING_KEY_PREFIX"),
        ({"SKYRING_ADMIN_TOKEN": "short"}, "admin_token must be at least 16 characters"),
        (
            {"SKYRING_HOST": "0.0.0.0", "SKYRING_AUTH_ENABLED": "false"},
            "refusing to bind '0.0.0.0' with auth_enabled=false",
        ),
        ({"SKYRING_WS_MAX_RATE_HZ": "50"}, "SKYRING_WS_MAX_RATE_HZ"),
        ({"SKYRING_BOGUS": "1"}, "bogus"),
    ],
)
def test_invalid_configuration_names_the_variable(
    monkeypatch: pytest.MonkeyPatch, env: dict[str, str], message: str
) -> None:
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    if "SKYRING_BOGUS" in env:  # unknown keys only matter in an env file or as overrides
        with pytest.raises(SettingsError, match="SKYRING_BOGUS: Extra inputs are not permitted"):
            load_settings(bogus=1)
        return
    with pytest.raises(SettingsError) as e:
        load_settings()
    assert message in str(e.value)


def test_loopback_without_auth_is_allowed() -> None:
    s = load_settings(auth_enabled=False, host="::1")
    assert not s.auth_enabled
    assert is_loopback_host("127.0.0.5") and is_loopback_host("localhost") and not is_loopback_host("10.0.0.1")


def test_settings_are_frozen() -> None:
    s = Settings()
    with pytest.raises(Exception, match="frozen"):
        s.port = 1  # type: ignore[misc]


def test_router_endpoints_beyond_this_machine_are_named_and_warned_about(
    caplog: pytest.LogCaptureFixture, tmp_path: Path
) -> None:
    listen = ["tcp/127.0.0.1:7447", "tcp/0.0.0.0:7448", "tcp/[::1]:7449", "udp/10.1.2.3:7450",
              "unixsock-stream/" + str(tmp_path / "z.sock"), "tcp/localhost:7451"]  # fmt: skip
    s = load_settings(zenoh_listen=listen)
    assert s.exposed_zenoh_listen == ["tcp/0.0.0.0:7448", "udp/10.1.2.3:7450"]
    assert load_settings().exposed_zenoh_listen == []  # the default: loopback only
    assert load_settings(zenoh_listen=listen, zenoh_connect=["tcp/10.0.0.1:7447"]).exposed_zenoh_listen == []

    from server.station import Station

    with caplog.at_level("WARNING", logger="skyring.server"):
        Station(s, version="test")._zenoh_config()
    warned = [r.getMessage() for r in caplog.records if "authenticates no one" in r.getMessage()]
    assert [w.split(" listens on ")[1].split(",")[0] for w in warned] == ["tcp/0.0.0.0:7448", "udp/10.1.2.3:7450"]
