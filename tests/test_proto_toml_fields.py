"""The one TOML field reader of the scenario, campaign and airframe files (proto/toml_fields.py; project
issue 26, item 8): each getter accepts good values and refuses bad ones with a message naming the field and
the value, in the error type its loader gave."""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path

import pytest

from proto.scenario import ScenarioError, parse_scenario
from proto.toml_fields import (
    REQUIRED,
    TomlTable,
    integer_value,
    matrix_value,
    number_value,
    numbers_value,
    shown_value,
    string_value,
)
from simulator.params import ParameterError, params_from_mapping
from sitl.campaign.spec import CampaignError, parse_campaign


class FieldError(ValueError):
    """The error type the reader is told to raise."""


def _reader(**fields) -> TomlTable:
    return TomlTable(fields, "sec", FieldError)


def _refused(message: str):
    return pytest.raises(FieldError, match=re.escape(message))


# --- numbers ---------------------------------------------------------------------------------------------------

def test_number_accepts_integers_and_floats_as_floats_and_gives_the_default_when_absent():
    table = _reader(a=3, b=-2.5)
    assert table.number("a") == 3.0 and isinstance(table.number("a"), float)
    assert table.number("b", lo=-3.0, hi=0.0) == -2.5
    assert table.number("c", 7.0) == 7.0 and table.number("c", None) is None
    with _refused("sec.c is required"):
        table.number("c")
    with _refused("sec.c is required"):
        table.number("c", REQUIRED)


@pytest.mark.parametrize(("value", "shown"), [
    (True, "got true"), (False, "got false"), ("1.0", "got '1.0'"), ([1.0], "got an array of 1 number [1.0]"),
    ({"x": 1}, "got a table {x = 1}"), (math.nan, "got nan"), (math.inf, "got inf"), (-math.inf, "got -inf"),
    (10**400, "got 1000"),   # tomllib reads integers of any length: one beyond the doubles is no OverflowError
])
def test_number_refuses_booleans_non_numbers_and_non_finite_values_naming_the_field_and_the_value(value, shown):
    with _refused(f"sec.x must be a finite number, {shown}"):
        _reader(x=value).number("x")


def test_number_with_finite_false_passes_nan_and_infinities_but_not_booleans():
    assert math.isnan(_reader(x=math.nan).number("x", finite=False))
    assert _reader(x=-math.inf).number("x", finite=False) == -math.inf
    with _refused("sec.x must be a number, got true"):
        _reader(x=True).number("x", finite=False)
    with _refused("sec.x must be a finite number, got 1000"):
        _reader(x=10**400).number("x", finite=False)


def test_number_bounds_name_the_field_the_bound_and_the_value():
    with _refused("sec.x must be > 0, got 0.0"):
        _reader(x=0).number("x", positive=True)
    with _refused("sec.x must be >= 0.0, got -1.0"):
        _reader(x=-1).number("x", lo=0.0)
    with _refused("sec.x must be <= 20.0, got 30.0"):
        _reader(x=30.0).number("x", hi=20.0)
    assert _reader(x=20).number("x", lo=20.0, hi=20.0) == 20.0   # the bounds are inclusive
    with _refused("grid.tau[1] must be > 0, got -2.0"):
        number_value(-2.0, "grid.tau[1]", FieldError, positive=True)


# --- integers, booleans, strings ------------------------------------------------------------------------------

def test_integer_accepts_integers_in_range_and_refuses_floats_booleans_and_out_of_range_values():
    assert _reader(n=5).integer("n", lo=1, hi=10) == 5
    assert _reader().integer("n", 0, lo=0) == 0
    for value in (5.0, True, "5", 11, 0):
        with _refused(f"sec.n must be an integer in [1, 10], got {shown_value(value)}"):
            _reader(n=value).integer("n", lo=1, hi=10)
    with _refused("sec.n must be an integer >= 0, got -1"):
        _reader(n=-1).integer("n", lo=0)
    with _refused("sec.n must be an integer <= 3, got 4"):
        integer_value(4, "sec.n", FieldError, hi=3)
    with _refused("sec.n must be an integer, got 1.5"):
        integer_value(1.5, "sec.n", FieldError)


