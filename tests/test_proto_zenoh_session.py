"""proto/zenoh_session.py: settings from roles, environment and flags; real loopback sessions."""

from __future__ import annotations

import argparse
import threading
import time

import pytest

from proto.generated import vfa_pb2
from proto.topics import CONTROL_KEY, TOPIC_BY_KEY
from proto.zenoh_session import (
    ENV_CONNECT,
    ENV_LISTEN,
    ENV_MODE,
    Role,
    TopicPublisher,
    ZenohSettings,
    ZenohSettingsError,
    add_zenoh_arguments,
    default_settings,
    free_loopback_port,
    loopback_endpoint,
    open_session,
    peer_settings,
    settings_from_args,
    settings_from_env,
)


def test_default_settings_are_loopback_peers_that_meet_directly() -> None:
    fsw, sim, logger, ground = (default_settings(role) for role in Role)
    assert fsw.mode == sim.mode == logger.mode == ground.mode == "peer"
    assert not fsw.multicast_scouting
    assert fsw.listen == ("tcp/127.0.0.1:7447",) and set(fsw.connect) == {*sim.listen, *logger.listen}
    assert ground.listen == () and set(ground.connect) == {*fsw.listen, *sim.listen, *logger.listen}


def test_environment_selects_client_mode_to_a_router() -> None:
    settings = settings_from_env(Role.FSW, {ENV_MODE: "client", ENV_CONNECT: "tcp/zenoh-router:7447"})
    assert (settings.mode, settings.listen, settings.connect) == ("client", (), ("tcp/zenoh-router:7447",))
    settings.to_config()  # every key it inserts exists in zenoh's configuration


def test_environment_and_flags_override_endpoints_in_that_order() -> None:
    environ = {ENV_LISTEN: "tcp/127.0.0.1:1000", ENV_CONNECT: ""}
    assert settings_from_env(Role.SIM, environ).listen == ("tcp/127.0.0.1:1000",)
    assert settings_from_env(Role.SIM, environ).connect == ()
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    args = parser.parse_args(["--zenoh-listen=", "--zenoh-connect", "tcp/127.0.0.1:2000,tcp/127.0.0.1:2001"])
    with pytest.raises(ZenohSettingsError, match="VFA_ZENOH_USER"):   # authentication is on by default
        settings_from_args(args, Role.SIM, environ)
    settings = settings_from_args(args, Role.SIM, {**environ, "VFA_ZENOH_USER": "sim", "VFA_ZENOH_PASSWORD": "pw"})
    assert settings.listen == () and settings.connect == ("tcp/127.0.0.1:2000", "tcp/127.0.0.1:2001")
    assert settings.authenticated and settings.user == "sim"
    args.insecure = True   # the tool's --insecure: no credentials needed
    assert not settings_from_args(args, Role.SIM, environ).authenticated


def test_credentials_and_namespace_from_the_environment(tmp_path) -> None:
    password_file = tmp_path / "pw"
    password_file.write_text("secret\n")
    settings = settings_from_env(Role.GROUND, {"VFA_ZENOH_USER": "ground",
                                               "VFA_ZENOH_PASSWORD_FILE": str(password_file),
                                               "VFA_ZENOH_NAMESPACE": "sitl/s0123abcd"})
    assert (settings.user, settings.password, settings.namespace) == ("ground", "secret", "sitl/s0123abcd")
    assert "secret" not in repr(settings) and "secret" not in settings.describe()
    settings.to_config()
    for environ, named in (({"VFA_ZENOH_USER": "ground"}, "password"),
                           ({"VFA_ZENOH_PASSWORD": "x"}, "VFA_ZENOH_USER"),
                           ({"VFA_ZENOH_USER": "g", "VFA_ZENOH_PASSWORD_FILE": str(tmp_path / "missing")}, "missing"),
                           ({"VFA_ZENOH_NAMESPACE": "bad ns/*"}, "VFA_ZENOH_NAMESPACE")):
        with pytest.raises(ZenohSettingsError, match=named):
            settings_from_env(Role.GROUND, environ)


