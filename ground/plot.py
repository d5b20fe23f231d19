"""`vfa-ground plot`: the MCAP front end of :mod:`ground.plots` (Fig. 1/2 style plots of a SITL log).

``plot_log(LOG.mcap, FILE.png)`` decodes the log (:func:`read_log`), turns it into arrays
(:func:`run_series`) and has :func:`ground.plots.plot_run` draw, against simulation time:

1. dihedral eta and its command (deg), with the plant truth when the log has it;
2. vertical acceleration A_z and its command (ft/s^2);
3. the controlled inputs u_p = [d_ao, d_ec] the flight software commanded (deg, from trim);
4. to 7. the Frobenius norms of the adaptive parameters Lambda, Psi_1, Psi_2 and Psi_m, one panel each
   with its own y scale (issue 25, item 16: on one scale the Psi norms lay flat under ||Lambda||).

Failsafe intervals are shaded and controller mode changes marked. The log is read with the standard
``mcap`` reader and ``mcap_protobuf``'s decoder, from the schemas in the file; a log whose writer was
killed (no summary section) is read up to its last complete record (``vfa-ground recover`` makes a
finished file of it). A file that is not MCAP (no MCAP magic bytes) is refused as such
(:class:`NotMcapError`, issue 25, item 13), not read as a log without messages.
"""

from __future__ import annotations

import math
import struct
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory

from ground.plots import NORM_KEYS, RunSeries, plot_run
from ground.recover import mcap_magic_problem
from proto.topics import ADAPTATION_KEY, CONTROL_KEY, CONTROLLER_MODE_NAME_BY_VALUE, TRUTH_KEY


class PlotError(RuntimeError):
    """The log cannot be plotted; the message says what is missing."""


class NotMcapError(PlotError):
    """The file is not an MCAP file at all (bad input, not an empty log)."""


@dataclass
class LogContents:
    """Decoded messages per channel topic: lists of (simulation time in s, message)."""

    path: Path
    messages: dict[str, list[tuple[float, Any]]] = field(default_factory=lambda: defaultdict(list))
    truncated: bool = False
    truncation_error: str = ""

    def count(self, topic: str) -> int:
        """Number of messages on ``topic``."""
        return len(self.messages.get(topic, ()))


def read_log(path: Path) -> LogContents:
    """Decode every message of an MCAP log (indexed, or truncated by a killed writer);
    :class:`NotMcapError` when ``path`` is not an MCAP file."""
    problem = mcap_magic_problem(path)
    if problem is not None:
        raise NotMcapError(problem)
    contents = LogContents(path=path)
    with open(path, "rb") as stream:
        try:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            if reader.get_summary() is None:
                raise McapError("no summary section")
            for _schema, channel, _message, decoded in reader.iter_decoded_messages(log_time_order=True):
                contents.messages[channel.topic].append((decoded.sim_time_us / 1e6, decoded))
            return contents
        except (McapError, EOFError, ValueError, OSError, struct.error):  # no footer or summary: truncated
            contents.messages.clear()
    contents.truncated = True
    with open(path, "rb") as stream:
        streaming = NonSeekingReader(stream, decoder_factories=[DecoderFactory()])
        try:
            for _schema, channel, _message, decoded in streaming.iter_decoded_messages(log_time_order=False):
                contents.messages[channel.topic].append((decoded.sim_time_us / 1e6, decoded))
        except Exception as error:  # the cut end of a killed writer's file surfaces in many forms
            contents.truncation_error = f"{type(error).__name__}: {error}"
    for series in contents.messages.values():
        series.sort(key=lambda item: item[0])
    return contents


def run_series(contents: LogContents) -> RunSeries:
    """The arrays :func:`ground.plots.plot_run` draws, from a decoded log (control telemetry, truth and
    adaptation channels); :class:`PlotError` when the log has no control telemetry."""
    control = contents.messages.get(CONTROL_KEY, [])
    if not control:
        topics = ", ".join(sorted(contents.messages)) or "none"
        raise PlotError(f"{contents.path}: no messages on {CONTROL_KEY} (topics in the log: {topics})")
    telemetry = [message for _, message in control]
    u_cmd = np.array([[m.u_cmd[index] if len(m.u_cmd) > index else math.nan for index in range(2)]
                      for m in telemetry], dtype=float)
    truth = contents.messages.get(TRUTH_KEY, [])
    adaptation = contents.messages.get(ADAPTATION_KEY, [])
    return RunSeries(
        time_s=np.array([time_s for time_s, _ in control], dtype=float),
        eta=np.array([m.eta for m in telemetry], dtype=float),
        eta_cmd=np.array([m.eta_cmd for m in telemetry], dtype=float),
        az=np.array([m.az for m in telemetry], dtype=float),
        az_cmd=np.array([m.az_cmd for m in telemetry], dtype=float),
        u_cmd=u_cmd.reshape(len(telemetry), 2),
        failsafe=np.array([m.failsafe for m in telemetry], dtype=bool),
        mode=[CONTROLLER_MODE_NAME_BY_VALUE.get(m.mode, "unspecified") for m in telemetry],
        truth_time_s=np.array([t for t, _ in truth], dtype=float),
        truth_eta=np.array([m.state.eta for _, m in truth], dtype=float),
        norms_time_s=np.array([t for t, _ in adaptation], dtype=float),
        norms={key: np.array([getattr(m, key) for _, m in adaptation], dtype=float) for key in NORM_KEYS}
        if adaptation else {},
    )


def plot_log(log_path: Path, out_path: Path, title: str | None = None) -> Path:
    """Draw the Fig. 1/2 style plot of ``log_path`` into the PNG ``out_path``; return it."""
    contents = read_log(log_path)
    heading = (title or log_path.name) + (" (truncated log)" if contents.truncated else "")
    return plot_run(run_series(contents), out_path, heading, norms_missing=f"no {ADAPTATION_KEY} messages in the log")
