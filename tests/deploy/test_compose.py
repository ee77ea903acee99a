"""The docker-compose deployment, checked without a container engine (docs/operations.md).

``docker-compose config`` (Debian's docker-compose 1.29; ``.ci/run`` installs it) validates the
file and resolves it with ``.env.example``; the resolved services are then read with PyYAML and
checked against the code: the server's settings pass ``server.settings`` validation, its Zenoh
endpoint is where the router's config (parsed by ``zenoh.Config``) listens, the agent and target
commands parse as ``skyring`` commands, the healthchecks hit real routes, scaled agents get
distinct UAV ids, the image's final stage is not root, and no secret is written in a file.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import shlex
import shutil
import subprocess
import tomllib
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest
import yaml
import zenoh

from protocol.zenoh_config import endpoint_address
from server.settings import Settings, load_settings
from skyring.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"
ENV_EXAMPLE = ROOT / ".env.example"
DOCKERFILE = ROOT / "Dockerfile"
COMPOSE_BIN = shutil.which("docker-compose")

if COMPOSE_BIN is None and os.environ.get("SKYRING_REQUIRE_COMPOSE") == "1":
    pytest.fail("docker-compose is not installed but SKYRING_REQUIRE_COMPOSE=1 (.ci/run installs it)")
pytestmark = [
    pytest.mark.timeout(120),
    pytest.mark.skipif(COMPOSE_BIN is None, reason="docker-compose is not installed (apt-get install docker-compose)"),
]
SECRET_NAME = re.compile(r"PASSWORD|TOKEN|SECRET|PRIVATE_KEY", re.IGNORECASE)


def _compose(*args: str, env_file: Path = ENV_EXAMPLE, file: Path = COMPOSE) -> subprocess.CompletedProcess[str]:
    """``docker-compose -f FILE --env-file ENV ARGS`` with no compose variable from this shell."""
    assert COMPOSE_BIN is not None
    names = {line.split("=", 1)[0] for line in ENV_EXAMPLE.read_text().splitlines() if "=" in line}
    env = {k: v for k, v in os.environ.items() if k not in names and not k.startswith("COMPOSE_")}
    cmd = [COMPOSE_BIN, "-f", str(file), "--project-directory", str(ROOT), "--env-file", str(env_file), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env, cwd=ROOT)


@pytest.fixture(scope="module")
def services() -> dict[str, Any]:
    r = _compose("config")
    assert r.returncode == 0, r.stderr
    resolved: dict[str, Any] = yaml.safe_load(r.stdout)
    return dict(resolved["services"])


def _env_lines(path: Path) -> dict[str, str]:
    out = {}
    for line in path.read_text().splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            key, _, value = line.partition("=")
            out[key.strip()] = value.strip()
    return out


def _required_variables() -> list[str]:
    return sorted(set(re.findall(r"\$\{(\w+):\?", COMPOSE.read_text())))


def test_the_file_is_valid_with_the_example_env() -> None:
    r = _compose("config", "-q")
    assert r.returncode == 0 and r.stderr.strip() == "", r.stderr


@pytest.mark.parametrize("variable", _required_variables())
def test_a_missing_required_variable_is_refused_by_name(tmp_path: Path, variable: str) -> None:
    env = tmp_path / "partial.env"
    env.write_text("".join(f"{k}={v}\n" for k, v in _env_lines(ENV_EXAMPLE).items() if k != variable))
    r = _compose("config", "-q", env_file=env)
    assert r.returncode != 0 and variable in r.stderr, r.stderr


def test_the_required_variables_are_the_secrets() -> None:
    assert _required_variables() == ["POSTGRES_PASSWORD", "SKYRING_ADMIN_TOKEN"]


def test_a_misspelt_key_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "docker-compose.yml"
    bad.write_text(COMPOSE.read_text().replace("    healthcheck:", "    healthchek:", 1))
    r = _compose("config", "-q", file=bad)
    assert r.returncode != 0 and "healthchek" in r.stderr, r.stderr


def _server_settings(services: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Settings:
    """The server service's SKYRING_* environment through the same parsing as the environment's."""
    for k in list(os.environ):
        if k.startswith("SKYRING_"):
            monkeypatch.delenv(k)
    env = services["server"]["environment"]
    assert env and all(k.startswith("SKYRING_") for k in env), env
    (tmp_path / "server.env").write_text("".join(f"{k}={json.dumps(str(v))}\n" for k, v in env.items()))
    return load_settings(tmp_path / "server.env")


def test_every_server_setting_passes_validation(
    services: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    s = _server_settings(services, tmp_path, monkeypatch)
    assert s.host == "0.0.0.0" and s.auth_enabled and s.admin_token is not None
    assert not s.embedded_router and s.zenoh_connect, "the server must join the zenoh service in client mode"
    url = urlsplit(s.database_url)
    assert url.scheme == "postgresql+psycopg" and url.hostname == "db" and url.port == 5432
    db_env = services["db"]["environment"]
    assert (url.username, url.password, url.path) == (
        db_env["POSTGRES_USER"],
        db_env["POSTGRES_PASSWORD"],
        "/" + db_env["POSTGRES_DB"],
    )
    assert services["server"]["depends_on"]["db"]["condition"] == "service_healthy"


def test_the_example_env_holds_only_real_skyring_settings(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``skyring serve`` reads ./.env too: a SKYRING_* key there that is no setting would stop it."""
    for k in list(os.environ):
        if k.startswith("SKYRING_"):
            monkeypatch.delenv(k)
    assert load_settings(ENV_EXAMPLE).admin_token is not None


