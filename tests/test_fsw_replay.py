"""Issue 27, item 2: `vfa-fsw replay LOG.mcap` feeds a run's logged sensor samples and ground commands into
the flight-software core open loop and compares its surface commands with the logged ones: bit for bit with
the same code and table (exit 0), the first divergence and the deviation otherwise (exit 1), a clear
refusal of bad input (exit 2). One `vfa-sitl run` log (real processes, real sockets, a real MCAP) serves the
replays; the comparison arithmetic has a fast test of its own."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fsw.replay import SURFACE_CHANNELS, SurfaceComparison

SCENARIO = """
[scenario]
name = "replay-short"
duration_s = 20.0
evaluation_start_s = 5.0
[trim]
eta_deg = 10.0
[actuator]
time_constant_s = 1.5
[uncertainty]
preset = "seed"
scale = 0.3
[[commands]]
time_s = 0.0
eta_deg = 10.0
[[commands]]
time_s = 0.0
az = 0.0
[[commands]]
time_s = 4.0
az = -1.0
[[commands]]
time_s = 12.0
az = -2.0
"""


def _replay(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fsw.cli", "replay", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def flown_run(tmp_path_factory: pytest.TempPathFactory, small_gain_table_path: Path) -> dict:
    """One lockstep `vfa-sitl run` of a 20 s scenario with four ground commands: its --json summary."""
    directory = tmp_path_factory.mktemp("replay-run")
    scenario = directory / "replay-short.toml"
    scenario.write_text(SCENARIO)
    run = subprocess.run([sys.executable, "-m", "sitl.cli", "run", str(scenario), "--controller", "rd2", "--gains",
                          str(small_gain_table_path), "--out", str(directory / "run"), "--json"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    # where a run on the default table has it (vfa-sitl run copies it into --out): replay finds it there
    shutil.copyfile(small_gain_table_path, directory / "run" / "gain-table.json")
    return summary


def _control_messages(log: Path) -> list:
    from mcap.reader import make_reader

    from proto.generated import vfa_pb2
    from proto.topics import CONTROL_KEY

    with log.open("rb") as stream:
        return [vfa_pb2.ControlTelemetry.FromString(message.data)
                for _, _, message in make_reader(stream).iter_messages(topics=[CONTROL_KEY])]


# --- (d) the comparison arithmetic (fast lane) -------------------------------------------------------------

def test_the_comparison_counts_differences_bit_for_bit() -> None:
    comparison = SurfaceComparison()
    same = [0.0, 0.1, -0.2, 0.0, 30.0]
    assert comparison.add(0, same, list(same))
    assert comparison.identical and comparison.first_divergence is None
    assert comparison.add(10_000, [0.0, 0.1, -0.2, 0.0, 30.0], [0.0, 0.1 + 1e-18, -0.2, 0.0, 30.0])  # the same double
    changed = [0.0, math.nextafter(0.1, 1.0), -0.2, 0.0, 30.0]
    assert not comparison.add(20_000, same, changed)
    assert not comparison.add(30_000, same, [0.0, 0.1, -0.2 + 1e-6, 0.0, 31.5])
    assert not comparison.add(40_000, same, [-0.0, 0.1, -0.2, 0.0, 30.0])       # -0.0 is not 0.0 bit for bit
    assert comparison.periods == 5 and comparison.periods_differing == 3 and not comparison.identical
    first = comparison.first_divergence
    assert first is not None and (first.sim_time_us, first.channel, first.logged) == (20_000, "d_ao", 0.1)
    assert first.replayed == math.nextafter(0.1, 1.0)
    assert first.to_dict()["sim_time_s"] == 0.02 and first.to_dict()["unit"] == "rad"
    largest = comparison.max_abs_difference
    assert largest["thrust"] == 1.5 and largest["d_ec"] == pytest.approx(1e-6, rel=1e-9)
    assert largest["d_ao"] == math.nextafter(0.1, 1.0) - 0.1 and largest["d_ac"] == 0.0 and largest["d_eo"] == 0.0


def test_the_comparison_handles_nan_and_refuses_a_wrong_width() -> None:
    comparison = SurfaceComparison()
    nan = [math.nan] * len(SURFACE_CHANNELS)
    assert comparison.add(0, nan, list(nan))
    assert not comparison.add(1, nan, [0.0] * len(SURFACE_CHANNELS))
    assert comparison.max_abs_difference["d_ac"] == math.inf
    with pytest.raises(ValueError, match="expected 5 values per side, got 4 logged"):
        comparison.add(2, [0.0] * 4, [0.0] * 5)


# --- (a) the same code and table: bit for bit ---------------------------------------------------------------

@pytest.mark.sitl
def test_a_run_replays_bit_for_bit(flown_run: dict) -> None:
    log, gains = Path(flown_run["log"]), flown_run["gain_table"]
    result = _replay(str(log), "--gains", gains, "--json")
    assert result.returncode == 0, result.stderr + result.stdout
    report = json.loads(result.stdout)
    control = _control_messages(log)
    assert report["identical"] is True and report["first_divergence"] is None and report["periods_differing"] == 0
    assert report["periods"] == len(control) == flown_run["fsw"]["steps"]
    assert report["commands_applied"] == flown_run["fsw"]["commands_applied"] == 4
    assert report["gain_table_sha256"]["equal"] is True and report["version"]["equal"] is True
    assert set(report["max_abs_difference"]) == set(SURFACE_CHANNELS)
    assert all(value == 0.0 for value in report["max_abs_difference"].values())
    assert report["log"] == str(log) and report["wall_time_s"] > 0
    # without --json: a human summary with units; the table found beside the log when not given
    text = _replay(str(log))
    assert text.returncode == 0, text.stderr
    assert "identical: every period's five surface commands equal the logged ones bit for bit" in text.stdout
    assert f"replayed {len(control)} control periods" in text.stdout and "4 ground commands applied" in text.stdout


# --- (b) a deliberate change: the first divergence -----------------------------------------------------------

@pytest.mark.sitl
def test_a_doubled_adaptation_rate_diverges_where_adaptation_acts(flown_run: dict) -> None:
    log, gains = Path(flown_run["log"]), flown_run["gain_table"]
    gamma_m = flown_run["adaptation"]["gamma_m"]
    result = _replay(str(log), "--gains", gains, "--adaptation", f"gamma_m={2 * gamma_m!r}", "--json")
    assert result.returncode == 1, result.stderr + result.stdout
    report = json.loads(result.stdout)
    control = _control_messages(log)
    assert report["identical"] is False and report["adaptation_override"] == {"gamma_m": 2 * gamma_m}
    first = report["first_divergence"]
    # at trim the output error is 0 and the estimates do not move: adaptation acts once the first A_z step
    # (4 s) opens an error, on the controlled inputs u_p = [d_ao, d_ec] (d_ac, d_eo and thrust stay at trim)
    assert first["sim_time_s"] * 1e6 > control[0].sim_time_us and first["sim_time_s"] >= 4.0
    assert first["channel"] in ("d_ao", "d_ec")
    assert first["logged"] != first["replayed"]
    assert 0 < report["periods_differing"] <= report["periods"] == len(control)
    assert report["max_abs_difference"]["d_ao"] > 0 or report["max_abs_difference"]["d_ec"] > 0
    assert report["max_abs_difference"]["thrust"] == 0.0
    text = _replay(str(log), "--gains", gains, "--adaptation", f"gamma_m={2 * gamma_m!r}")
    assert text.returncode == 1
    assert f"DIVERGED: first at sim t={first['sim_time_s']:.6f} s on {first['channel']}: logged" in text.stdout
    assert " rad" in text.stdout and "periods differ; max |difference|" in text.stdout


# --- (c) bad input: exit 2 naming the problem ----------------------------------------------------------------

@pytest.mark.sitl
def test_bad_input_is_refused_naming_the_problem(tmp_path: Path, flown_run: dict) -> None:
    from mcap.writer import Writer

    from proto.generated import vfa_pb2
    from proto.schemas import file_descriptor_set
    from proto.topics import CONTROL_KEY

    log, gains = flown_run["log"], flown_run["gain_table"]
    not_mcap = tmp_path / "notes.csv"
    not_mcap.write_text("t,az\n0,0\n")
    result = _replay(str(not_mcap), "--gains", gains)
    assert result.returncode == 2 and "notes.csv: not an MCAP file" in result.stderr, result.stderr

    result = _replay(str(tmp_path / "missing.mcap"), "--gains", gains)
    assert result.returncode == 2 and "missing.mcap: cannot read" in result.stderr, result.stderr

    without_config = tmp_path / "no-config.mcap"
    with without_config.open("wb") as stream:
        writer = Writer(stream)
        writer.start()
        schema = writer.register_schema("vfa.ControlTelemetry", "protobuf",
                                        file_descriptor_set(vfa_pb2.ControlTelemetry).SerializeToString())
        channel = writer.register_channel(CONTROL_KEY, "protobuf", schema)
        for seq in range(3):
            payload = vfa_pb2.ControlTelemetry(sim_time_us=seq * 10_000, seq=seq).SerializeToString()
            writer.add_message(channel, seq * 10_000_000, payload, seq * 10_000_000, seq)
        writer.finish()
    result = _replay(str(without_config), "--gains", gains, "--json")
    assert result.returncode == 2 and result.stdout == ""
    assert "no-config.mcap: no vfa/fsw/config message" in result.stderr, result.stderr
    assert "run configuration" in result.stderr

    result = _replay(log, "--gains", gains, "--adaptation", "gamma_warp=2")
    assert result.returncode == 2 and "unknown field 'gamma_warp'" in result.stderr, result.stderr
    result = _replay(log, "--gains", gains, "--adaptation", "gamma_m=-1")
    assert result.returncode == 2 and "--adaptation.gamma_m: must be a finite number > 0" in result.stderr
    bad_gains = tmp_path / "gains.json"
    bad_gains.write_text("{not json")
    result = _replay(log, "--gains", str(bad_gains))
    assert result.returncode == 2 and "--gains: gain table" in result.stderr and "not valid JSON" in result.stderr
