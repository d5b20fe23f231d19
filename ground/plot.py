"""Plots of a SITL log in the style of the seed's Fig. 1 and Fig. 2.

``plot_log(LOG.mcap, FILE.png)`` draws, against simulation time:

1. dihedral eta and its command (deg), with the plant truth when the log has it;
2. vertical acceleration A_z and its command (ft/s^2);
3. the controlled inputs u_p = [d_ao, d_ec] the flight software commanded (deg, from trim);
4. the norms of the adaptive parameters (Lambda, Psi1, Psi2, Psi_m).

Failsafe intervals are shaded and controller mode changes marked; rendering uses matplotlib's
Agg canvas directly (no pyplot, no display). The log is read with the
standard ``mcap`` reader and ``mcap_protobuf``'s decoder, from the schemas in the file; a log
whose writer was killed (no summary section) is read up to its last complete record.
"""

from __future__ import annotations

import math
import struct
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory

from proto.topics import ADAPTATION_KEY, CONTROL_KEY, CONTROLLER_MODE_NAME_BY_VALUE, TRUTH_KEY


class PlotError(RuntimeError):
    """The log cannot be plotted; the message says what is missing."""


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
    """Decode every message of an MCAP log (indexed, or truncated by a killed writer)."""
    contents = LogContents(path=path)
    with open(path, "rb") as stream:
        try:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            if reader.get_summary() is None:
                raise McapError("no summary section")
            for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
                contents.messages[channel.topic].append((message.log_time / 1e9, decoded))
            return contents
        except (McapError, EOFError, ValueError, OSError, struct.error):  # no footer or summary: truncated
            contents.messages.clear()
    contents.truncated = True
    with open(path, "rb") as stream:
        streaming = NonSeekingReader(stream, decoder_factories=[DecoderFactory()])
        try:
            for _schema, channel, message, decoded in streaming.iter_decoded_messages(log_time_order=False):
                contents.messages[channel.topic].append((message.log_time / 1e9, decoded))
        except Exception as error:  # the cut end of a killed writer's file surfaces in many forms
            contents.truncation_error = f"{type(error).__name__}: {error}"
    for series in contents.messages.values():
        series.sort(key=lambda item: item[0])
    return contents


def _intervals(times: list[float], flags: list[bool]) -> list[tuple[float, float]]:
    intervals = []
    start = None
    for time_s, flag in zip(times, flags, strict=True):
        if flag and start is None:
            start = time_s
        elif not flag and start is not None:
            intervals.append((start, time_s))
            start = None
    if start is not None:
        intervals.append((start, times[-1]))
    return intervals


def plot_log(log_path: Path, out_path: Path, title: str | None = None) -> Path:
    """Draw the Fig. 1/2 style plot of ``log_path`` into the PNG ``out_path``; return it."""
    contents = read_log(log_path)
    control = contents.messages.get(CONTROL_KEY, [])
    if not control:
        topics = ", ".join(sorted(contents.messages)) or "none"
        raise PlotError(f"{log_path}: no messages on {CONTROL_KEY} (topics in the log: {topics})")
    times = [time_s for time_s, _ in control]
    telemetry = [message for _, message in control]

    figure = Figure(figsize=(10, 11), layout="constrained")
    FigureCanvasAgg(figure)  # Agg renders the PNG; no pyplot, no global backend state
    axes = figure.subplots(4, 1, sharex=True)
    eta_axis, az_axis, input_axis, norm_axis = axes

    eta_axis.plot(times, [math.degrees(m.eta) for m in telemetry], label="eta (measured)")
    eta_axis.plot(times, [math.degrees(m.eta_cmd) for m in telemetry], "--", label="eta command")
    truth = contents.messages.get(TRUTH_KEY, [])
    if truth:
        eta_axis.plot([t for t, _ in truth], [math.degrees(m.state.eta) for _, m in truth], ":",
                      linewidth=1.0, label="eta (truth)")
    eta_axis.set_ylabel("eta (deg)")

    az_axis.plot(times, [m.az for m in telemetry], label="A_z (measured)")
    az_axis.plot(times, [m.az_cmd for m in telemetry], "--", label="A_z command")
    az_axis.set_ylabel("A_z (ft/s$^2$)")

    for index, name in enumerate(("d_ao", "d_ec")):
        values = [math.degrees(m.u_cmd[index]) if len(m.u_cmd) > index else math.nan for m in telemetry]
        input_axis.plot(times, values, label=f"{name} command (from trim)")
    input_axis.set_ylabel("u_p (deg)")

    adaptation = contents.messages.get(ADAPTATION_KEY, [])
    if adaptation:
        adaptation_times = [t for t, _ in adaptation]
        for attribute, label in (("lambda_norm", "||Lambda||"), ("psi1_norm", "||Psi1||"),
                                 ("psi2_norm", "||Psi2||"), ("psi_m_norm", "||Psi_m||")):
            norm_axis.plot(adaptation_times, [getattr(m, attribute) for _, m in adaptation], label=label)
    else:
        norm_axis.text(0.5, 0.5, f"no {ADAPTATION_KEY} messages in the log", ha="center", va="center",
                       transform=norm_axis.transAxes)
    norm_axis.set_ylabel("adaptive parameter norms")
    norm_axis.set_xlabel("simulation time (s)")

    failsafe = _intervals(times, [m.failsafe for m in telemetry])
    previous_mode = None
    mode_changes = []
    for time_s, message in zip(times, telemetry, strict=True):
        if message.mode != previous_mode:
            mode_changes.append((time_s, CONTROLLER_MODE_NAME_BY_VALUE.get(message.mode, "unspecified")))
            previous_mode = message.mode
    for axis in axes:
        for start, end in failsafe:
            axis.axvspan(start, end, color="tab:red", alpha=0.15, linewidth=0)
        for time_s, _ in mode_changes[1:]:
            axis.axvline(time_s, color="grey", linewidth=0.8, linestyle="-.")
        axis.grid(True, alpha=0.3)
        if axis.get_legend_handles_labels()[0]:
            axis.legend(loc="best", fontsize="small")
    modes = ", ".join(f"{name} from {time_s:.1f} s" for time_s, name in mode_changes)
    heading = title or log_path.name
    suffix = " (truncated log)" if contents.truncated else ""
    eta_axis.set_title(f"{heading}{suffix}\ncontroller: {modes}" + (", failsafe shaded" if failsafe else ""))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out_path, dpi=110)
    return out_path