def _router(services: dict[str, Any]) -> tuple[str, zenoh.Config]:
    """The zenoh service's name and its config file (mounted read-only), parsed by Zenoh."""
    name, svc = next((n, s) for n, s in services.items() if s["image"].startswith("eclipse/zenoh:"))
    command = svc["command"]
    target = command[command.index("-c") + 1]
    mounts = [v.split(":") for v in svc["volumes"]]
    source = next(m[0] for m in mounts if m[1] == target)
    assert next(m for m in mounts if m[1] == target)[2:] == ["ro"], "mount the router config read-only"
    return name, zenoh.Config.from_file(source)


def test_the_router_image_is_the_zenoh_python_version(services: dict[str, Any]) -> None:
    installed = importlib.metadata.version("eclipse-zenoh")
    name, _ = _router(services)
    assert services[name]["image"] == f"eclipse/zenoh:{installed}"
    assert all(s["build"]["args"]["ZENOH_VERSION"] == installed for s in services.values() if "build" in s)
    assert f"ARG ZENOH_VERSION={installed}\n" in DOCKERFILE.read_text()


def _listen_ports(config: zenoh.Config) -> set[tuple[str, int]]:
    out = set()
    for ep in json.loads(config.get_json("listen/endpoints")):
        address = endpoint_address(ep)
        assert address is not None and address[1] in ("0.0.0.0", "::"), f"{ep}: other containers cannot reach it"
        out.add((address[0], address[2]))
    return out


def _reaches_router(endpoint: str, router_name: str, config: zenoh.Config) -> bool:
    address = endpoint_address(endpoint)
    return address is not None and address[1] == router_name and (address[0], address[2]) in _listen_ports(config)


