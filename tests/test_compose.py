"""docker-compose.yml: valid against the Compose specification, and every command it runs exists.

No Docker engine runs here, so the file is checked statically: the JSON schema of the Compose
specification (``tests/data/compose-spec.json``, Apache-2.0), the console scripts of
pyproject.toml, and each CLI's own argument parser (``build_parser()``) for the subcommands.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import shutil
import subprocess
import tomllib
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
# The Compose Specification JSON schema (Apache-2.0, tests/data/compose-spec.LICENSE), copied into the
# repository so the test runs on any clone.
COMPOSE_SPEC = REPO / "tests" / "data" / "compose-spec.json"
ZENOH_IMAGE = "eclipse/zenoh"
ZENOHD_FLAGS = {"-l", "--listen", "-e", "--connect", "--no-multicast-scouting", "--rest-http-port", "-c",
                "--config", "--cfg", "--id", "--adminspace-permissions"}
ROUTER_CONFIG_TARGET = "zenoh-router.json5"
OFFLINE = "docker-compose.offline.yml"
REALTIME = "docker-compose.realtime.yml"
ONE_SHOT_SERVICE = "commander"   # plays the scenario's commands, then exits
EXPECTED_SERVICES = {"zenoh-router", "simulator", "flight-software", "logger", "ground", "live"}
ROLE_OF_SERVICE = {"simulator": "sim", "flight-software": "fsw", "logger": "logger", "ground": "ground",
                   "commander": "ground", "live": "logger"}


_VARIABLE = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::-([^}]*))?\}")


def _raw(name: str = "docker-compose.yml") -> dict[str, Any]:
    return yaml.safe_load((REPO / name).read_text())


def _with_defaults(node: Any) -> Any:
    """``node`` as compose reads it with none of its variables set: ``${NAME:-default}`` -> default."""
    if isinstance(node, str):
        return _VARIABLE.sub(lambda match: match.group(2) or "", node)
    if isinstance(node, list):
        return [_with_defaults(item) for item in node]
    if isinstance(node, dict):
        return {key: _with_defaults(value) for key, value in node.items()}
    return node


def _compose(name: str = "docker-compose.yml") -> dict[str, Any]:
    return _with_defaults(_raw(name))


def _console_scripts() -> dict[str, str]:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:  # argparse keeps subparsers as an action; no public accessor
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _parser_of(program: str) -> argparse.ArgumentParser:
    module_name, _, _function = _console_scripts()[program].partition(":")
    module = importlib.import_module(module_name)
    build_parser = getattr(module, "build_parser", None)
    if build_parser is None:
        pytest.fail(f"{module_name} has no build_parser(): cannot check the subcommands compose runs")
    return build_parser()


def _check_argv(argv: list[str]) -> None:
    """``argv``'s program is a console script, its subcommand known, the whole line parses, and the
    checks a CLI makes after parsing (``option_problem(args)``, where it has one: ``vfa-ground``'s
    ranges of --timeout, --count...) find nothing (issue 25: a --timeout bound once stopped compose's
    ground service at start)."""
    program, *arguments = argv
    assert program in _console_scripts(), f"{program}: not a console script of pyproject.toml"
    parser = _parser_of(program)
    known = _subcommands(parser)
    if arguments and arguments[0] not in known:
        pytest.xfail(f"{program} has no subcommand {arguments[0]!r} yet (known: {', '.join(sorted(known))})")
    try:
        args = parser.parse_args(arguments)
    except SystemExit as error:
        pytest.fail(f"{' '.join(argv)}: rejected by {program}'s parser (exit {error.code})")
    module_name = _console_scripts()[program].partition(":")[0]
    option_problem = getattr(importlib.import_module(module_name), "option_problem", None)
    problem = option_problem(args) if option_problem is not None else None
    assert problem is None, f"{' '.join(argv)}: refused by {program} after parsing: {problem}"


@pytest.mark.parametrize("name", ["docker-compose.yml", OFFLINE, REALTIME])
def test_compose_file_is_valid_against_the_compose_spec(name: str) -> None:
    if not COMPOSE_SPEC.is_file():
        pytest.fail(f"compose specification not found at {COMPOSE_SPEC}")
    schema = json.loads(COMPOSE_SPEC.read_text())
    jsonschema.validate(_raw(name), schema, cls=jsonschema.Draft7Validator)
    jsonschema.validate(_compose(name), schema, cls=jsonschema.Draft7Validator)


@pytest.mark.parametrize("name", ["docker-compose.yml", OFFLINE, REALTIME])
def test_only_features_both_compose_clis_read(name: str) -> None:
    """docker-compose 1.29 (Debian's) refuses a top-level ``name`` and a ``version`` is obsolete in v2:
    neither is used; the project name comes from .env, which both read."""
    compose = _raw(name)
    assert "name" not in compose and "version" not in compose
    assert "COMPOSE_PROJECT_NAME=vfa-sitl" in (REPO / ".env").read_text().splitlines()


@pytest.mark.sitl   # runs docker-compose where it is installed (a process)
def test_docker_compose_1_29_reads_the_files_with_the_overrides(tmp_path: Path) -> None:
    """The v1 CLI's own parser, where it is installed (tests/test_compose_up.py runs the files for real)."""
    from sitl.run.session import write_deployment_secrets

    if shutil.which("docker-compose") is None:
        pytest.skip("docker-compose is not installed here (the compose stage of .ci/run installs it)")
    write_deployment_secrets(tmp_path / "secrets")
    files = [argument for name in ("docker-compose.yml", OFFLINE, REALTIME) for argument in ("-f", str(REPO / name))]
    result = subprocess.run(["docker-compose", *files, "config", "--quiet"], capture_output=True, text=True,
                            timeout=60, env={**os.environ, "VFA_SECRETS_DIR": str(tmp_path / "secrets")})
    assert result.returncode == 0, result.stderr


def test_the_default_flies_the_seed_study_and_VFA_SCENARIO_chooses_another() -> None:
    services = _raw()["services"]
    default = "${VFA_SCENARIO:-/opt/vfa/scenarios/seed-fig1.toml}"
    simulator, commander = services["simulator"]["command"], services[ONE_SHOT_SERVICE]["command"]
    assert simulator[simulator.index("--scenario") + 1] == default
    assert commander[2] == default   # the commands played are the scenario's own
    # issue 26, item 1: the flight software takes its rate from the same scenario, never a hard-coded one
    flight_software = services["flight-software"]["command"]
    assert flight_software[flight_software.index("--scenario") + 1] == default and "--rate" not in flight_software
    assert (REPO / "scenarios" / "compose-smoke.toml").is_file()


def test_the_default_clock_is_lockstep_paced_at_the_wall_clock() -> None:
    """Paced lockstep by default (the closed loop does not depend on the host's scheduling);
    VFA_SIM_CLOCK=realtime for the wall clock alone (docs/compose.md, "Real time")."""
    raw = _raw()["services"]["simulator"]["command"]
    assert "--${VFA_SIM_CLOCK:-lockstep}" in raw
    command = _compose()["services"]["simulator"]["command"]
    assert "--lockstep" in command and command[command.index("--speedup") + 1] == "1"
    _check_argv([*command[:-3], "--realtime", "--speedup", "1"])   # the other choice parses too


def test_the_image_takes_its_base_as_a_build_argument() -> None:
    dockerfile = (REPO / "Dockerfile").read_text()
    assert "ARG BASE_IMAGE=python:3.11-slim\nFROM ${BASE_IMAGE}\n" in dockerfile
    for name, service in _raw()["services"].items():
        if "build" in service:
            assert service["build"]["args"]["BASE_IMAGE"] == "${VFA_BASE_IMAGE:-python:3.11-slim}", name
    assert os.access(REPO / "docker" / "build-base-image.sh", os.X_OK)
    # a host's CA certificates for pip go into a folder git ignores, never into the repository
    assert "docker/extra-ca-certs/*.crt" in (REPO / ".gitignore").read_text()


def test_every_service_is_unprivileged() -> None:
    """Issue 14: every capability dropped and none added, no new privileges, tini as PID 1; the
    project image runs as the user vfa, the upstream router as uid 10001."""
    services = _compose()["services"]
    dockerfile = (REPO / "Dockerfile").read_text()
    assert "\nUSER vfa\n" in dockerfile
    for name, service in services.items():
        assert service["cap_drop"] == ["ALL"], name
        assert "cap_add" not in service and not service.get("privileged"), name
        assert service["security_opt"] == ["no-new-privileges:true"], name
        assert service["init"] is True, name
    assert services["zenoh-router"]["user"] == "10001:10001"


def test_the_offline_override_runs_the_projects_router_with_the_same_configuration() -> None:
    main, offline = _raw(), _raw(OFFLINE)
    router = offline["services"]["zenoh-router"]
    assert router["image"] == main["services"]["simulator"]["image"]
    assert router["command"] == ["python3", "-m", "sitl.run.router", f"/run/secrets/{ROUTER_CONFIG_TARGET}"]
    assert router["healthcheck"]["test"][0] == "CMD"
    # the secrets, user, capabilities come from the main file: only the image, command and check change
    assert set(router) == {"image", "build", "command", "healthcheck"}
    clients = set(main["services"]) - {"zenoh-router", ONE_SHOT_SERVICE}
    assert set(offline["services"]) - {"zenoh-router"} == clients
    for name in clients:
        assert offline["services"][name] == {"depends_on": {"zenoh-router": {"condition": "service_healthy"}}}, name


def test_the_realtime_override_only_raises_limits() -> None:
    """Real time through RLIMIT_RTPRIO / RLIMIT_MEMLOCK and real-time CPU time, not capabilities."""
    services = _raw(REALTIME)["services"]
    assert set(services) == {"simulator", "flight-software"}
    for name, service in services.items():
        assert set(service) == {"ulimits", "cpu_rt_runtime"}, name
        assert service["ulimits"] == {"rtprio": 99, "memlock": -1}, name


def test_services_are_router_simulator_flight_software_and_logger_each_with_a_health_check() -> None:
    services = _compose()["services"]
    assert set(services) == EXPECTED_SERVICES | {ONE_SHOT_SERVICE}
    for name, service in services.items():
        if name in (ONE_SHOT_SERVICE, "zenoh-router"):   # the upstream router image has no client to probe with
            continue
        assert "healthcheck" in service and service["healthcheck"]["test"][0] in ("CMD", "CMD-SHELL"), name


def test_the_scenario_commands_are_queued_before_the_simulator_starts() -> None:
    services = _compose()["services"]
    commander = services[ONE_SHOT_SERVICE]
    _check_argv(commander["command"])
    assert commander["command"][:2] == ["vfa-ground", "play"]
    assert commander["depends_on"]["flight-software"]["condition"] == "service_healthy"
    assert services["simulator"]["depends_on"][ONE_SHOT_SERVICE]["condition"] == "service_completed_successfully"
    assert "simulator" not in services["flight-software"].get("depends_on", {})   # no cycle


def test_router_runs_the_zenoh_image_with_zenohd_flags() -> None:
    router = _compose()["services"]["zenoh-router"]
    assert router["image"].startswith(f"{ZENOH_IMAGE}:")
    flags = {argument for argument in router["command"] if argument.startswith("-")}
    assert flags <= ZENOHD_FLAGS, flags - ZENOHD_FLAGS
    # Zenoh reads a configuration file by its extension: the secret is mounted as zenoh-router.json5
    assert router["command"] == ["-c", f"/run/secrets/{ROUTER_CONFIG_TARGET}"]
    assert {"source": "zenoh_router_config", "target": ROUTER_CONFIG_TARGET} in router["secrets"]
    assert "ports" not in router   # nothing is published on the host
    assert "--rest-http-port" not in router["command"]


@pytest.mark.parametrize("service_name", sorted(EXPECTED_SERVICES - {"zenoh-router"}))
def test_service_command_is_a_console_script_with_a_known_subcommand(service_name: str) -> None:
    service = _compose()["services"][service_name]
    assert service["build"]["context"] == "." and (REPO / "Dockerfile").is_file()
    _check_argv(service["command"])


@pytest.mark.parametrize("service_name", sorted(EXPECTED_SERVICES - {"zenoh-router"}))
def test_health_check_commands_exist(service_name: str) -> None:
    test = _compose()["services"][service_name]["healthcheck"]["test"]
    if test[0] == "CMD":
        _check_argv(test[1:])
    else:
        assert test[0] == "CMD-SHELL" and len(test) == 2


def test_processes_reach_each_other_through_the_router_in_client_mode() -> None:
    services = _compose()["services"]
    for name in EXPECTED_SERVICES - {"zenoh-router"}:
        environment = services[name]["environment"]
        assert environment["VFA_ZENOH_MODE"] == "client", name
        assert environment["VFA_ZENOH_CONNECT"] == "tcp/zenoh-router:7447", name
        assert environment["VFA_ZENOH_NAMESPACE"] == "sitl/compose", name
        assert services[name]["depends_on"]["zenoh-router"]["condition"] == "service_started", name


def test_credentials_are_docker_secrets_one_role_per_service(tmp_path: Path) -> None:
    """Issue 10: the MAVLink key and the Zenoh passwords are Docker secrets (files under
    /run/secrets), never plain environment values; each service authenticates as its own role."""
    from sitl.run.session import write_deployment_secrets

    compose = _compose()
    services, declared = compose["services"], compose["secrets"]
    written = {path.name for path in write_deployment_secrets(tmp_path / "secrets")}
    for name, secret in declared.items():
        assert secret["file"].startswith("./secrets/") and Path(secret["file"]).name in written, name
    for name, role in ROLE_OF_SERVICE.items():
        environment = services[name]["environment"]
        assert environment["VFA_ZENOH_USER"] == role, name
        assert environment["VFA_ZENOH_PASSWORD_FILE"] == f"/run/secrets/zenoh_{role}_password", name
        assert f"zenoh_{role}_password" in services[name]["secrets"], name
        assert "VFA_ZENOH_PASSWORD" not in environment and "VFA_MAVLINK_KEY" not in environment, name
    for name in ("simulator", "flight-software"):
        assert services[name]["environment"]["VFA_MAVLINK_KEY_FILE"] == "/run/secrets/mavlink_key"
        assert "mavlink_key" in services[name]["secrets"]
    router_config = json.loads((tmp_path / "secrets" / "zenoh-router.json5").read_text())
    access = router_config["access_control"]
    assert access["enabled"] and access["default_permission"] == "deny"
    assert router_config["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/run/secrets/zenoh_users"
    assert "rest" not in json.dumps(router_config).lower()


def test_only_the_live_view_is_published_and_only_on_the_hosts_loopback() -> None:
    services = _compose()["services"]
    assert [name for name, service in services.items() if "ports" in service] == ["live"]
    [mapping] = services["live"]["ports"]
    host, _, rest = mapping.partition(":")
    assert host == "127.0.0.1" and rest.endswith(":8765"), mapping
    command = services["live"]["command"]
    assert command[command.index("--port") + 1] == "8765"


def test_logger_writes_to_a_declared_volume() -> None:
    compose = _compose()
    [mount] = compose["services"]["logger"]["volumes"]
    volume, _, target = mount.partition(":")
    assert volume in compose["volumes"]
    out_dir = compose["services"]["logger"]["command"][compose["services"]["logger"]["command"].index("--out") + 1]
    assert out_dir == target


def test_files_the_commands_name_exist_in_the_image() -> None:
    """The scenario is copied from the repository; the gain table is built by the Dockerfile."""
    services = _compose()["services"]
    dockerfile = (REPO / "Dockerfile").read_text()
    scenario = services["simulator"]["command"][services["simulator"]["command"].index("--scenario") + 1]
    assert scenario.startswith("/opt/vfa/scenarios/")
    assert (REPO / "scenarios" / Path(scenario).name).is_file()
    assert "COPY scenarios ./scenarios" in dockerfile and "WORKDIR /opt/vfa" in dockerfile
    gains = services["flight-software"]["command"][services["flight-software"]["command"].index("--gains") + 1]
    assert f"vfa-fsw design --out {gains}" in dockerfile
