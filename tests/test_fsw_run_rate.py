"""Issue 26, item 1: the flight software's control rate comes from the scenario the simulator flies
(``vfa-fsw run --scenario``), one default (fsw.run_config.DEFAULT_RATE_HZ) when neither is given, and
a --rate that disagrees with the scenario is refused naming both."""

from __future__ import annotations

from pathlib import Path

import pytest

from fsw.run_config import DEFAULT_RATE_HZ, RunConfigError, resolve_rate_hz

REPO = Path(__file__).resolve().parents[1]


def _scenario(tmp_path: Path, rate_hz: float) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(f'[scenario]\nname = "rate"\nduration_s = 5.0\n[trim]\neta_deg = 10.0\n'
                    f'[simulation]\ncontrol_rate_hz = {rate_hz!r}\n'
                    f'internal_step_s = {1.0 / rate_hz!r}\n')
    return path


def test_the_rate_is_the_scenario_s_or_the_one_default(tmp_path: Path) -> None:
    assert resolve_rate_hz(None, None) == DEFAULT_RATE_HZ
    assert resolve_rate_hz(250.0, None) == 250.0
    assert resolve_rate_hz(None, str(_scenario(tmp_path, 200.0))) == 200.0
    assert resolve_rate_hz(200.0, str(_scenario(tmp_path, 200.0))) == 200.0
    assert resolve_rate_hz(None, str(REPO / "scenarios" / "seed-fig1.toml")) == 100.0


def test_a_rate_against_the_scenario_or_a_bad_scenario_is_refused_naming_it(tmp_path: Path) -> None:
    with pytest.raises(RunConfigError, match=r"--rate: 100 Hz, but --scenario .* flies at 200 Hz"):
        resolve_rate_hz(100.0, str(_scenario(tmp_path, 200.0)))
    with pytest.raises(RunConfigError, match=r"--scenario: .*missing.toml: the scenario file does not exist"):
        resolve_rate_hz(None, str(tmp_path / "missing.toml"))
    with pytest.raises(RunConfigError, match=r"--scenario: .*: Is a directory"):
        resolve_rate_hz(None, str(tmp_path))
    with pytest.raises(RunConfigError, match=r"--scenario: .*simulation.control_rate_hz"):
        resolve_rate_hz(None, str(_scenario(tmp_path, 5.0)))   # below the scenario's 10 Hz bound