def test_the_server_connects_where_the_router_listens(
    services: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    name, config = _router(services)
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is True  # peers learn each other (DESIGN §4)
    settings = _server_settings(services, tmp_path, monkeypatch)
    assert settings.zenoh_connect and all(_reaches_router(ep, name, config) for ep in settings.zenoh_connect)
    assert "zenoh" in services["server"]["depends_on"]


def _skyring_argv(service: dict[str, Any], hostname: str = "0123456789ab") -> list[str]:
    """The argv after ``skyring`` that the service runs (through ``sh -c`` for the agents)."""
    if service.get("entrypoint") is None:
        return list(service["command"])
    assert service["entrypoint"] == ["/bin/sh", "-c"]
    script = service["command"][0].replace("$$", "$")  # compose's escape, as the container sees it
    for var, value in service["environment"].items():
        script = script.replace(f"${{{var}}}", str(value))
    argv = shlex.split(script.replace("$(hostname)", hostname))
    assert argv[:2] == ["exec", "skyring"], script
    assert "$" not in " ".join(argv), f"unexpanded variable in {script!r}"
    return argv[2:]


@pytest.mark.parametrize("service", ["agent", "target"])
def test_agents_and_the_target_are_peers_of_the_router(services: dict[str, Any], service: str) -> None:
    name, config = _router(services)
    args = build_parser().parse_args(_skyring_argv(services[service]))
    assert args.command == service and args.mode in (None, "peer") and args.zenoh_config is None
    assert args.connect and all(_reaches_router(ep, name, config) for ep in args.connect)
    assert args.listen and all(endpoint_address(ep)[1] == "0.0.0.0" for ep in args.listen)  # type: ignore[index]


def test_scaled_agents_fly_distinct_uavs(services: dict[str, Any]) -> None:
    from skyring.agent_cli import build_vehicles

    agent = services["agent"]
    assert "container_name" not in agent and "ports" not in agent, "--scale agent=N needs neither"
    hostnames = ["0123456789ab", "ba9876543210", "3f4e2a1b9c0d"]  # Docker's default: the container id
    fleets = [{v.uav_id for v in build_vehicles(build_parser().parse_args(_skyring_argv(agent, h)))} for h in hostnames]
    assert all(len(f) == int(agent["environment"]["AGENT_UAVS"]) for f in fleets)
    assert len(set().union(*fleets)) == sum(len(f) for f in fleets), fleets


def test_the_healthchecks_hit_real_routes(
    services: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from server.app import create_app

    settings = _server_settings(services, tmp_path, monkeypatch)
    test = services["server"]["healthcheck"]["test"]
    assert test[:3] == ["CMD", "python", "-c"]
    url = urlsplit(re.findall(r"http://[^'\"]+", test[3])[0])
    paths = create_app(settings).openapi()["paths"]  # the routes the app serves
    assert url.path == "/readyz" and "get" in paths[url.path], sorted(paths)
    assert url.port == settings.port and url.hostname == "127.0.0.1"

    db = services["db"]
    check = db["healthcheck"]["test"]
    assert check[:2] == ["CMD", "pg_isready"]
    assert check[check.index("-U") + 1] == db["environment"]["POSTGRES_USER"]
    assert check[check.index("-d") + 1] == db["environment"]["POSTGRES_DB"]
    assert any(v.endswith(":/var/lib/postgresql/data:rw") and not v.startswith("/") for v in db["volumes"])


def _stages(dockerfile: str) -> list[tuple[str, str, list[str]]]:
    """``(base image, stage name, instructions)`` of each stage, continuation lines joined."""
    text = re.sub(r"\\\n\s*", " ", dockerfile)
    stages: list[tuple[str, str, list[str]]] = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.upper().startswith("FROM "):
            parts = line.split()
            stages.append((parts[1], parts[3] if len(parts) > 3 and parts[2].upper() == "AS" else "", []))
        elif stages:
            stages[-1][2].append(line)
    return stages


def test_the_image_is_multi_stage_slim_and_not_root() -> None:
    text = DOCKERFILE.read_text()
    stages = _stages(text)
    assert len(stages) >= 2
    base, _, final = stages[-1]
    slim = re.search(r"ARG PYTHON_IMAGE=(\S+)", text)
    assert slim is not None and base == "${PYTHON_IMAGE}" and "slim" in slim.group(1)
    users = [i.split()[1] for i in final if i.upper().startswith("USER ")]
    assert users and users[-1].split(":")[0] not in ("root", "0"), users
    assert 'ENTRYPOINT ["skyring"]' in final
    assert not any(re.search(r"\b(gcc|build-essential|apt-get install)\b", i) for i in final)
    assert all(i.split()[0].upper() != "COPY" or "--from=" in i for i in final), "the runtime takes only built stages"
    if (ROOT / "web" / "package.json").is_file():  # the dashboard: built in a stage of its own
        assert any(any("npm" in i for i in ins) for _, _, ins in stages[:-1]), "web/ exists: build it in a stage"


def test_the_image_gets_every_package_and_no_local_state() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    packages = {p.rstrip("*") for p in project["tool"]["setuptools"]["packages"]["find"]["include"]}
    copied = set(re.findall(r"^COPY (?!--from)(\S+)", DOCKERFILE.read_text(), re.MULTILINE))
    copied |= {f for line in re.findall(r"^COPY (.+) \./$", DOCKERFILE.read_text(), re.MULTILINE) for f in line.split()}
    build = {"pyproject.toml", project["project"]["readme"]}
    if (ROOT / "setup.py").is_file():  # the compiled judge's build (protocol/_judge.c)
        build.add("setup.py")
    assert packages | build <= copied, copied
    ignored = {line.strip() for line in (ROOT / ".dockerignore").read_text().splitlines()}
    assert {".env", ".git", ".venv"} <= ignored and not (copied & ignored)


def test_no_secret_is_written_in_a_committed_file() -> None:
    compose = yaml.safe_load(COMPOSE.read_text())
    for name, svc in compose["services"].items():
        for key, value in (svc.get("environment") or {}).items():
            if SECRET_NAME.search(key):
                assert re.fullmatch(r"\$\{\w+:\?[^}]*\}", str(value)), f"{name}.{key} must be ${{VAR:?...}}"
            for user_info in re.findall(r"://([^@/\s]+)@", str(value)):
                password = user_info.partition(":")[2]
                assert not password or re.fullmatch(r"\$\{\w+:\?[^}]*\}", password), f"{name}.{key}"
    for key, value in _env_lines(ENV_EXAMPLE).items():
        if SECRET_NAME.search(key):
            assert value.startswith("change-me"), f".env.example: {key} must be a change-me placeholder"
    for line in DOCKERFILE.read_text().splitlines():
        assert not (re.match(r"\s*(ENV|ARG)\b", line) and SECRET_NAME.search(line)), line
    for config in (ROOT / "deploy").rglob("*.json5"):
        assert "BEGIN" not in config.read_text(), f"{config}: certificates and keys are mounted, never committed"
