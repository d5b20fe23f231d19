"""Gain-table cache (fsw/gain_cache.py): hits, rebuilds on changed inputs and on bad entries, atomic
writes, the cache location, and `--gains` overriding the cache (sitl/cli.py resolve_gain_table).

The builder is replaced by one that counts its calls and returns the session's prebuilt default table
(with the provenance of the requested parameters), so these tests do not design anything."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
import tempfile
from pathlib import Path

import pytest

from fsw import gain_cache
from fsw.design.parameters import DesignParams
from fsw.gain_table import GainTable, content_hash, load_gain_table, write_gain_table
from simulator.params import load_params


@pytest.fixture
def cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A fresh cache for each test (the session's private one is restored afterwards)."""
    directory = tmp_path / "cache"
    monkeypatch.setenv(gain_cache.CACHE_DIR_ENV, str(directory))
    return directory / "gain-tables"


@pytest.fixture
def builds(monkeypatch: pytest.MonkeyPatch, small_gain_table: GainTable) -> list[DesignParams]:
    """The parameters of every build, in order (the builder returns the prebuilt small table)."""
    calls: list[DesignParams] = []

    def build(params: DesignParams, airframe, progress=None) -> GainTable:
        calls.append(params)
        for eta in params.eta_grid_deg() if progress is not None else ():
            progress(f"eta = {eta:5.2f} deg: (stub)")
        provenance = {**small_gain_table.provenance, "design_params": params.to_dict(),
                      "model_params": airframe.to_dict()}
        return dataclasses.replace(small_gain_table, provenance=provenance)

    monkeypatch.setattr(gain_cache, "build_gain_table", build)
    return calls


def test_the_session_cache_is_private(private_gain_table_cache: Path) -> None:
    assert os.environ[gain_cache.CACHE_DIR_ENV] == str(private_gain_table_cache)
    assert gain_cache.gain_table_cache_dir() == private_gain_table_cache / "gain-tables"


def test_a_hit_does_not_rebuild(cache_dir: Path, builds: list[DesignParams]) -> None:
    path, table = gain_cache.cached_gain_table(quiet=True)
    assert len(builds) == 1 and path.parent == cache_dir and path.is_file()
    assert table.content_sha256 == load_gain_table(path).content_sha256
    again_path, again = gain_cache.cached_gain_table(quiet=True)
    assert len(builds) == 1
    assert again_path == path and again.content_sha256 == table.content_sha256
    assert [p.name for p in cache_dir.iterdir()] == [path.name]     # no temporary file left behind


def test_a_changed_input_rebuilds(cache_dir: Path, builds: list[DesignParams]) -> None:
    default_path, _ = gain_cache.cached_gain_table(quiet=True)
    other_params = dataclasses.replace(DesignParams(), epsilon_margin=1.6)
    other_path, other = gain_cache.cached_gain_table(other_params, quiet=True)
    assert builds == [DesignParams(), other_params] and other_path != default_path
    assert other.provenance["design_params"]["epsilon_margin"] == 1.6
    airframe = dataclasses.replace(load_params(), panel_weight_lbf=load_params().panel_weight_lbf * 1.01)
    gain_cache.cached_gain_table(airframe=airframe, quiet=True)
    assert len(builds) == 3
    assert gain_cache.cached_gain_table(quiet=True)[0] == default_path and len(builds) == 3   # still a hit


def test_the_key_covers_the_code_and_the_grid(monkeypatch: pytest.MonkeyPatch) -> None:
    files = {f"{p.parent.name}/{p.name}" for p in gain_cache.builder_source_files()}
    assert {"design/gain_table.py", "design/rd2.py", "fsw/gain_table.py", "simulator/trim.py",
            "simulator/params.py", "simulator/model.py"} <= files
    assert not any(name.startswith(("sitl/", "control/")) for name in files)
    params, airframe = DesignParams(), load_params()
    key = gain_cache.cache_key(params, airframe)
    assert gain_cache.cache_key(dataclasses.replace(params, eta_step_deg=1.0), airframe) != key
    monkeypatch.setattr(gain_cache, "code_version", lambda: "an edited builder")
    assert gain_cache.cache_key(params, airframe) != key


