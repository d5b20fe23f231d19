"""Exit codes of every command-line tool of the service (vfa-sim, vfa-fsw, vfa-ground, vfa-sitl),
defined once (docs/sitl-processes.md)."""

EXIT_OK = 0          # done: the run ended as it should, the command was accepted, the check passed
EXIT_FAILED = 1      # the work failed: the peer was never heard or fell silent, a design check failed,
                     # the flight software rejected the command
EXIT_USAGE = 2       # bad input: flags, files, keys, a peer with another rate or clock
EXIT_NO_ANSWER = 3   # vfa-ground: nobody answered (no flight software on the Zenoh session)
