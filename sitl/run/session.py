"""One isolated, authenticated SITL session (project issue 10, "Isolation", "Zenoh authentication",
"MAVLink"; threat model docs/security.md).

A session is what one ``vfa-sitl run`` / ``up`` (or one test) owns and nobody else reaches:

- an id (``s`` + 8 hexadecimal digits) and the Zenoh key namespace ``sitl/<id>`` (Zenoh prefixes
  every key on the wire; the processes and the MCAP keep ``vfa/...``);
- its own Zenoh router (``sitl.run.router``) on a free loopback port, no scouting, with a fresh
  password per role and the ACL of ``proto.zenoh_access``;
- a fresh MAVLink 2 signing key (unless ``VFA_MAVLINK_KEY`` is given);
- a private directory (mode 0700) holding the router's configuration and dictionary and one
  password file per role (mode 0600).

``environment(role)`` is what a child process of that role gets (client mode to the router, its
user, the path of its password file, the namespace, the signing key); ``write_ground_env(path)``
writes the ground CLI's variables (mode 0600). ``insecure=True`` (``--insecure``): the router is
open (no authentication, no ACL) and MAVLink unsigned, still on its own port and namespace.

The ground-station link (``vfa-fsw run --gcs``, issue 25, item 1) has a key of its own,
``VFA_GCS_MAVLINK_KEY``. With ``gcs_signing=True`` (``vfa-sitl up``) the session makes it: a fresh
random passphrase and its SHA-256 (``fsw.gcs.signing_key_from_passphrase``, how MAVProxy and
QGroundControl make a key of a passphrase), or the ``VFA_GCS_MAVLINK_KEY`` of the environment if
given; the flight software gets it, and ``write_gcs_signing(directory)`` writes the passphrase and a
MAVProxy script using it (mode 0600) for the ground station. ``gcs_signing=False``: no key (the
link telemetry-only, or unsigned loopback commands if the flight software is told so), an inherited
``VFA_GCS_MAVLINK_KEY`` removed; so with ``insecure``. ``None`` (the default): the session leaves the
variable as the parent environment has it.
"""

from __future__ import annotations

import os
import secrets
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from fsw.gcs import ENV_GCS_SIGNING_KEY, gcs_signing_key_from_env, signing_key_from_passphrase
from proto import mavlink_link, zenoh_access
from proto.zenoh_access import AccessRole
from proto.zenoh_session import (
    ENV_CONNECT,
    ENV_CONNECT_TIMEOUT_MS,
    ENV_LISTEN,
    ENV_MODE,
    ENV_NAMESPACE,
    ENV_PASSWORD,
    ENV_PASSWORD_FILE,
    ENV_USER,
    ZenohSettings,
    free_loopback_port,
    loopback_endpoint,
)
from sitl.run.router import count_auth_refusals

ROUTER_READY_TIMEOUT_S = 20.0
NAMESPACE_PREFIX = "sitl"
ENV_PREFIXES_REPLACED = ("VFA_ZENOH_", "VFA_MAVLINK_KEY")
GCS_PASSPHRASE_BYTES = 16    # 32 hexadecimal digits: ASCII, no blank, nothing a shell or MAVProxy would parse
GCS_PASSPHRASE_FILE = "gcs-signing.passphrase"
GCS_MAVPROXY_SCRIPT_FILE = "gcs-signing.mavproxy"


class SessionError(RuntimeError):
    """The session's router could not be started; the message says why."""


def write_file(path: Path, text: str, mode: int) -> None:
    """Write ``text`` to ``path`` created as 0600 (never readable by others while it is written),
    then set ``mode``."""
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(descriptor, "w", encoding="utf-8") as stream:
        stream.write(text)
    os.chmod(path, mode)


def new_session_id() -> str:
    """``s`` + 8 random hexadecimal digits."""
    return "s" + secrets.token_hex(4)


