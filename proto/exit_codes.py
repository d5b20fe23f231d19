"""Exit codes of every command-line tool of the service (vfa-sim, vfa-fsw, vfa-ground, vfa-sitl),
defined once (docs/sitl-processes.md)."""

EXIT_OK = 0          # done: the run ended as it should, the command was accepted, the check passed
EXIT_FAILED = 1      # the work failed: the peer was never heard or fell silent, a design check failed,
                     # the flight software rejected the command
EXIT_USAGE = 2       # bad input: flags, files, keys, a peer with another rate or clock
EXIT_NO_ANSWER = 3   # vfa-ground: nobody answered (no flight software on the Zenoh session)
EXIT_PEER_LOST = 4   # vfa-sim / vfa-fsw: the peer process died or fell silent for --peer-timeout during the run
EXIT_INTERRUPTED = 130   # Ctrl-C (SIGINT) before the work was done: 128 + SIGINT, the shells' convention


def path_error(error: OSError) -> str:
    """``PATH: what is wrong`` of a failed file operation, for a CLI error message (exit 2)."""
    path = error.filename if error.filename is not None else "(path)"
    other = f" -> {error.filename2}" if getattr(error, "filename2", None) else ""
    return f"{path}{other}: {error.strerror or error}"
