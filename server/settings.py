"""Ground-station settings (issue "Ground station", DESIGN §4–§6), from the environment.

Every field reads ``SKYRING_<NAME>`` from the environment, else from an env file (the one named,
or ``./.env`` when there is one; only its ``SKYRING_*`` keys — it may hold other programs'
settings — and a misspelt one is refused like an unknown variable); build the
settings in the app factory — never at import time — with :func:`load_settings`. Values are
validated at start, so a service never runs half-configured: non-finite or impossible numbers,
unsupported database URLs, malformed Zenoh endpoints, list settings not written as JSON lists
and Zenoh config files that are missing or unreadable are refused with the reason, and so are
unsafe combinations such as binding a non-loopback address with authentication disabled, and
bus credentials or ACL files that are missing or readable by others (docs/operations.md). Every
refusal is a :class:`SettingsError` whose one-line message starts with the variable's name.
"""

from __future__ import annotations

import ipaddress
import json
import math
import re
from pathlib import Path
from typing import Any, Final, get_origin

from pydantic import Field, SecretStr, ValidationError, field_validator, model_validator
from pydantic.fields import FieldInfo
from pydantic_core import InitErrorDetails, PydanticCustomError
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict
from pydantic_settings import SettingsError as SourceError

from protocol import validate_endpoint, validate_prefix
from protocol.bus_auth import check_private_file, load_credentials
from protocol.errors import one_line
from protocol.zenoh_config import build_config, endpoint_address
from server.store.db import normalize_url

__all__ = ["Settings", "SettingsError", "is_loopback_host", "load_settings"]

DEFAULT_DATABASE_URL = "sqlite:///var/skyring.db"
DEFAULT_ROUTER_LISTEN = "tcp/127.0.0.1:7447"


class SettingsError(ValueError):
    """Invalid configuration; the message names the variable and the reason."""


