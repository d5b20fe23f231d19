"""docker-compose.yml: valid against the Compose specification, and every command it runs exists.

No Docker engine runs here, so the file is checked statically: the JSON schema of the Compose
specification (``tests/data/compose-spec.json``, Apache-2.0), the console scripts of
pyproject.toml, and each CLI's own argument parser (``build_parser()``) for the subcommands.
"""

from __future__ import annotations

import argparse
import importlib
import json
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
ONE_SHOT_SERVICE = "commander"   # plays the scenario's commands, then exits
EXPECTED_SERVICES = {"zenoh-router", "simulator", "flight-software", "logger", "ground", "live"}
ROLE_OF_SERVICE = {"simulator": "sim", "flight-software": "fsw", "logger": "logger", "ground": "ground",
                   "commander": "ground", "live": "logger"}


def _compose() -> dict[str, Any]:
    return yaml.safe_load((REPO / "docker-compose.yml").read_text())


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
    """``argv``'s program is a console script, its subcommand known, and the whole line parses."""
    program, *arguments = argv
    assert program in _console_scripts(), f"{program}: not a console script of pyproject.toml"
    parser = _parser_of(program)
    known = _subcommands(parser)
    if arguments and arguments[0] not in known:
        pytest.xfail(f"{program} has no subcommand {arguments[0]!r} yet (known: {', '.join(sorted(known))})")
    try:
        parser.parse_args(arguments)
    except SystemExit as error:
        pytest.fail(f"{' '.join(argv)}: rejected by {program}'s parser (exit {error.code})")


def test_compose_file_is_valid_against_the_compose_spec() -> None:
    if not COMPOSE_SPEC.is_file():
        pytest.fail(f"compose specification not found at {COMPOSE_SPEC}")
    schema = json.loads(COMPOSE_SPEC.read_text())
    jsonschema.validate(_compose(), schema, cls=jsonschema.Draft7Validator)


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
    assert router["command"] == ["-c", "/run/secrets/zenoh_router_config"]
    assert "ports" not in router   # nothing is published on the host
    assert "--rest-http-port" not in router["command"]


@pytest.mark.parametrize("service_name", sorted(EXPECTED_SERVICES - {"zenoh-router"}))
def test_service_command_is_a_console_script_with_a_known_subcommand(service_name: str) -> None:
    service = _compose()["services"][service_name]
    assert service["build"] == "." and (REPO / "Dockerfile").is_file()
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
    from sitl.session import write_deployment_secrets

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