@pytest.mark.parametrize(
    ("environ", "named"),
    [({ENV_MODE: "router"}, ENV_MODE), ({ENV_CONNECT: "127.0.0.1:7447"}, ENV_CONNECT),
     ({ENV_LISTEN: "tcp/nohostport"}, ENV_LISTEN), ({ENV_MODE: "client", ENV_CONNECT: ""}, "connect")],
)
def test_bad_settings_name_the_variable(environ: dict[str, str], named: str) -> None:
    with pytest.raises(ZenohSettingsError, match=named):
        settings_from_env(Role.FSW, environ)


def test_topic_publisher_numbers_messages_and_a_peer_receives_them() -> None:
    port = free_loopback_port()
    with open_session(peer_settings(listen_ports=[port])) as receiver_session, \
            open_session(peer_settings(connect_ports=[port])) as sender_session:
        received: list[vfa_pb2.ControlTelemetry] = []
        three = threading.Event()

        def on_sample(sample: object) -> None:
            received.append(vfa_pb2.ControlTelemetry.FromString(sample.payload.to_bytes()))  # type: ignore[attr-defined]
            if len(received) == 3:
                three.set()

        subscriber = receiver_session.declare_subscriber(CONTROL_KEY, on_sample)
        publisher = TopicPublisher(sender_session, TOPIC_BY_KEY[CONTROL_KEY])
        deadline = time.monotonic() + 5
        while not publisher.has_subscribers and time.monotonic() < deadline:
            time.sleep(0.02)
        for step in range(3):
            publisher.publish(vfa_pb2.ControlTelemetry(sim_time_us=10_000 * step, seq=99))
        assert three.wait(5)
        assert [m.seq for m in received] == [0, 1, 2]
        assert [m.sim_time_us for m in received] == [0, 10_000, 20_000]
        with pytest.raises(TypeError, match="vfa.ControlTelemetry"):
            publisher.publish(vfa_pb2.Truth())
        subscriber.undeclare()


def test_client_mode_session_reaches_a_listening_peer() -> None:
    port = free_loopback_port()
    client = ZenohSettings(mode="client", connect=(loopback_endpoint(port),), connect_timeout_ms=3000)
    with open_session(peer_settings(listen_ports=[port])) as peer:
        queryable = peer.declare_queryable("vfa/test/echo", lambda query: query.reply("vfa/test/echo", b"pong"))
        with open_session(client) as client_session:
            replies = [reply.ok.payload.to_bytes() for reply in client_session.get("vfa/test/echo", timeout=3)
                       if reply.ok is not None]
        queryable.undeclare()
    assert replies == [b"pong"]


def test_lockstep_telemetry_is_lossless_and_real_time_drops() -> None:
    """Lockstep publishers block on a slow subscriber (the log stays complete); real-time ones drop
    (a deadline never waits): TopicPublisher, and both processes' telemetry as they build it."""
    import zenoh

    from fsw.telemetry import FswTelemetry
    from simulator.telemetry import SimulatorTelemetry

    with open_session(peer_settings(listen_ports=[free_loopback_port()])) as session:
        assert TopicPublisher(session, TOPIC_BY_KEY[CONTROL_KEY])._publisher.congestion_control == \
            zenoh.CongestionControl.DROP
        assert TopicPublisher(session, TOPIC_BY_KEY[CONTROL_KEY], lossless=True)._publisher.congestion_control == \
            zenoh.CongestionControl.BLOCK
        for lossless, expected in ((True, zenoh.CongestionControl.BLOCK), (False, zenoh.CongestionControl.DROP)):
            fsw = FswTelemetry(session, lossless=lossless)
            assert fsw.publishers and all(p._publisher.congestion_control == expected for p in fsw.publishers.values())
            sim = SimulatorTelemetry(session, lossless=lossless)
            assert all(p._publisher.congestion_control == expected for p in (sim.truth, sim.events, sim.link))