def is_loopback_host(host: str) -> bool:
    """True for ``localhost`` and loopback IP literals (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _refused(field: str, message: str) -> ValidationError:
    """A refused combination, reported on ``field`` so that the error names its variable."""
    details = InitErrorDetails(type=PydanticCustomError("combination", message), loc=(field,), input=None)
    return ValidationError.from_exception_data("Settings", [details])


class _OwnKeysOnly(PydanticBaseSettingsSource):
    """An env-file source that passes on only the settings' fields and ``SKYRING_*`` keys (with
    ``extra="forbid"`` the stock one refuses any other key of the file)."""

    def __init__(self, inner: PydanticBaseSettingsSource, prefix: str) -> None:
        super().__init__(inner.settings_cls)
        self.inner, self.prefix = inner, prefix.lower()

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:
        return self.inner.get_field_value(field, field_name)

    def __call__(self) -> dict[str, Any]:
        fields = self.settings_cls.model_fields
        return {k: v for k, v in self.inner().items() if k in fields or k.lower().startswith(self.prefix)}


class Settings(BaseSettings):
    """All knobs of ``skyring serve`` (units in the names; wall-clock seconds unless stated)."""

    model_config = SettingsConfigDict(env_prefix="SKYRING_", extra="forbid", frozen=True, validate_default=True)

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        """Flags, then the environment, then the env file's own keys (module docstring)."""
        return init_settings, env_settings, _OwnKeysOnly(dotenv_settings, "SKYRING_"), file_secret_settings

    host: str = Field("127.0.0.1", min_length=1, description="HTTP bind address")
    port: int = Field(8000, ge=1, le=65535)
    database_url: str = Field(DEFAULT_DATABASE_URL, description="sqlite:///PATH or postgresql+psycopg://...")
    zenoh_connect: list[str] = Field(
        default_factory=list, description="join these routers instead of embedding one", examples=[["tcp/zenoh:7447"]]
    )
    zenoh_listen: list[str] = Field(
        default_factory=lambda: [DEFAULT_ROUTER_LISTEN],
        description="embedded router",
        examples=[[DEFAULT_ROUTER_LISTEN]],
    )
    zenoh_config_file: Path | None = None
    zenoh_auth: bool = Field(True, description="authenticate the bus (false: anyone may publish; a warning is logged)")
    zenoh_credentials_file: Path | None = Field(
        None, description="this station's bus credentials (protocol.bus_auth, mode 0600); embedded: a router identity"
    )
    zenoh_acl_file: Path | None = Field(None, description="the fleet's access-control list (mode 0600)")
    zenoh_storage_credentials_file: Path | None = Field(
        None, description="the storage worker's bus credentials (mode 0600; default: the station's)"
    )
    key_prefix: str = "skyring"
    auth_enabled: bool = True
    admin_token: SecretStr | None = Field(None, description="first admin token; created and printed once if unset")
    stale_after_s: float = Field(1.0, gt=0, le=3600)
    lost_after_s: float = Field(3.0, gt=0, le=3600)
    command_timeout_s: float = Field(2.0, gt=0, le=60)
    command_attempts: int = Field(3, ge=1, le=10)
    separation_horizontal_m: float = Field(50.0, gt=0, le=10_000)
    separation_vertical_m: float = Field(30.0, gt=0, le=10_000)
    live_uavs_per_tick: int = Field(
        500,
        ge=1,
        le=1_000_000,
        description="UAVs whose missions' live metrics one manager tick updates at most, in turn (docs/operations.md)",
    )
    plausibility_gate: bool = Field(
        True,
        description="quarantine implausible UAV states (docs/plausibility.md); false believes every state "
        "and logs a warning: only to measure the gate's cost (bench/pipeline.py --gate-off)",
    )
    fleet_admit_tokenless: bool = Field(
        False,
        description="list and command UAVs heard only through their states, without a liveliness token "
        "(scripted test fleets; agents declare tokens)",
    )
    ingest_process: bool = Field(True, description="store telemetry in a separate process (server.ingest.worker)")
    writer_batch_size: int = Field(
        10_000, ge=1, le=100_000, description="rows per transaction at most (a batch ends after writer_max_delay_s too)"
    )
    writer_max_delay_s: float = Field(0.2, gt=0, le=10)
    writer_queue_size: int = Field(100_000, ge=10, le=10_000_000)
    ws_max_rate_hz: float = Field(10.0, gt=0, le=10, description="frames per second per client, at most 10")
    ws_queue_size: int = Field(256, ge=1, le=100_000)
    ws_max_message_bytes: int = Field(64 * 1024, ge=256, le=16 * 1024 * 1024)
    web_dir: Path | None = Field(
        None,
        description="folder of the built console (index.html, assets/); default: web/dist of the source checkout",
    )
    ws_compression: bool = Field(
        False,
        description="permessage-deflate on WebSocket frames: a few times fewer bytes for remote clients, "
        "but ~10 ms of CPU per MB of frames (a 2000-UAV state frame is ~0.7 MB, 10 of them a second per client)",
    )

    @field_validator("*", mode="after")
    @classmethod
    def _finite(cls, v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError("must be a finite number")
        return v

    @field_validator("web_dir")
    @classmethod
    def _web_dir(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_dir():
            raise ValueError(f"{v} is not a folder (the built console: web/dist after `make run`)")
        return v

    @field_validator("database_url")
    @classmethod
    def _db_url(cls, v: str) -> str:
        normalize_url(v)  # raises ValueError naming the problem
        return v

    @field_validator("zenoh_connect")
    @classmethod
    def _connect(cls, v: list[str]) -> list[str]:
        return [validate_endpoint(e) for e in v]

    @field_validator("zenoh_listen")
    @classmethod
    def _listen(cls, v: list[str]) -> list[str]:
        return [validate_endpoint(e, listen=True) for e in v]

    @field_validator("zenoh_config_file")
    @classmethod
    def _zenoh_file(cls, v: Path | None) -> Path | None:
        if v is not None:
            build_config(config_file=v)  # raises ValueError: missing, or a file Zenoh cannot parse
        return v

    @field_validator("zenoh_credentials_file", "zenoh_storage_credentials_file")
    @classmethod
    def _credentials(cls, v: Path | None) -> Path | None:
        if v is not None:
            load_credentials(v)  # raises ValueError: missing, readable by others, malformed
        return v

    @field_validator("zenoh_acl_file")
    @classmethod
    def _acl(cls, v: Path | None) -> Path | None:
        if v is not None:
            check_private_file(v, what="ACL file")
        return v

    @field_validator("key_prefix")
    @classmethod
    def _prefix(cls, v: str) -> str:
        return validate_prefix(v)

    @model_validator(mode="after")
    def _combinations(self) -> Settings:
        if self.lost_after_s <= self.stale_after_s:
            raise _refused(
                "lost_after_s",
                f"lost_after_s ({self.lost_after_s}) must be greater than stale_after_s ({self.stale_after_s})",
            )
        if not self.auth_enabled and not is_loopback_host(self.host):
            raise _refused(
                "auth_enabled",
                f"refusing to bind {self.host!r} with auth_enabled=false: anyone on the network could "
                "command the fleet; bind 127.0.0.1 or enable auth",
            )
        if (self.zenoh_acl_file or self.zenoh_storage_credentials_file) and self.zenoh_credentials_file is None:
            raise _refused("zenoh_credentials_file", "an ACL or storage credentials file needs the station's own")
        if self.admin_token is not None and len(self.admin_token.get_secret_value()) < 16:
            raise _refused("admin_token", "admin_token must be at least 16 characters")
        return self

    @property
    def exposed_zenoh_listen(self) -> list[str]:
        """The embedded router's endpoints reachable from other machines (not loopback, not a
        socket path): Zenoh authenticates no one here, so whoever reaches them can publish UAV
        states and command the agents (docs/operations.md)."""
        if not self.embedded_router:
            return []
        return [e for e in self.zenoh_listen if (a := endpoint_address(e)) is not None and not is_loopback_host(a[1])]

    @property
    def bus_credentials_problem(self) -> str | None:
        """Why the station cannot open an authenticated bus, or None (checked at start, not at
        parse time: a deployment may give the file by flag). An embedded router without a file
        issues per-run credentials for the station's own storage worker only."""
        if self.zenoh_auth and self.zenoh_credentials_file is None and not self.embedded_router:
            return (
                "SKYRING_ZENOH_CREDENTIALS_FILE: joining a router with SKYRING_ZENOH_AUTH on needs this "
                "station's credentials file (docs/operations.md, bus security), or SKYRING_ZENOH_AUTH=false"
            )
        return None

    @property
    def embedded_router(self) -> bool:
        """True when the server opens its own Zenoh router (no SKYRING_ZENOH_CONNECT)."""
        return not self.zenoh_connect and self.zenoh_config_file is None


DEFAULT_ENV_FILE: Final = Path(".env")
"""Read when no env file is named and it exists (in the working directory)."""


def load_settings(env_file: Path | None = None, **overrides: Any) -> Settings:
    """Settings from explicit overrides, the environment, then ``env_file`` (default ``./.env``
    when there is one), in that order of precedence; SettingsError if invalid."""
    if env_file is None and DEFAULT_ENV_FILE.is_file():
        env_file = DEFAULT_ENV_FILE
    try:
        return Settings(_env_file=env_file, **overrides)
    except SourceError as e:
        raise SettingsError(_undecodable(e)) from None
    except ValidationError as e:
        raise SettingsError(one_line(e, label=_variable)) from None


def _variable(name: str) -> str:
    """The ``SKYRING_*`` variable of a field's name or an env file's own (prefixed) key; ``settings``
    for an error of the whole object."""
    upper = name.upper()
    return "settings" if not name else upper if upper.startswith("SKYRING_") else f"SKYRING_{upper}"


def _undecodable(error: SourceError) -> str:
    """The one-line reason for a value pydantic-settings could not decode before validation: a
    list (or other complex) setting, such as ``SKYRING_ZENOH_LISTEN``, must be written in JSON."""
    found = re.search(r'field "(\w+)"', str(error))
    if found is None or found.group(1) not in Settings.model_fields:
        return f"settings: {error}"
    name = found.group(1)
    field = Settings.model_fields[name]
    kind = "list" if get_origin(field.annotation) is list else "value"
    expected = f"a JSON {kind} such as {json.dumps(field.examples[0])}" if field.examples else f"a JSON {kind}"
    cause = error.__cause__
    why = f" ({cause.msg} at column {cause.colno})" if isinstance(cause, json.JSONDecodeError) else ""
    return f"SKYRING_{name.upper()}: expected {expected}, got text that is not JSON{why}"
