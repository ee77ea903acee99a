"""Every ``skyring serve`` setting, given a malformed value in the environment or an env file, is
refused with a SettingsError whose one line starts with the variable's name (server.settings)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from server.settings import Settings, SettingsError, load_settings

MALFORMED: dict[str, str] = {
    "host": "",
    "port": "eighty",
    "database_url": "not-a-url",
    "zenoh_connect": "tcp/zenoh:7447",  # not a JSON list
    "zenoh_listen": "[tcp/127.0.0.1:7447]",  # not JSON either
    "zenoh_config_file": "/nonexistent/zenoh.json5",
    "key_prefix": "Bad/Prefix",
    "auth_enabled": "maybe",
    "admin_token": "short",
    "stale_after_s": "soon",
    "lost_after_s": "-1",
    "command_timeout_s": "inf",
    "command_attempts": "1.5",
    "separation_horizontal_m": "0",
    "separation_vertical_m": "nan",
    "live_uavs_per_tick": "0",
    "fleet_admit_tokenless": "sometimes",
    "plausibility_gate": "perhaps",
    "ingest_process": "perhaps",
    "writer_batch_size": "0",
    "writer_max_delay_s": "later",
    "writer_queue_size": "5",
    "ws_max_rate_hz": "11",
    "ws_queue_size": "0",
    "ws_max_message_bytes": "100",
    "ws_compression": "2",
    "web_dir": "/nonexistent/skyring-web",
    "zenoh_auth": "maybe",
    "zenoh_credentials_file": "/nonexistent/skyring-bus.json",
    "zenoh_acl_file": "/nonexistent/skyring-acl.json",
    "zenoh_storage_credentials_file": "/nonexistent/skyring-storage.json",
}
"""One malformed value per field (a new setting without one here fails the first test)."""


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    for k in list(os.environ):
        if k.startswith("SKYRING_"):
            monkeypatch.delenv(k)
    monkeypatch.chdir(tmp_path)  # no ./.env of the developer's


def test_every_setting_has_a_malformed_value_here() -> None:
    assert set(MALFORMED) == set(Settings.model_fields)


@pytest.mark.parametrize("source", ["environment", "env file"])
@pytest.mark.parametrize("field", sorted(MALFORMED))
def test_a_malformed_value_is_refused_naming_its_variable(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, field: str, source: str
) -> None:
    var = f"SKYRING_{field.upper()}"
    env_file = None
    if source == "environment":
        monkeypatch.setenv(var, MALFORMED[field])
    else:
        env_file = tmp_path / "deploy.env"
        env_file.write_text(f"{var}='{MALFORMED[field]}'\n")
    with pytest.raises(SettingsError) as e:
        load_settings(env_file)
    message = str(e.value)
    assert message.startswith(f"{var}: ") and "\n" not in message, message
    assert len(message) > len(var) + 10, message  # and why


def test_a_list_not_written_in_json_says_how_to_write_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SKYRING_ZENOH_LISTEN", "tcp/0.0.0.0:7447")
    with pytest.raises(SettingsError, match=r'^SKYRING_ZENOH_LISTEN: expected a JSON list such as \["tcp/127'):
        load_settings()
    monkeypatch.setenv("SKYRING_ZENOH_LISTEN", '["tcp/0.0.0.0:7447"]')
    assert load_settings().zenoh_listen == ["tcp/0.0.0.0:7447"]  # the same value, written as JSON


def test_a_zenoh_config_file_must_be_one_zenoh_can_read(tmp_path: Path) -> None:
    good = tmp_path / "zenoh.json5"
    good.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7447"] } }\n')
    assert load_settings(zenoh_config_file=good).zenoh_config_file == good
    bad = tmp_path / "zenoh.txt"
    bad.write_text("mode=client\n")
    with pytest.raises(SettingsError, match=r"^SKYRING_ZENOH_CONFIG_FILE: Zenoh config file .*zenoh.txt"):
        load_settings(zenoh_config_file=bad)


def test_refused_combinations_name_a_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(SettingsError, match=r"^SKYRING_LOST_AFTER_S: lost_after_s \(2.0\) must be greater"):
        load_settings(stale_after_s=2.0, lost_after_s=2.0)
    with pytest.raises(SettingsError, match=r"^SKYRING_AUTH_ENABLED: refusing to bind '10.0.0.1'"):
        load_settings(host="10.0.0.1", auth_enabled=False)
