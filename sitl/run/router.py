"""The Zenoh router of a SITL session: ``python -m sitl.run.router CONFIG.json`` (project issue 10).

Zenoh's own router mode through ``eclipse-zenoh`` (``zenoh.open`` with ``mode: "router"``), with the
configuration ``proto.zenoh_access.router_config`` writes: loopback listener, no scouting, no REST
API, user/password authentication and the ACL. It prints ``vfa-sitl router: listening on ...`` on
stdout once it accepts connections and runs until SIGINT/SIGTERM.

Zenoh logs (to stdout) at ``warn``, and the connection handshakes at ``debug`` (``RUST_LOG``, default
``LOG_FILTER``): a refused user or password appears there as ``UsrPwd extension ... Invalid ...``,
once per handshake (a client retries a few times before it gives up), which ``count_auth_refusals``
counts (the launcher puts the count in the run summary, ``session.auth_refused``).
"""

from __future__ import annotations

import os
import signal
import sys
import threading

from proto.exit_codes import EXIT_OK, EXIT_USAGE

LOG_FILTER = "warn,zenoh_transport::unicast::establishment=debug"
CLOSE_TIMEOUT_S = 2.0
_AUTH_REFUSED_MARKERS = ("UsrPwd extension", "Invalid")


def count_auth_refusals(log_text: str) -> int:
    """How many connection attempts the router's log shows refused by user/password authentication."""
    return sum(1 for line in log_text.splitlines() if all(marker in line for marker in _AUTH_REFUSED_MARKERS))


def main(argv: list[str] | None = None) -> int:
    import zenoh

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m sitl.run.router CONFIG.json", file=sys.stderr)
        return EXIT_USAGE
    config_path = args[0]
    os.environ.setdefault("RUST_LOG", LOG_FILTER)
    zenoh.try_init_log_from_env()
    try:
        config = zenoh.Config.from_file(config_path)
        session = zenoh.open(config)
    except (zenoh.ZError, OSError, ValueError) as error:
        print(f"vfa-sitl router: error: {config_path}: {error}", file=sys.stderr)
        return EXIT_USAGE
    stop = threading.Event()
    for signal_number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signal_number, lambda *_: stop.set())
    listen = config.get_json("listen/endpoints")
    print(f"vfa-sitl router: listening on {listen}", flush=True)
    while not stop.wait(0.2):
        pass
    # Closing a router with clients still attached may wait on them: bounded, nothing is lost here.
    closer = threading.Thread(target=session.close, daemon=True)
    closer.start()
    closer.join(CLOSE_TIMEOUT_S)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(EXIT_OK)


if __name__ == "__main__":
    raise SystemExit(main())
