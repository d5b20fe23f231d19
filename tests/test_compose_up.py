"""`docker compose up`, for real (project issue 14): a Docker engine, the image built without Docker
Hub, the seed study's aircraft flown in containers, and the log decoded.

Marker ``compose``: not in the default run (``pytest -q`` deselects it, pyproject.toml); ``.ci/run``
runs it as its own stage after the unit and SITL suites (``pytest -q -m compose``).

What the module does, in order (each step bounded in time):

1. The engine: installs ``docker.io`` and ``docker-compose`` with apt if they are missing (root only;
   elsewhere the tests skip, saying why), and starts ``dockerd`` if none answers; it stops only a
   daemon it started.
2. The image, built once for the module under its own tag: on ``python:3.11-slim`` if that image is
   already on the machine, else on the local Debian base of ``docker/build-base-image.sh`` (built if
   missing). Nothing is pulled from Docker Hub. The host's CA certificates (the bundles named by
   ``PIP_CERT``, ``REQUESTS_CA_BUNDLE``, ``SSL_CERT_FILE`` and Debian's local CA folder: a
   TLS-inspecting proxy's CA) go into ``docker/extra-ca-certs/`` for the build and are removed after it.
3. Per compose CLI on the machine (``docker compose`` v2, ``docker-compose`` 1.29): a project of its
   own (name, network, volume, secrets, host port), with the offline router override
   (``docker-compose.offline.yml``) and the 60 s scenario ``scenarios/compose-smoke.toml``
   (``VFA_SCENARIO``). ``up -d``; then through ``exec``: ``vfa-ground step az -1 --json`` must be
   accepted; one unsigned MAVLink packet goes from the host to the simulator late in the run; the
   simulator must end the scenario by itself; one Zenoh session with a wrong password is tried; ``stop`` must stop every
   service within its grace period; the MCAP is copied out of the volume and decoded: A_z follows
   the command, both MAVLink ends report signing with the unsigned packet dropped and counted, the
   router counted the refused password, the logger's own session was authenticated; and the flight
   equals, bit for bit, the host's lockstep flight (``vfa-sitl run``) of the same scenario, gain
   table and command. ``down -v`` must leave no container, network or volume of the project.

All traffic stays on this machine: the containers talk on the project's own bridge network, and the
only published port is on the host's 127.0.0.1.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ground.plot import read_log
from proto.topics import CONTROL_KEY, FSW_LINK_KEY, SIM_LINK_KEY, TRUTH_KEY
from sitl.run.router import count_auth_refusals
from sitl.run.session import write_deployment_secrets

pytestmark = pytest.mark.compose

REPO = Path(__file__).resolve().parents[1]
COMPOSE_FILES = ("docker-compose.yml", "docker-compose.offline.yml")
UPSTREAM_BASE = "python:3.11-slim"
LOCAL_BASE = "vfa-base:bookworm"
SMOKE_SCENARIO = "/opt/vfa/scenarios/compose-smoke.toml"
SMOKE_DURATION_S = 60.0
EXTRA_CA_DIR = REPO / "docker" / "extra-ca-certs"
LOCAL_CA_DIR = Path("/usr/local/share/ca-certificates")
PROJECT_LABEL = "com.docker.compose.project"
SERVICE_LABEL = "com.docker.compose.service"
# the long-running services; the commander is one-shot and has exited before the simulator starts
SERVICES = ("zenoh-router", "flight-software", "simulator", "ground", "logger", "live")
AZ_STEP_FT_S2 = -1.0
# 25 s after the step A_z follows the command: its mean within AZ_MEAN_TOLERANCE_FT_S2 and every sample within
# AZ_TOLERANCE_FT_S2. With the designed adaptation rates (issue 23) rd2 is still in its first step's learning
# transient there: host and container flights both have a max error of 0.278 ft/s^2 (mean -1.013) from 25 s,
# decaying below 0.1 after about 80 s (docs/compose.md, "Real time"; 0.035 at the reference's slower rates). A
# command that is not flown misses by 1 ft/s^2; the bit-for-bit comparison with the host flight is below.
SETTLED_AFTER_S = 25.0
AZ_TOLERANCE_FT_S2 = 0.35
AZ_MEAN_TOLERANCE_FT_S2 = 0.05
IMAGE_GAIN_TABLE = "/opt/vfa/gains/gain-table.json"
HOST_RUN_TIMEOUT_S = 600
APT_TIMEOUT_S = 600
BUILD_TIMEOUT_S = 1800
UP_TIMEOUT_S = 300
STOP_TIMEOUT_S = 120
DOCKERD_START_TIMEOUT_S = 60

# The probes run where they cannot disturb the flight: the unsigned packet is one datagram from the
# host, late in the run; the wrong password after the scenario's end (a refused Zenoh client retries
# its handshake for seconds, and on 2 cores without SCHED_FIFO that load perturbs the control loop).
UNSIGNED_PROBE_AT_S = 45.0
# a Zenoh session with the ground user and a wrong password: the router must refuse it
WRONG_PASSWORD = ("printf wrong > /tmp/wrong.password && VFA_ZENOH_PASSWORD_FILE=/tmp/wrong.password "
                  "VFA_ZENOH_CONNECT_TIMEOUT_MS=3000 vfa-ground status --timeout 3")


def _run(argv: list[str], timeout: float, env: dict[str, str] | None = None,
         cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, env=env, cwd=cwd, check=False)


def _ok(result: subprocess.CompletedProcess[str]) -> subprocess.CompletedProcess[str]:
    assert result.returncode == 0, (f"{' '.join(result.args)} exited {result.returncode}\n"
                                    f"stdout: {result.stdout[-3000:]}\nstderr: {result.stderr[-3000:]}")
    return result


def _is_root() -> bool:
    return hasattr(os, "geteuid") and os.geteuid() == 0


def _apt_install(packages: list[str]) -> None:
    if not _is_root() or shutil.which("apt-get") is None:
        pytest.skip(f"compose tests: {', '.join(packages)} missing, and installing needs root and apt-get")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    command = ["apt-get", "install", "-y", "-q", "--no-install-recommends", *packages]
    result = _run(command, APT_TIMEOUT_S, env=env)
    if result.returncode != 0:   # stale package lists: refresh once
        _ok(_run(["apt-get", "update", "-q"], APT_TIMEOUT_S, env=env))
        result = _run(command, APT_TIMEOUT_S, env=env)
    _ok(result)


def _docker_answers() -> bool:
    return _run(["docker", "info", "--format", "{{.ServerVersion}}"], 30).returncode == 0


def compose_clis() -> list[tuple[str, ...]]:
    """The compose CLIs on this machine: ``docker compose`` (v2 plugin) and ``docker-compose`` (1.29)."""
    found: list[tuple[str, ...]] = []
    if shutil.which("docker") and _run(["docker", "compose", "version"], 30).returncode == 0:
        found.append(("docker", "compose"))
    if shutil.which("docker-compose"):
        found.append(("docker-compose",))
    return found


@dataclass
class Engine:
    clis: list[tuple[str, ...]]
    started_daemon: bool


@pytest.fixture(scope="module")
def engine(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Engine]:
    """A Docker engine that answers, and the compose CLIs (installed and started if missing)."""
    missing = [package for tool, package in (("dockerd", "docker.io"), ("docker", "docker.io"))
               if shutil.which(tool) is None]
    if missing:
        _apt_install(sorted(set(missing)))
    if not compose_clis():
        _apt_install(["docker-compose"])
    daemon: subprocess.Popen[bytes] | None = None
    if not _docker_answers():
        if not _is_root():
            pytest.skip("compose tests: no Docker engine answers, and starting dockerd needs root")
        directory = tmp_path_factory.mktemp("dockerd")
        with open(directory / "dockerd.log", "wb") as log:
            daemon = subprocess.Popen(["dockerd", "--pidfile", str(directory / "dockerd.pid")], stdout=log,
                                      stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + DOCKERD_START_TIMEOUT_S
        while not _docker_answers():
            if daemon.poll() is not None or time.monotonic() > deadline:
                daemon.kill()
                pytest.fail(f"dockerd did not start: {(directory / 'dockerd.log').read_text()[-3000:]}")
            time.sleep(1.0)
    try:
        yield Engine(compose_clis(), daemon is not None)
    finally:
        if daemon is not None:   # only the daemon this fixture started
            daemon.terminate()
            try:
                daemon.wait(60)
            except subprocess.TimeoutExpired:
                daemon.kill()
                daemon.wait(10)


def _image_exists(name: str) -> bool:
    return _run(["docker", "image", "inspect", name], 60).returncode == 0


@pytest.fixture(scope="module")
def base_image(engine: Engine) -> str:
    """python:3.11-slim if the machine has it (never pulled here), else the local Debian base."""
    if _image_exists(UPSTREAM_BASE):
        return UPSTREAM_BASE
    if not _image_exists(LOCAL_BASE):
        if shutil.which("debootstrap") is None:
            _apt_install(["debootstrap"])
        _ok(_run([str(REPO / "docker" / "build-base-image.sh"), LOCAL_BASE], BUILD_TIMEOUT_S))
    return LOCAL_BASE


@pytest.fixture(scope="module")
def image(engine: Engine, base_image: str) -> Iterator[str]:
    """The project image, built by the first compose CLI under a tag of this module's own; removed after."""
    if not engine.clis:
        pytest.skip("compose tests: no compose CLI")
    tag = f"vfa-sitl:test-{uuid.uuid4().hex[:8]}"
    env = {**os.environ, "VFA_IMAGE": tag, "VFA_BASE_IMAGE": base_image, "VFA_SECRETS_DIR": "/nonexistent"}
    copied = [_copy_ca(source) for source in _host_ca_files()]
    try:
        _ok(_run([*engine.clis[0], *_file_args(), "build", "zenoh-router"], BUILD_TIMEOUT_S, env=env))
    finally:
        for path in copied:
            path.unlink(missing_ok=True)
    try:
        yield tag
    finally:
        _run(["docker", "image", "rm", "--force", tag], 120)


