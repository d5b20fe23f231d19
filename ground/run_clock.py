"""The clock of a log: MCAP and Foxglove ``log_time`` = the run's wall-clock start + simulation time
(project issue 13; docs/sitl-contracts.md, "Clocks").

Every payload carries its simulation time (``sim_time_us``, field 1 of every topic,
``proto.topics``). A viewer such as Foxglove shows ``log_time`` as a date, so a log on simulation
time from 0 shows the year 1970 and two logs never line up. A ground client (the MCAP logger, the
Foxglove live bridge) therefore puts every message at ``run_start_unix_ns + sim_time_us * 1000``:

- ``run_start_unix_ns`` is fixed by the first message the client receives: its wall-clock receive
  time (ns since the Unix epoch) minus its simulation time. A logger that joins mid-run gets the
  same start as one there from the beginning, up to the transport delay of that first message.
- It never changes afterwards, so ``log_time`` keeps the order and the spacing of simulation time
  exactly: in lockstep (faster or slower than real time) log time runs at the simulation's pace,
  not the wall clock's. The wall-clock receive time of each message is MCAP's ``publish_time``.
- The simulation time stays in every message (``sim_time_us``) and in the metadata; tools that
  compute with time (``vfa-ground plot``, the launcher's checks) read ``sim_time_us``, never
  ``log_time``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass


@dataclass
class RunClock:
    """Maps simulation time to log time, anchored on the first message seen (see the module)."""

    run_start_unix_ns: int | None = None

    def log_time_ns(self, sim_time_us: int, receive_time_ns: int | None = None) -> int:
        """``run_start_unix_ns + sim_time_us * 1000``; the first call fixes the start from its
        receive time (default: now)."""
        sim_time_ns = int(sim_time_us) * 1000
        if self.run_start_unix_ns is None:
            received = time.time_ns() if receive_time_ns is None else int(receive_time_ns)
            self.run_start_unix_ns = max(0, received - sim_time_ns)
        return self.run_start_unix_ns + sim_time_ns

    def describe(self) -> dict[str, str]:
        """The clock, for an MCAP metadata record (``vfa.clock``)."""
        return {
            "log_time": "run_start_unix_ns + sim_time_us * 1000 (ns since the Unix epoch)",
            "run_start_unix_ns": "" if self.run_start_unix_ns is None else str(self.run_start_unix_ns),
            "run_start_source": "first message received: its wall-clock receive time minus its sim_time_us",
            "sim_time": "sim_time_us, field 1 of every message (simulation time, us from the run's start)",
            "publish_time": "the client's wall-clock receive time in ns since the Unix epoch",
        }