def test_boolean_accepts_only_true_and_false():
    assert _reader(flag=True).boolean("flag") is True
    assert _reader().boolean("flag", False) is False
    for value in (1, 0, "true", None):
        with _refused(f"sec.flag must be true or false, got {shown_value(value)}"):
            _reader(flag=value).boolean("flag")


def test_string_from_a_set_and_non_empty_strings():
    assert _reader(mode="sitl").string("mode", choices=("inprocess", "sitl")) == "sitl"
    assert _reader().string("mode", "inprocess", choices=("inprocess", "sitl")) == "inprocess"
    for value in ("hil", 3, ["sitl"]):
        with _refused(f"sec.mode must be one of ('inprocess', 'sitl'), got {shown_value(value)}"):
            _reader(mode=value).string("mode", choices=("inprocess", "sitl"))
    with _refused("sec.name must be a string, got 5"):
        _reader(name=5).string("name")
    assert _reader(name="").string("name") == ""
    with _refused("sec.name must be a non-empty string, got ''"):
        _reader(name="").string("name", non_empty=True)
    with _refused("grid.controller[0] must be one of ('rd2',), got 'pid'"):
        string_value("pid", "grid.controller[0]", FieldError, choices=("rd2",))


# --- arrays ----------------------------------------------------------------------------------------------------

def test_numbers_checks_the_shape_and_each_element_naming_its_index():
    assert _reader(v=[1, 2.5]).numbers("v", 2) == (1.0, 2.5)
    assert _reader().numbers("v", 2, None) is None
    with _refused("sec.v must be an array of 2 numbers, got an array of 3 numbers [1, 2, 3]"):
        _reader(v=[1, 2, 3]).numbers("v", 2)
    with _refused("sec.v must be an array of 2 numbers, got 1.0"):
        _reader(v=1.0).numbers("v", 2)
    with _refused("sec.v[1] must be a finite number, got nan"):
        _reader(v=[1.0, math.nan]).numbers("v", 2)
    with _refused("sec.v[0] must be a finite number, got true"):
        _reader(v=[True, 1.0]).numbers("v", 2)
    with _refused("sec.v[1] must be >= 0.0, got -1.0"):
        _reader(v=[0.0, -1.0]).numbers("v", 2, lo=0.0)


def test_numbers_with_components_names_each_element_and_its_unit():
    components = (("q", "rad/s"), ("eta", "rad"))
    with _refused("sec.v must be an array of 2 numbers [q rad/s, eta rad], got an empty array []"):
        numbers_value([], "sec.v", FieldError, 2, components=components)
    with _refused("sec.v[1] (eta, rad) must be a finite number, got 'x'"):
        numbers_value([0.0, "x"], "sec.v", FieldError, 2, components=components)
    with _refused("sec.v[1] (eta) must be >= 0.0, got -0.5 rad"):
        numbers_value([0.0, -0.5], "sec.v", FieldError, 2, components=components, lo=0.0)


def test_matrix_checks_rows_columns_and_elements():
    assert _reader(m=[[1, 0], [0, 1]]).matrix("m", 2, 2) == ((1.0, 0.0), (0.0, 1.0))
    assert _reader().matrix("m", 2, 2, ((1.0, 0.0), (0.0, 1.0))) == ((1.0, 0.0), (0.0, 1.0))
    shape = "sec.m must be a 2x2 array of numbers (2 arrays of 2)"
    with _refused(f"{shape}, got an array of 4 numbers [1, 0, 0, 1]"):
        _reader(m=[1, 0, 0, 1]).matrix("m", 2, 2)
    with _refused(f"{shape}: sec.m[0] must be an array of 2 numbers, got an array of 3 numbers [1, 0, 0]"):
        _reader(m=[[1, 0, 0], [0, 1]]).matrix("m", 2, 2)
    with _refused("sec.m[1][0] must be a finite number, got inf"):
        matrix_value([[1, 0], [math.inf, 1]], "sec.m", FieldError, 2, 2)