def _host_ca_files() -> list[Path]:
    """The CA certificates this host's own tools trust for the package registry: the bundles named by
    pip's and requests' variables, and Debian's local CA folder (a TLS-inspecting proxy's CA is there)."""
    named = [os.environ.get(name) for name in ("PIP_CERT", "REQUESTS_CA_BUNDLE", "SSL_CERT_FILE")]
    files = {Path(name) for name in named if name and Path(name).is_file()}
    files |= set(LOCAL_CA_DIR.glob("*.crt")) if LOCAL_CA_DIR.is_dir() else set()
    return sorted(files)


def _copy_ca(source: Path) -> Path:
    target = EXTRA_CA_DIR / f"test-build-{uuid.uuid4().hex[:8]}.pem"   # git ignores *.pem there
    shutil.copyfile(source, target)
    return target


def _file_args() -> list[str]:
    return [argument for name in COMPOSE_FILES for argument in ("-f", str(REPO / name))]


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


class Project:
    """One compose project of the test: its own name, secrets, host port, and the compose CLI."""

    def __init__(self, cli: tuple[str, ...], image: str, base_image: str, directory: Path) -> None:
        self.name = f"vfa-test-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self.cli = cli
        secrets_dir = directory / "secrets"
        write_deployment_secrets(secrets_dir)
        self.env = {**os.environ, "VFA_IMAGE": image, "VFA_BASE_IMAGE": base_image,
                    "VFA_SECRETS_DIR": str(secrets_dir), "VFA_SCENARIO": SMOKE_SCENARIO,
                    "VFA_LIVE_PORT": str(_free_port()), "COMPOSE_PROJECT_NAME": self.name}

    def compose(self, *arguments: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
        return _run([*self.cli, "-p", self.name, *_file_args(), *arguments], timeout, env=self.env)

    def containers(self, *, service: str | None = None) -> list[str]:
        filters = ["--filter", f"label={PROJECT_LABEL}={self.name}"]
        if service:
            filters += ["--filter", f"label={SERVICE_LABEL}={service}"]
        return _ok(_run(["docker", "ps", "-a", "-q", "--no-trunc", *filters], 60)).stdout.split()

    def container(self, service: str) -> str:
        found = self.containers(service=service)
        assert len(found) == 1, f"{service}: {len(found)} containers"
        return found[0]

    def inspect(self, service: str) -> dict:
        return json.loads(_ok(_run(["docker", "inspect", self.container(service)], 60)).stdout)[0]

    def address(self, service: str) -> str:
        """The service's address on the project's network (reachable from the host, not published)."""
        networks = self.inspect(service)["NetworkSettings"]["Networks"]
        return next(iter(networks.values()))["IPAddress"]

    def leftovers(self) -> dict[str, list[str]]:
        label = ["--filter", f"label={PROJECT_LABEL}={self.name}"]
        return {kind: _ok(_run(["docker", *command, *label], 60)).stdout.split()
                for kind, command in (("containers", ["ps", "-a", "-q"]), ("networks", ["network", "ls", "-q"]),
                                      ("volumes", ["volume", "ls", "-q"]))}


def _wait_exited(project: Project, service: str, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        state = project.inspect(service)["State"]
        if state["Status"] == "exited":
            return state
        if time.monotonic() > deadline:
            logs = project.compose("logs", "--no-color", "--tail", "40", service).stdout
            pytest.fail(f"{service} still {state['Status']} after {timeout_s:.0f} s; its log:\n{logs}")
        time.sleep(2.0)


@pytest.mark.parametrize("cli", [("docker", "compose"), ("docker-compose",)], ids=["compose-v2", "compose-v1"])
def test_compose_up_flies_the_smoke_scenario_and_down_leaves_nothing(
        cli: tuple[str, ...], engine: Engine, image: str, base_image: str, tmp_path: Path) -> None:
    if cli not in engine.clis:
        pytest.skip(f"{' '.join(cli)} is not installed on this machine (Debian ships only docker-compose 1.29)")
    project = Project(cli, image, base_image, tmp_path)
    volumes_before = set(_all_volumes())
    try:
        _ok(project.compose("config", "--quiet"))
        _ok(project.compose("up", "-d", "--no-build", timeout=UP_TIMEOUT_S))
        flying_since = time.monotonic()   # `up -d` returns once the simulator has started
        _check_hygiene(project)
        # the kernels compiled at build time load from the image's cache: nothing compiles at start-up
        cached = project.compose("exec", "-T", "ground", "python3", "-m", "sitl.run.warm_kernels", IMAGE_GAIN_TABLE,
                                 SMOKE_SCENARIO, "--require-cached", timeout=300)
        assert cached.returncode == 0, cached.stdout + cached.stderr
        # the floating-point platform the flight software computes on, against the host's (sitl/analysis/numerics.py)
        in_container = json.loads(_ok(project.compose("exec", "-T", "flight-software", "python3", "-m",
                                                      "sitl.analysis.numerics", "--json")).stdout)

        # the ground CLI, in the ground container: an A_z step, accepted by the flight software
        step = _ok(project.compose("exec", "-T", "ground", "vfa-ground", "step", "az", str(AZ_STEP_FT_S2),
                                   "--json"))
        ack = json.loads(step.stdout)
        assert ack["accepted"] is True, ack
        # signing: one unsigned packet with the flight software's ids, from the host to the simulator
        time.sleep(max(0.0, UNSIGNED_PROBE_AT_S - (time.monotonic() - flying_since)))
        _send_unsigned_heartbeat(project.address("simulator"))

        # the simulator ends the scenario by itself, the flight software follows
        simulator = _wait_exited(project, "simulator", SMOKE_DURATION_S + UP_TIMEOUT_S)
        assert simulator["ExitCode"] == 0, project.compose("logs", "--no-color", "simulator").stdout[-3000:]
        fsw = _wait_exited(project, "flight-software", 60)
        assert fsw["ExitCode"] == 0, project.compose("logs", "--no-color", "flight-software").stdout[-3000:]
        # authentication: a Zenoh session with a wrong password is refused
        refused = project.compose("exec", "-T", "ground", "sh", "-c", WRONG_PASSWORD, timeout=60)
        assert refused.returncode != 0 and "cannot open zenoh" in refused.stdout + refused.stderr, refused

        router_log = project.compose("logs", "--no-color", "zenoh-router").stdout
        # every service stops on SIGTERM within its grace period: none is killed (exit 137)
        started = time.monotonic()
        _ok(project.compose("stop", timeout=STOP_TIMEOUT_S))
        stop_s = time.monotonic() - started
        exit_codes = {service: project.inspect(service)["State"]["ExitCode"] for service in SERVICES}
        assert all(code != 137 for code in exit_codes.values()), exit_codes
        assert exit_codes["logger"] == 0, project.compose("logs", "--no-color", "logger").stdout[-3000:]
        assert stop_s < 15 + 10, stop_s   # the logger's grace period, plus docker's own overhead

        logs_dir = tmp_path / "logs"
        _ok(_run(["docker", "cp", f"{project.container('logger')}:/logs", str(logs_dir)], 120))
        _check_log(logs_dir, ack)
        assert count_auth_refusals(router_log) >= 1, router_log[-3000:]
        gains = tmp_path / "gain-table.json"
        _ok(_run(["docker", "cp", f"{project.container('flight-software')}:{IMAGE_GAIN_TABLE}", str(gains)], 60))
        _check_same_flight_as_the_host(tmp_path, logs_dir, gains, ack, in_container)
    finally:
        down = project.compose("down", "-v", "--remove-orphans", "--timeout", "20", timeout=STOP_TIMEOUT_S)
    _ok(down)
    assert project.leftovers() == {"containers": [], "networks": [], "volumes": []}
    assert set(_all_volumes()) - volumes_before == set()   # anonymous volumes carry no project label


def _all_volumes() -> list[str]:
    return _ok(_run(["docker", "volume", "ls", "-q"], 60)).stdout.split()


def _send_unsigned_heartbeat(simulator_ip: str) -> None:
    """One MAVLink 2 HEARTBEAT, unsigned, with the flight software's system and component ids (so that
    it passes the id check and meets the signature check): the simulator drops it as ``unsigned``."""
    from pymavlink.dialects.v20 import common

    from proto import mavlink_link

    mav = common.MAVLink(None, srcSystem=mavlink_link.VEHICLE_SYSTEM_ID, srcComponent=mavlink_link.FSW_COMPONENT_ID)
    packet = mav.heartbeat_encode(mavlink_link.FSW_MAV_TYPE, mavlink_link.FSW_AUTOPILOT, 0, 0, 0).pack(mav)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
        sender.sendto(packet, (simulator_ip, mavlink_link.DEFAULT_SIMULATOR_UDP_PORT))


def _check_hygiene(project: Project) -> None:
    """Non-root users, every capability dropped, no new privileges, tini as PID 1, ports on 127.0.0.1 only."""
    for service in SERVICES:
        config = project.inspect(service)
        assert config["Config"]["User"] not in ("", "0", "root"), (service, config["Config"]["User"])
        host = config["HostConfig"]
        assert host["CapDrop"] == ["ALL"], (service, host["CapDrop"])
        assert not host["CapAdd"], (service, host["CapAdd"])   # docker-compose.realtime.yml adds none either
        assert "no-new-privileges:true" in (host["SecurityOpt"] or []), (service, host["SecurityOpt"])
        assert host["Init"] is True, service
        for bindings in (host["PortBindings"] or {}).values():
            for binding in bindings:
                assert binding["HostIp"] == "127.0.0.1", (service, binding)


def _check_log(logs_dir: Path, ack: dict) -> None:
    logs = sorted(logs_dir.rglob("*.mcap"))
    assert logs, f"no MCAP in the logger's volume: {list(logs_dir.rglob('*'))}"
    contents = read_log(logs[-1])
    assert not contents.truncated, contents.truncation_error   # closed cleanly by the logger at stop
    control = [message for _, message in contents.messages[CONTROL_KEY]]
    assert control, sorted(contents.messages)
    time_s = np.array([m.sim_time_us / 1e6 for m in control])
    az = np.array([m.az for m in control])
    az_cmd = np.array([m.az_cmd for m in control])
    assert time_s[-1] >= SMOKE_DURATION_S - 1.0, time_s[-1]   # the whole scenario is in the log
    applied = time_s[az_cmd == AZ_STEP_FT_S2]
    assert applied.size, f"A_z command never {AZ_STEP_FT_S2} in the log: {sorted(set(az_cmd))}"
    step_time_s = float(applied[0])
    # the acknowledgement's time is the time the flight software applied the command at
    first_applied_us = next(m.sim_time_us for m in control if m.az_cmd == AZ_STEP_FT_S2)
    assert first_applied_us == int(ack["effective_sim_time_us"]), (first_applied_us, ack)
    assert np.all(az_cmd[time_s >= step_time_s] == AZ_STEP_FT_S2)
    settled = time_s >= step_time_s + SETTLED_AFTER_S
    assert settled.sum() > 100, (step_time_s, time_s[-1])
    fsw_link = contents.messages[FSW_LINK_KEY][-1][1]
    steps = np.diff(time_s)
    timing = {"fsw_timeouts": int(fsw_link.timeouts), "repeated_steps": int(np.sum(steps == 0.0)),
              "skipped_steps": int(np.sum(steps > 0.015))}
    error = float(np.max(np.abs(az[settled] - AZ_STEP_FT_S2)))
    print(f"compose flight: step at {step_time_s:.2f} s, A_z mean {float(np.mean(az[settled])):.4f} ft/s^2 and "
          f"max error {error:.4f} from {step_time_s + SETTLED_AFTER_S:.1f} s; {timing}")
    mean = float(np.mean(az[settled]))
    assert abs(mean - AZ_STEP_FT_S2) < AZ_MEAN_TOLERANCE_FT_S2, (step_time_s, mean, error, timing)
    assert error < AZ_TOLERANCE_FT_S2, (step_time_s, mean, error, timing)

    sim_link = contents.messages[SIM_LINK_KEY][-1][1]
    for name, link in (("simulator", sim_link), ("flight software", fsw_link)):
        assert link.signing, f"{name}: signing off"
        assert link.rx_packets > 1000, f"{name}: {link.rx_packets} packets"
    assert sim_link.dropped_unsigned >= 1, sim_link   # the unsigned heartbeat of the test
    assert fsw_link.dropped_unsigned == 0 and fsw_link.dropped_bad_signature == 0, fsw_link
    assert "user=logger" in _metadata(logs[-1])["vfa.log"]["zenoh_session"]


def _numbers(message) -> list[float]:
    """Every numeric field of a protobuf message, flattened in the descriptor's order, zeros included
    (``ListFields`` would leave out a field at its default, so two samples could differ in length)."""
    values: list[float] = []
    for field in message.DESCRIPTOR.fields:
        value = getattr(message, field.name)
        if field.message_type is not None and not hasattr(value, "__len__"):
            values += _numbers(value)
        elif isinstance(value, int | float):
            values.append(float(value))
        else:
            values += [float(v) for v in value]
    return values


def _check_same_flight_as_the_host(tmp_path: Path, logs_dir: Path, gains: Path, ack: dict,
                                   container_numerics: dict) -> None:
    """The containers fly paced lockstep, so their flight is the host's lockstep flight of the same
    scenario, gain table and command (``vfa-sitl run``, the A_z step at the simulation time the flight
    software applied it): every control and truth sample equal bit for bit where the host computes the
    same last bits as the container (equal numerics fingerprints, sitl/analysis/numerics.py: the compose file
    passes the host's OpenBLAS settings through), else within CROSS_PLATFORM_RELATIVE; the test says
    which comparison it made."""
    from sitl.analysis.numerics import CROSS_PLATFORM_RELATIVE, fingerprint, flight_differences

    host_numerics = fingerprint()
    bit_for_bit = host_numerics["digest"] == container_numerics["digest"]
    comparison = "bit for bit" if bit_for_bit else f"within {CROSS_PLATFORM_RELATIVE:g} relative"
    print(f"compose flight vs host flight, compared {comparison} (numerics: host {host_numerics}, "
          f"container {container_numerics})")
    scenario = tmp_path / "compose-smoke-host.toml"
    step_s = int(ack["effective_sim_time_us"]) / 1e6
    scenario.write_text((REPO / "scenarios" / "compose-smoke.toml").read_text()
                        + f"\n[[commands]]\ntime_s = {step_s!r}\naz = {AZ_STEP_FT_S2!r}\n")
    host_dir = tmp_path / "host-run"
    _ok(_run([sys.executable, "-m", "sitl.cli", "run", str(scenario), "--gains", str(gains), "--out", str(host_dir),
              "--json"], HOST_RUN_TIMEOUT_S))
    host = read_log(sorted(host_dir.glob("*.mcap"))[-1])
    container = read_log(sorted(logs_dir.rglob("*.mcap"))[-1])
    for topic, fields in ((CONTROL_KEY, lambda m: (m.az, m.eta, m.az_cmd, *m.u_cmd)),
                          (TRUTH_KEY, lambda m: (*_numbers(m.state), *_numbers(m.surfaces_actual)))):
        in_host = {m.sim_time_us: fields(m) for _, m in host.messages[topic]}
        in_container = {m.sim_time_us: fields(m) for _, m in container.messages[topic]}
        common = set(in_host) & set(in_container)
        assert len(common) > 0.9 * len(in_host), (topic, len(common), len(in_host))
        difference = flight_differences(in_host, in_container, bit_for_bit)
        assert difference is None, f"{topic}: {difference} (compared {comparison})"


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        return {record.name: dict(record.metadata) for record in make_reader(stream).iter_metadata()}