def _truncate(path: Path) -> None:
    text = path.read_text()
    path.write_text(text[: len(text) // 2])


def _edit_one_number(path: Path) -> None:
    document = json.loads(path.read_text())
    document["points"][3]["L"][2][1] *= 1.0001
    path.write_text(json.dumps(document, indent=1))


def _bad_shape_with_a_valid_hash(path: Path) -> None:
    document = json.loads(path.read_text())
    document["points"][0]["K"] = document["points"][0]["K"][:1]
    document["provenance"]["content_sha256"] = content_hash(document)
    path.write_text(json.dumps(document, indent=1))


def _not_utf8(path: Path) -> None:
    path.write_bytes(b"\xff\xfe" + path.read_bytes()[:100])


@pytest.mark.parametrize(("corrupt", "reason"), [
    (_truncate, "not valid JSON"),
    (_edit_one_number, r"content_sha256: stored .* modified or corrupted"),
    (_bad_shape_with_a_valid_hash, r"points\[0\]\.K: expected shape \(2, 10\)"),
    (_not_utf8, "codec can't decode"),
])
def test_a_bad_entry_is_reported_and_rebuilt(cache_dir: Path, builds: list[DesignParams], corrupt, reason: str,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    path, table = gain_cache.cached_gain_table(quiet=True)
    corrupt(path)
    capsys.readouterr()
    again_path, again = gain_cache.cached_gain_table(quiet=True)
    err = capsys.readouterr().err
    assert len(builds) == 2 and again_path == path
    assert again.content_sha256 == table.content_sha256 == load_gain_table(path).content_sha256
    lines = err.splitlines()
    assert len(lines) == 1 and "unusable gain-table cache entry, rebuilding it" in lines[0], err
    assert lines[0].count(str(path)) == 1, lines[0]
    assert re.search(reason, lines[0]), lines[0]


def test_an_entry_for_other_parameters_is_rebuilt(cache_dir: Path, builds: list[DesignParams],
                                                 small_gain_table: GainTable,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    path = gain_cache.cache_entry_path(DesignParams(), load_params())
    path.parent.mkdir(parents=True)
    other = {**small_gain_table.provenance, "design_params": {**DesignParams().to_dict(), "epsilon_margin": 9.0}}
    write_gain_table(dataclasses.replace(small_gain_table, provenance=other), path)   # valid, but not these inputs
    gain_cache.cached_gain_table(quiet=True)
    assert len(builds) == 1
    assert "provenance.design_params: not the requested parameters" in capsys.readouterr().err


def test_the_build_is_announced_unless_quiet(cache_dir: Path, builds: list[DesignParams],
                                             capsys: pytest.CaptureFixture[str]) -> None:
    gain_cache.cached_gain_table()
    err = capsys.readouterr().err
    points = len(DesignParams().eta_grid_deg())
    assert "building the gain table" in err and f"{points} design points" in err
    assert f"design point 1 of {points}: eta = " in err and f"design point {points} of {points}" in err   # issue 25, 6
    gain_cache.cached_gain_table(dataclasses.replace(DesignParams(), epsilon_margin=1.7), quiet=True)
    assert capsys.readouterr().err == ""


def test_a_failed_write_leaves_neither_an_entry_nor_a_temporary_file(
        cache_dir: Path, small_gain_table: GainTable, monkeypatch: pytest.MonkeyPatch) -> None:
    def write_half_then_fail(table: GainTable, path) -> str:
        Path(path).write_text('{"format_version": ')
        raise RuntimeError("disk full")

    monkeypatch.setattr(gain_cache, "write_gain_table", write_half_then_fail)
    entry = cache_dir / "gain-table-x.json"
    with pytest.raises(RuntimeError, match="disk full"):
        gain_cache._store_atomically(small_gain_table, entry)
    assert list(cache_dir.iterdir()) == []


def test_an_unwritable_cache_falls_back_to_a_temporary_file(tmp_path: Path, builds: list[DesignParams],
                                                            monkeypatch: pytest.MonkeyPatch,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    monkeypatch.setenv(gain_cache.CACHE_DIR_ENV, str(blocker))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))     # the fallback directory goes there
    path, table = gain_cache.cached_gain_table(quiet=True)
    assert path.is_relative_to(tmp_path) and not path.is_relative_to(blocker)
    assert load_gain_table(path).content_sha256 == table.content_sha256
    assert "cannot write the gain-table cache" in capsys.readouterr().err


def test_old_entries_are_pruned(cache_dir: Path, builds: list[DesignParams], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(gain_cache, "MAX_ENTRIES", 2)
    paths = []
    for i, margin in enumerate((1.6, 1.7, 1.8)):
        paths.append(gain_cache.cached_gain_table(dataclasses.replace(DesignParams(), epsilon_margin=margin),
                                                  quiet=True)[0])
        os.utime(paths[-1], (1_000_000 + i, 1_000_000 + i))   # distinct use times, oldest first
    gain_cache.cached_gain_table(dataclasses.replace(DesignParams(), epsilon_margin=1.9), quiet=True)
    assert not paths[0].exists() and not paths[1].exists() and paths[2].exists()
    assert len(list(cache_dir.glob("gain-table-*.json"))) == 2


def test_cache_location(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(gain_cache.CACHE_DIR_ENV, str(tmp_path / "override"))
    assert gain_cache.gain_table_cache_dir() == tmp_path / "override" / "gain-tables"
    monkeypatch.delenv(gain_cache.CACHE_DIR_ENV)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("LOCALAPPDATA", str(tmp_path / "local"))
    expected = {"linux": tmp_path / "xdg", "darwin": tmp_path / "home" / "Library" / "Caches",
                "win32": tmp_path / "local"}
    for platform_name, home in expected.items():
        monkeypatch.setattr(sys, "platform", platform_name)
        assert gain_cache.gain_table_cache_dir() == home / "vfa-sitl" / "gain-tables", platform_name
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/is/ignored")
    assert gain_cache.platform_cache_home() == tmp_path / "home" / ".cache"


def test_gains_overrides_the_cache_and_the_cached_table_is_copied_to_out(
        cache_dir: Path, builds: list[DesignParams], small_gain_table_path: Path, tmp_path: Path) -> None:
    from sitl.run.gain_files import resolve_gain_table

    path, table = resolve_gain_table(str(small_gain_table_path), tmp_path / "run", True)
    assert builds == [] and path == str(small_gain_table_path)
    assert table.content_sha256 == load_gain_table(small_gain_table_path).content_sha256
    assert not (tmp_path / "run").exists() and not cache_dir.exists()
    path, table = resolve_gain_table(None, tmp_path / "run", True)
    assert len(builds) == 1 and path == str(tmp_path / "run" / "gain-table.json")
    cached = gain_cache.cache_entry_path(DesignParams(), load_params())
    assert Path(path).read_bytes() == cached.read_bytes()
    assert resolve_gain_table(None, None, True)[0] == str(cached) and len(builds) == 1
