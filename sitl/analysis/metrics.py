"""Tracking metrics and the divergence rule of a scenario run (the seed study's summary).

- az_rms_error: RMS of A_z - A_z_cmd for t >= the scenario's evaluation start;
- eta_max_error_deg: max |eta - eta_cmd| over the same window;
- az_peak_error: max |A_z - A_z_cmd| over the whole run;
- eta_peak_error_deg: max |eta - eta_cmd| over the whole run (the transients of the first steps);
- diverged (rule in simulator/envelope.py): anything non-finite, |eta - eta_trim| > 10 deg, |alpha| > 20 deg, V outside
  [20, 150] ft/s, or the run stopped early.
"""

from __future__ import annotations

import numpy as np

#: The tracking metrics of a run summary (the keys :func:`tracking_summary` returns).
METRICS = ("az_rms_error", "eta_max_error_deg", "az_peak_error", "eta_peak_error_deg")


def tracking_summary(time_s: np.ndarray, az: np.ndarray, az_cmd: np.ndarray, eta: np.ndarray,
                     eta_cmd: np.ndarray, evaluation_start_s: float) -> dict:
    err = az - az_cmd
    window = time_s >= evaluation_start_s - 1e-9
    if not np.any(window):
        rms = float("nan")
        eta_max = float("nan")
    else:
        rms = float(np.sqrt(np.mean(err[window] ** 2)))
        eta_max = float(np.degrees(np.max(np.abs(eta[window] - eta_cmd[window]))))
    peak = float(np.max(np.abs(err))) if err.size else float("nan")
    eta_peak = float(np.degrees(np.max(np.abs(eta - eta_cmd)))) if eta.size else float("nan")
    return {"az_rms_error": rms, "eta_max_error_deg": eta_max, "az_peak_error": peak, "eta_peak_error_deg": eta_peak}


#: The tracking targets of the seed study (issue 8): a run "tracks" if it stays in the envelope with
#: az_rms_error <= 0.3 ft/s^2 and eta_max_error <= 1 deg.
AZ_RMS_TARGET_FT_S2 = 0.3
ETA_MAX_TARGET_DEG = 1.0


def tracks(summary: dict) -> bool:
    """True if a run summary (or a map row) meets the tracking targets above."""
    az, eta = summary.get("az_rms_error"), summary.get("eta_max_error_deg")
    return (not summary["diverged"] and az is not None and eta is not None and bool(np.isfinite(az))
            and az <= AZ_RMS_TARGET_FT_S2 and eta <= ETA_MAX_TARGET_DEG)


def json_safe(value):
    """A summary with NaN and infinities replaced by None (strict JSON), recursively."""
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def wall_times(total_s: float, setup_s: float, sim_time_s: float) -> dict[str, float]:
    """The wall-clock figures of a run's summary, each named for what it covers (issue 25, item 15):
    ``wall_time_s`` the whole run, ``setup_wall_time_s`` what came before the flight (router, logger,
    kernels, processes, commands queued; in-process: the trim and the schedule), ``flight_wall_time_s``
    the flight; the speed factors are simulated time over the flight's wall time and over the whole run's."""
    flight_s = max(total_s - setup_s, 1e-9)
    return {"wall_time_s": total_s, "setup_wall_time_s": setup_s, "flight_wall_time_s": flight_s,
            "speed_factor_flight": sim_time_s / flight_s,
            "speed_factor_including_setup": sim_time_s / max(total_s, 1e-9)}