class SitlSession:
    """The router, credentials, namespace and signing key of one session (a context manager)."""

    def __init__(self, directory: Path, insecure: bool = False, signing_key_hex: str | None = None,
                 session_id: str | None = None, gcs_signing: bool | None = None) -> None:
        self.session_id = session_id or new_session_id()
        self.namespace = f"{NAMESPACE_PREFIX}/{self.session_id}"
        self.insecure = insecure
        self.directory = Path(directory).resolve()
        self.router_port = free_loopback_port()
        self.passwords = {} if insecure else zenoh_access.new_passwords()
        key = signing_key_hex if signing_key_hex is not None else os.environ.get(mavlink_link.ENV_SIGNING_KEY, "")
        self.signing_key_given = bool(key.strip())
        self.signing_key_hex = None if insecure else (key.strip() or secrets.token_hex(mavlink_link.SIGNING_KEY_BYTES))
        if self.signing_key_hex is not None:
            mavlink_link.parse_signing_key(self.signing_key_hex)   # a malformed VFA_MAVLINK_KEY fails here
        # the ground-station link's key (issue 25, item 1; the module docstring)
        self.gcs_signing = None if gcs_signing is None else gcs_signing and not insecure
        given_gcs_key = gcs_signing_key_from_env() if self.gcs_signing else None   # malformed: SigningKeyError
        self.gcs_key_given = given_gcs_key is not None
        self.gcs_passphrase = secrets.token_hex(GCS_PASSPHRASE_BYTES) if self.gcs_signing and not given_gcs_key \
            else None
        self.gcs_signing_key_hex = (given_gcs_key or signing_key_from_passphrase(self.gcs_passphrase)).hex() \
            if self.gcs_signing else None
        self.gcs_passphrase_path: Path | None = None
        self.gcs_mavproxy_script_path: Path | None = None
        self.router: subprocess.Popen | None = None

    # -- files -------------------------------------------------------------------------------
    @property
    def secrets_dir(self) -> Path:
        return self.directory / "session"

    def password_file(self, role: AccessRole | str) -> Path:
        return self.secrets_dir / f"zenoh-{AccessRole(role).value}.password"

    @property
    def router_log_path(self) -> Path:
        return self.secrets_dir / "router.log"

    @property
    def endpoint(self) -> str:
        return loopback_endpoint(self.router_port)

    def _write_private(self, path: Path, text: str) -> None:
        write_file(path, text, 0o600)

    # -- router ------------------------------------------------------------------------------
    def start(self) -> SitlSession:
        """Write the credentials and start the router; returns once it accepts connections."""
        self.secrets_dir.mkdir(parents=True, exist_ok=True)
        os.chmod(self.secrets_dir, 0o700)
        dictionary = None
        if not self.insecure:
            dictionary = self.secrets_dir / "zenoh-users.txt"
            self._write_private(dictionary, zenoh_access.dictionary_text(self.passwords))
            for role, password in self.passwords.items():
                self._write_private(self.password_file(role), password + "\n")
        config = zenoh_access.router_config([self.endpoint], self.namespace,
                                            None if dictionary is None else str(dictionary), None)
        config_path = self.secrets_dir / "router.json5"
        self._write_private(config_path, zenoh_access.router_config_json(config))
        environment = {k: v for k, v in os.environ.items() if not k.startswith(ENV_PREFIXES_REPLACED)}
        environment.pop("RUST_LOG", None)
        log = self.router_log_path.open("wb")   # Zenoh's log goes to stdout: both streams to one file
        self.router = subprocess.Popen([sys.executable, "-m", "sitl.run.router", str(config_path)], env=environment,
                                       stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                       start_new_session=True)
        log.close()
        deadline = time.monotonic() + ROUTER_READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.router.poll() is not None:
                raise SessionError(f"the session's Zenoh router exited with {self.router.returncode}: "
                                   f"{self.router_log()[-2000:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.router_port), timeout=0.5):
                    return self
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise SessionError(f"the session's Zenoh router did not listen on {self.endpoint} within "
                           f"{ROUTER_READY_TIMEOUT_S:g} s")

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the router (SIGTERM, then SIGKILL)."""
        router, self.router = self.router, None
        if router is None or router.poll() is not None:
            return
        router.terminate()
        try:
            router.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait(timeout=timeout_s)

    def router_log(self) -> str:
        path = self.router_log_path
        return path.read_text(errors="replace") if path.exists() else ""

    def router_failure(self) -> str | None:
        """Why the session's router is gone while the session runs (issue 25, item 2: the launcher
        watches it like the other processes), or None while it runs (or after ``stop``)."""
        router = self.router
        if router is None or router.poll() is None:
            return None
        code = router.returncode
        how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exited with {code}"
        return (f"the session's Zenoh router ({self.endpoint}) died: {how}; telemetry, the log and ground "
                "commands stopped with it")

    def remove_credentials(self) -> list[str]:
        """After ``stop``: delete the session's password files, user dictionary and router configuration
        (issue 25, item 18: a finished session leaves no secret behind; they are useless once its router
        is gone, but nobody should have to know that). Keeps ``router.log`` (its refusal counts are
        evidence). Returns the names removed."""
        removed = []
        if not self.secrets_dir.is_dir():
            return removed
        for path in sorted(self.secrets_dir.iterdir()):
            if path != self.router_log_path and path.is_file():
                path.unlink()
                removed.append(path.name)
        return removed

    def __enter__(self) -> SitlSession:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- what the processes get --------------------------------------------------------------
    def zenoh_variables(self, role: AccessRole | str) -> dict[str, str]:
        """The ``VFA_ZENOH_*`` variables of ``role``: client of the router, credentials, namespace."""
        variables = {ENV_MODE: "client", ENV_CONNECT: self.endpoint, ENV_LISTEN: "", ENV_NAMESPACE: self.namespace,
                     ENV_CONNECT_TIMEOUT_MS: "10000"}
        if not self.insecure:
            variables[ENV_USER] = AccessRole(role).value
            variables[ENV_PASSWORD_FILE] = str(self.password_file(role))
        return variables

    def environment(self, role: AccessRole | str, base: dict[str, str] | None = None) -> dict[str, str]:
        """The environment of a child process of ``role`` (the parent's, without its Zenoh and key
        variables, plus this session's)."""
        base = dict(os.environ if base is None else base)
        environment = {k: v for k, v in base.items() if not k.startswith(ENV_PREFIXES_REPLACED)}
        environment.update(self.zenoh_variables(role))
        if self.signing_key_hex is not None and AccessRole(role) in (AccessRole.FSW, AccessRole.SIM):
            environment[mavlink_link.ENV_SIGNING_KEY] = self.signing_key_hex
        if self.gcs_signing is not None:   # the session's ground-station key, for the flight software only
            environment.pop(ENV_GCS_SIGNING_KEY, None)
            if self.gcs_signing_key_hex is not None and AccessRole(role) is AccessRole.FSW:
                environment[ENV_GCS_SIGNING_KEY] = self.gcs_signing_key_hex
        environment["PYTHONUNBUFFERED"] = "1"
        return environment

    def settings(self, role: AccessRole | str = AccessRole.GROUND, password: str | None = None) -> ZenohSettings:
        """Settings to open a session of ``role`` in this process (tests, the launcher's ground client);
        ``password`` overrides the role's (to test a wrong one)."""
        if self.insecure:
            return ZenohSettings(mode="client", connect=(self.endpoint,), namespace=self.namespace)
        return ZenohSettings(mode="client", connect=(self.endpoint,), namespace=self.namespace,
                             user=AccessRole(role).value,
                             password=self.passwords[AccessRole(role)] if password is None else password)

    def write_ground_env(self, path: Path) -> Path:
        """``path`` (mode 0600): the ground CLI's variables, inline password (``vfa-ground --env PATH``)."""
        variables = self.zenoh_variables(AccessRole.GROUND)
        variables.pop(ENV_PASSWORD_FILE, None)
        if not self.insecure:
            variables[ENV_PASSWORD] = self.passwords[AccessRole.GROUND]
        lines = [f"# vfa-sitl session {self.session_id}: `vfa-ground --env {path} status`, or `set -a; . {path}; "
                 f"set +a`", *(f"{name}={value}" for name, value in variables.items())]
        self._write_private(path, "\n".join(lines) + "\n")
        return path

    def write_gcs_signing(self, directory: Path) -> Path | None:
        """Beside ``ground.env`` in ``directory`` (issue 25, item 1): ``gcs-signing.passphrase`` (the
        passphrase, one line: QGroundControl's signing key) and ``gcs-signing.mavproxy`` (a MAVProxy
        script, ``mavproxy.py --cmd="script FILE"``, setting the key with ``signing key``, its ``@``
        keeping MAVProxy from echoing the line), both mode 0600; returns the passphrase's path. Without
        a passphrase of its own (no key, or a given one) it writes nothing, removes stale files of an
        earlier session there and returns None."""
        passphrase_path = Path(directory) / GCS_PASSPHRASE_FILE
        script_path = Path(directory) / GCS_MAVPROXY_SCRIPT_FILE
        if self.gcs_passphrase is None:
            passphrase_path.unlink(missing_ok=True)
            script_path.unlink(missing_ok=True)
            return None
        self._write_private(passphrase_path, self.gcs_passphrase + "\n")
        self._write_private(script_path, f"# vfa-sitl session {self.session_id}: the ground-station signing key "
                            f"(mavproxy.py --cmd=\"script {script_path}\")\n@signing key {self.gcs_passphrase}\n")
        self.gcs_passphrase_path, self.gcs_mavproxy_script_path = passphrase_path, script_path
        return passphrase_path

    def remove_gcs_signing(self) -> list[str]:
        """After the session: delete the files of ``write_gcs_signing`` (as ``ground.env``: a finished
        session leaves no secret behind, issue 25, item 18). Returns the names removed."""
        removed = []
        for path in (self.gcs_passphrase_path, self.gcs_mavproxy_script_path):
            if path is not None and path.exists():
                path.unlink()
                removed.append(path.name)
        return removed

    def gcs_instructions(self, gcs: str) -> list[str]:
        """What ``vfa-sitl up`` prints about the ground-station link to ``gcs`` (``udp:HOST:PORT``): who
        may command and a MAVProxy line (and the QGroundControl setting) that does (issue 25, item 1).
        Never the passphrase itself: the lines name its files."""
        listen = gcs.split(":", 1)[1]
        mavproxy = f"mavproxy.py --master=udpin:{listen}"
        if self.gcs_signing_key_hex is None:
            why = "--insecure" if self.insecure else "--gcs-unsigned-loopback"
            return [f"warning: MAVLink ground station: the flight software streams to {gcs}, unsigned ({why}): any "
                    f"process on this machine can command it with a PARAM_SET from loopback; MAVProxy: `{mavproxy}`"]
        if self.gcs_mavproxy_script_path is None:
            return [f"MAVLink ground station: the flight software streams to {gcs}, signed with the "
                    f"{ENV_GCS_SIGNING_KEY} given (only PARAM_SET signed with it are accepted); give the ground "
                    f"station that key (MAVProxy: `signing key PASSPHRASE` of the passphrase it was made from)"]
        path = str(self.gcs_mavproxy_script_path)
        if any(character.isspace() for character in path):
            path = '"' + path + '"'   # MAVProxy splits its commands at blanks, except within double quotes
        script = shlex.quote(f"script {path}")
        return [f"MAVLink ground station: the flight software streams to {gcs}, signed (only signed PARAM_SET are "
                f"accepted); MAVProxy: `{mavproxy} --cmd={script}`",
                f"QGroundControl 4.4 / 5.x: Application Settings, MAVLink 2 Signing: the key is the passphrase in "
                f"{self.gcs_passphrase_path} (docs/ground-station.md)"]

    def describe_gcs(self) -> dict[str, object]:
        """What a summary says about the ground-station link's key (issue 25, item 1)."""
        return {"gcs_signing": self.gcs_signing_key_hex is not None, "gcs_key_given": self.gcs_key_given,
                "gcs_passphrase_file": None if self.gcs_passphrase_path is None else str(self.gcs_passphrase_path),
                "gcs_mavproxy_script": None if self.gcs_mavproxy_script_path is None
                else str(self.gcs_mavproxy_script_path)}

    def describe(self) -> dict[str, object]:
        """What a summary says about the session."""
        return {"session_id": self.session_id, "namespace": self.namespace, "router": self.endpoint,
                "zenoh_authentication": not self.insecure, "zenoh_acl": not self.insecure,
                "signing": self.signing_key_hex is not None, "signing_key_given": self.signing_key_given,
                "auth_refused": count_auth_refusals(self.router_log())}


COMPOSE_NAMESPACE = f"{NAMESPACE_PREFIX}/compose"
COMPOSE_SECRETS_IN_CONTAINER = "/run/secrets"


def write_deployment_secrets(directory: Path, namespace: str = COMPOSE_NAMESPACE,
                             listen: str = "tcp/0.0.0.0:7447") -> list[Path]:
    """Fresh credentials for a deployment (``vfa-sitl secrets DIR``; compose reads them as Docker
    secrets): the MAVLink key, one Zenoh password per role, the router's user dictionary and its
    configuration (auth, ACL of ``proto.zenoh_access``, no scouting, no REST). The directory is mode
    0700 (nobody else on the host gets in); the files are 0644 so that the containers' unprivileged
    user can read the bind-mounted secrets. Existing files are replaced (key rotation: rerun, then
    ``docker compose up`` again)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    passwords = zenoh_access.new_passwords()
    files = {"mavlink.key": secrets.token_hex(mavlink_link.SIGNING_KEY_BYTES) + "\n",
             "zenoh-users.txt": zenoh_access.dictionary_text(passwords),
             **{f"zenoh-{role.value}.password": password + "\n" for role, password in passwords.items()}}
    config = zenoh_access.router_config([listen], namespace, f"{COMPOSE_SECRETS_IN_CONTAINER}/zenoh_users", None)
    files["zenoh-router.json5"] = zenoh_access.router_config_json(config)
    written = []
    for name, text in files.items():
        path = directory / name
        write_file(path, text, 0o644)
        written.append(path)
    return written