def test_array_gives_the_list_and_refuses_a_non_array_or_an_empty_one_when_told():
    assert _reader(a=["x", 1]).array("a") == ["x", 1]
    assert _reader(a=[]).array("a") == []
    with _refused("sec.a must be a non-empty array, got an empty array []"):
        _reader(a=[]).array("a", non_empty=True)
    with _refused("sec.a must be an array, got 'x'"):
        _reader(a="x").array("a")


# --- tables, unknown keys --------------------------------------------------------------------------------------

def test_tables_of_the_document_are_sections_and_nested_readers_name_their_path():
    document = TomlTable({"gust": "strong", "trim": {"eta_deg": True}}, "", FieldError)
    with _refused("[gust] must be a table, got 'strong'"):
        document.table("gust")
    with _refused("trim.eta_deg must be a finite number, got true"):
        document.table("trim").number("eta_deg")
    assert document.table("absent").number("x", 1.0) == 1.0
    with _refused("absent is required"):
        document.table("absent", required=True)


def test_arrays_of_tables_are_read_element_by_element():
    document = TomlTable({"commands": [{"time_s": 1.0}, {"time_s": "x"}, 3]}, "", FieldError)
    readers = document.tables("commands")
    first = next(readers)
    assert first.where == "commands[0]" and first.number("time_s") == 1.0
    with _refused("commands[1].time_s must be a finite number, got 'x'"):
        next(readers).number("time_s")
    with _refused("commands[2] must be a table, got 3"):
        next(readers)
    assert list(TomlTable({}, "", FieldError).tables("commands")) == []
    with _refused("commands must be an array of tables [[commands]], got a table {a = 1}"):
        list(TomlTable({"commands": {"a": 1}}, "", FieldError).tables("commands"))


def test_unknown_keys_and_sections_are_refused_naming_them_and_the_known_ones():
    with _refused("unknown field sec.spede (known: speed_ft_s, eta_deg)"):
        _reader(eta_deg=1.0, spede=2.0).check_known(("speed_ft_s", "eta_deg"))
    with _refused("unknown parameter sec.x (known: a)"):
        _reader(x=1).check_known(("a",), "parameter")
    _reader(a=1).check_known(("a", "b"))
    known = {"trim": ("eta_deg",), "commands": ()}
    document = TomlTable({"trim": {"eta_deg": 1.0}, "commands": [{"az": 1.0}]}, "", FieldError)
    document.check_sections(known, arrays=("commands",))   # an array of tables checks its own keys
    with _refused("unknown section [wind] (known: trim, commands)"):
        TomlTable({"wind": {}}, "", FieldError).check_sections(known)
    with _refused("unknown key trim.alpha (known: eta_deg)"):
        TomlTable({"trim": {"alpha": 1.0}}, "", FieldError).check_sections(known, "key")
    with _refused("[trim] must be a table, got 1"):
        TomlTable({"trim": 1}, "", FieldError).check_sections(known)


def test_the_reader_never_changes_the_table():
    table = {"a": [1, 2], "b": {"c": 1.0}, "d": [{"e": 1}]}
    before = copy.deepcopy(table)
    reader = TomlTable(table, "", FieldError)
    reader.numbers("a", 2)
    reader.table("b").number("c")
    list(reader.tables("d"))
    assert table == before


# --- the three loaders use it ----------------------------------------------------------------------------------

def test_the_scenario_campaign_and_airframe_loaders_refuse_in_one_form_with_their_own_error_types(tmp_path: Path):
    with pytest.raises(ScenarioError, match=r"^s\.toml: trim\.eta_deg must be a finite number, got 1000"):
        parse_scenario({"scenario": {"duration_s": 10.0}, "trim": {"eta_deg": 10**400}}, "s.toml")
    with pytest.raises(CampaignError, match=r"^campaign\.name must be a string, got true$"):
        parse_campaign({"campaign": {"name": True, "scenario": "s.toml"}}, tmp_path / "c.toml")
    with pytest.raises(ParameterError, match=r"^p\.toml: aero\.cd_0 must be a number, got true$"):
        params_from_mapping({"aero": {"cd_0": True}}, "p.toml")
