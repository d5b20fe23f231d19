"""Property-based tests (hypothesis) of the parsers at the service's edges (project issue 10, item 3):
whatever comes in, each parser returns its result or raises its documented error naming a field,
never another exception, and never half-applies.

- ground commands: ``vfa.Command`` bytes -> ``fsw.command_queue.validate_command`` and the server's
  receive path ``CommandServer.handle_command_payload`` (docs/sitl-contracts.md section 3): an
  ``AcceptedCommand`` within the limits, or a rejecting ``CommandAck`` whose reason starts with
  the field; a rejected command leaves the server's queue and command ids as they were;
- scenarios: TOML documents built from a shipped scenario with mutated values, types and keys ->
  ``proto.scenario.load_scenario`` gives a ``Scenario`` or ``ScenarioError`` naming the field;
- gain tables: a real small table with fields deleted, retyped, resized or made non-finite ->
  ``fsw.gain_table.validate_document`` / ``load_gain_table`` give a ``GainTable`` or
  ``GainTableError`` naming the field, and leave the document they were given unchanged.

Each property is bounded (``max_examples``, no deadline: the machine is shared). A crash the
fuzzing found stays as an explicit ``@example``.
"""

from __future__ import annotations

import copy
import datetime
import json
import math
import re
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from fsw.command_queue import AcceptedCommand, validate_command
from fsw.command_server import CommandServer
from fsw.gain_table import GainTable, GainTableError, content_hash, load_gain_table, validate_document
from proto.channels import CHANNEL_BY_NAME, CHANNEL_NAMES, DEFAULT_COMMAND_LIMITS
from proto.generated import vfa_pb2
from proto.scenario import Scenario, ScenarioError, load_scenario, parse_scenario

REPO = Path(__file__).resolve().parents[1]
SCENARIO_FILES = sorted(p for p in (REPO / "scenarios").glob("*.toml") if not p.name.startswith("campaign-"))
FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# ------------------------------------------------------------------------------ ground commands

#: The fields a command rejection may name first (docs/sitl-contracts.md section 3).
COMMAND_REASON_FIELDS = ("payload", "channel", "value", "mode", "adaptation", "apply_at_sim_time_us", "queue",
                         "server")
UINT64_MAX = 2**64 - 1

floats_of_every_kind = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 2.5, -2.5, 2.5000000001, math.radians(8.0), math.radians(14.0), 1e308, -1e308,
                     5e-324, float("nan"), float("inf"), float("-inf")]),
)
channel_names = st.one_of(st.sampled_from(CHANNEL_NAMES), st.text(max_size=12))
mode_names = st.one_of(st.sampled_from(("baseline", "rd1", "rd2", "")), st.text(max_size=8))
adaptation_names = st.one_of(st.sampled_from(("freeze", "resume", "")), st.text(max_size=8))
sim_times_us = st.one_of(st.integers(0, UINT64_MAX), st.sampled_from([0, 1, 10**6, 2**63, UINT64_MAX]))


@st.composite
def command_messages(draw: st.DrawFn) -> vfa_pb2.Command:
    """A structurally valid ``vfa.Command`` with any field values (or none)."""
    command = vfa_pb2.Command(channel=draw(channel_names))
    if draw(st.booleans()):
        command.value = draw(floats_of_every_kind)
    if draw(st.booleans()):
        command.mode = draw(mode_names)
    if draw(st.booleans()):
        command.adaptation = draw(adaptation_names)
    if draw(st.booleans()):
        command.apply_at_sim_time_us = draw(sim_times_us)
    if draw(st.booleans()):
        command.origin = draw(st.text(max_size=20))
    return command


def _varint(number: int) -> bytes:
    out = bytearray()
    while True:
        low, number = number & 0x7F, number >> 7
        out.append(low | (0x80 if number else 0))
        if not number:
            return bytes(out)


@st.composite
def wire_fields(draw: st.DrawFn) -> bytes:
    """One protobuf wire field of any number and type: known fields with the wrong wire type,
    negative and over-long varints, invalid UTF-8 in strings, truncated lengths."""
    number = draw(st.integers(1, 9))
    wire_type = draw(st.sampled_from([0, 1, 2, 5]))
    tag = _varint(number << 3 | wire_type)
    if wire_type == 0:
        value = draw(st.one_of(st.integers(0, UINT64_MAX), st.integers(-(2**63), -1).map(lambda v: v + 2**64),
                               st.integers(2**64, 2**70)))
        return tag + _varint(value)
    if wire_type == 1:
        return tag + draw(st.binary(min_size=8, max_size=8))
    if wire_type == 5:
        return tag + draw(st.binary(min_size=4, max_size=4))
    body = draw(st.one_of(st.binary(max_size=16), st.text(max_size=8).map(str.encode)))
    length = draw(st.one_of(st.just(len(body)), st.integers(0, 40)))
    return tag + _varint(length) + body


def _assert_valid_outcome(outcome: AcceptedCommand | vfa_pb2.CommandAck, sent_time_us: int | None = None) -> None:
    """An accepted command within the limits, or a rejection whose reason starts with a field."""
    if isinstance(outcome, AcceptedCommand):
        spec = CHANNEL_BY_NAME[outcome.channel]
        if spec.numeric:
            low, high = DEFAULT_COMMAND_LIMITS.wire_bounds(spec.name)
            assert isinstance(outcome.value, float) and math.isfinite(outcome.value)
            assert low <= outcome.value <= high
        else:
            assert outcome.value in spec.choices
        assert 0 <= outcome.requested_sim_time_us <= UINT64_MAX
        if sent_time_us is not None:
            assert outcome.requested_sim_time_us == sent_time_us
        return
    assert isinstance(outcome, vfa_pb2.CommandAck) and not outcome.accepted and outcome.command_id == 0
    field, colon, rest = outcome.reason.partition(":")
    assert colon and rest.strip() and field in COMMAND_REASON_FIELDS, outcome.reason


@FUZZ
@given(st.binary(max_size=64))
@example(b"")
@example(b"\x0a\x02\xff\xfe")          # channel: invalid UTF-8
@example(b"\x28" + b"\xff" * 9 + b"\x01")   # apply_at_sim_time_us: a negative int64 on the wire
def test_random_bytes_are_accepted_within_limits_or_rejected_with_a_reason(payload: bytes) -> None:
    _assert_valid_outcome(validate_command(payload))


@FUZZ
@given(st.lists(wire_fields(), max_size=6).map(b"".join))
def test_hand_built_wire_messages_are_accepted_within_limits_or_rejected(payload: bytes) -> None:
    _assert_valid_outcome(validate_command(payload))


@FUZZ
@given(command_messages())
def test_command_field_values_are_accepted_within_limits_or_rejected(command: vfa_pb2.Command) -> None:
    outcome = validate_command(command.SerializeToString())
    _assert_valid_outcome(outcome, command.apply_at_sim_time_us)
    assert type(outcome) is type(validate_command(command))   # the message and its bytes: the same answer


@FUZZ
@given(command_messages(), st.integers(0, 63), st.binary(min_size=1, max_size=3))
def test_damaged_command_bytes_are_accepted_within_limits_or_rejected(command: vfa_pb2.Command, at: int,
                                                                      damage: bytes) -> None:
    data = command.SerializeToString()
    at = min(at, len(data))
    for payload in (data[:at] + damage + data[at:], data[:at] + damage + data[at + len(damage):], data[:at]):
        _assert_valid_outcome(validate_command(payload))


@FUZZ
@given(st.lists(st.one_of(command_messages().map(vfa_pb2.Command.SerializeToString), st.binary(max_size=24)),
                max_size=12),
       st.integers(0, 2**40), st.integers(1, 4), st.integers(0, 10**9))
def test_the_server_queues_an_accepted_command_whole_and_a_rejected_one_not_at_all(
        payloads: list[bytes], next_step_us: int, max_pending: int, horizon_us: int) -> None:
    server = CommandServer(None, next_step_sim_time_us=lambda: next_step_us, max_pending=max_pending,
                           schedule_horizon_us=horizon_us)
    next_id = 1
    for payload in payloads:
        pending_before, counters_before = server.pending_count, server.counters()
        ack = server.handle_command_payload(payload)
        if ack.accepted:
            assert ack.command_id == next_id and server.pending_count == pending_before + 1
            assert next_step_us <= ack.effective_sim_time_us <= next_step_us + horizon_us
            next_id += 1
        else:
            _assert_valid_outcome(ack)
            assert server.pending_count == pending_before    # nothing of it queued
            assert server.rejected_count == counters_before["rejected"] + 1
            assert server.rejected_queue_full_count == counters_before["rejected_queue_full"] + (
                ack.reason.startswith("queue:"))
        assert server.pending_count <= max_pending
    assert server.accepted_count == next_id - 1 == len(server.drain())   # nothing handed out yet: all pending
    assert server.accepted_count + server.rejected_count == len(payloads)
    assert sum(server.rejected_by_field.values()) == server.rejected_count


# ------------------------------------------------------------------------------ scenarios

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _toml_string(key)


def _toml_string(text: str) -> str:
    escaped = []
    for char in text:
        if char in '"\\':
            escaped.append("\\" + char)
        elif ord(char) < 0x20 or ord(char) == 0x7F:
            escaped.append(f"\\u{ord(char):04x}")
        else:
            escaped.append(char)
    return '"' + "".join(escaped) + '"'


def _toml_value(value: Any) -> str:
    """``value`` as a TOML value (inline tables and arrays nested)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, datetime.datetime | datetime.date | datetime.time):
        return value.isoformat()
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(item) for item in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML form for {value!r}")


def _is_array_of_tables(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(item, dict) for item in value)


def to_toml(document: dict[str, Any]) -> str:
    """A TOML document of ``document``: top-level values, then [tables], then [[arrays of tables]]."""
    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in document.items()
             if not isinstance(v, dict) and not _is_array_of_tables(v)]
    for key, value in document.items():
        if isinstance(value, dict):
            lines += ["", f"[{_toml_key(key)}]"] + [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()]
    for key, value in document.items():
        if _is_array_of_tables(value):
            for table in value:
                lines += ["", f"[[{_toml_key(key)}]]"]
                lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


BASE_SCENARIOS = [tomllib.loads(path.read_text(encoding="utf-8")) for path in SCENARIO_FILES]
SCENARIO_SECTIONS = ("scenario", "trim", "actuator", "uncertainty", "sensors", "simulation", "gust", "commands",
                     "faults")
SCENARIO_KEYS = sorted({key for document in BASE_SCENARIOS for section in document.values()
                        for table in (section if isinstance(section, list) else [section])
                        if isinstance(table, dict) for key in table}
                       | {"time_s", "kind", "duration_s", "effectiveness", "start_s", "amplitude_ft_s", "preset",
                          "theta_p", "lambda", "theta_p_t", "lambda_star", "position_limit_deg", "rate_limit_deg_s",
                          "latency_s", "az", "eta_deg", "mode", "adaptation", "eta_rate_deg_s", "surface_limit_deg"})

toml_scalars = st.one_of(
    st.integers(-(2**63), 2**63 - 1), st.sampled_from([0, 1, -1, 100, 2**63 - 1]),
    floats_of_every_kind, st.sampled_from([0.01, 1e-300, 1e300, 86_400.0, 86_400.5, 450.0]),
    st.booleans(), st.text(max_size=10), st.sampled_from(["rd2", "seed", "none", "link_drop", "unity-dc"]),
    st.datetimes(), st.dates(), st.times(),
)
toml_values = st.recursive(
    toml_scalars,
    lambda children: st.one_of(st.lists(children, max_size=7),
                               st.dictionaries(st.sampled_from(SCENARIO_KEYS) | st.text(max_size=6), children,
                                               max_size=3)),
    max_leaves=14,
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key or index path in a parsed document."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, child in items:
        out.append(prefix + (key,))
        out.extend(_paths(child, prefix + (key,)))
    return out


@st.composite
def mutated_documents(draw: st.DrawFn, bases: list[dict[str, Any]], values: st.SearchStrategy[Any],
                      keys: st.SearchStrategy[str]) -> dict[str, Any]:
    """A deep copy of one of ``bases`` with 1-4 mutations: a value replaced (another type, NaN,
    huge, a wrong shape), a key deleted, an unknown key added, a list shortened or lengthened."""
    document = copy.deepcopy(draw(st.sampled_from(bases)))
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(document)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = document
        for key in path[:-1]:
            parent = parent[key]
        last = path[-1]
        action = draw(st.sampled_from(["replace", "replace", "delete", "add", "resize"]))
        if action == "replace":
            parent[last] = draw(values)
        elif action == "delete":
            del parent[last]
        elif action == "add" and isinstance(parent, dict):
            parent[draw(keys)] = draw(values)
        elif action == "resize" and isinstance(parent[last], list):
            items = parent[last]
            parent[last] = items[:-1] if items and draw(st.booleans()) else items + [draw(values)]
    return document


def _assert_names_a_scenario_field(message: str) -> None:
    assert message, "empty ScenarioError"
    named = (*SCENARIO_SECTIONS, *SCENARIO_KEYS, "scenario file")
    assert any(name in message for name in named), message


def _load_scenario_text(text: str | bytes) -> Scenario:
    with tempfile.TemporaryDirectory(prefix="vfa-fuzz-") as directory:
        path = Path(directory) / "fuzzed.toml"
        path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
        return load_scenario(path)


def test_the_toml_writer_round_trips_every_shipped_scenario() -> None:
    for path, document in zip(SCENARIO_FILES, BASE_SCENARIOS, strict=True):
        assert tomllib.loads(to_toml(document)) == document
        assert _load_scenario_text(to_toml(document)).commands == load_scenario(path).commands


@FUZZ
@given(mutated_documents(BASE_SCENARIOS, toml_values, st.sampled_from(SCENARIO_KEYS) | st.text(max_size=8)))
@example({"scenario": {"duration_s": 10.0}, "trim": {"eta_deg": 10.0},
          "simulation": {"internal_step_s": 5e-324}})   # found: period / internal_step_s overflowed round()
def test_mutated_scenarios_load_or_raise_scenario_error_naming_the_field(document: dict[str, Any]) -> None:
    text = to_toml(document)
    parsed = tomllib.loads(text)
    untouched = copy.deepcopy(parsed)
    try:
        scenario = parse_scenario(parsed, "fuzzed.toml")
    except ScenarioError as error:
        _assert_names_a_scenario_field(str(error))
    else:
        assert isinstance(scenario, Scenario) and scenario.duration_s > 0
        assert all(0.0 <= command.time_s <= scenario.duration_s for command in scenario.commands)
    assert parsed == untouched or _has_nan(parsed)   # the loader never changes what it was given
    try:
        _load_scenario_text(text)
    except ScenarioError as error:
        _assert_names_a_scenario_field(str(error))


def _has_nan(node: Any) -> bool:
    if isinstance(node, float):
        return math.isnan(node)
    if isinstance(node, dict):
        return any(_has_nan(child) for child in node.values())
    if isinstance(node, list):
        return any(_has_nan(child) for child in node)
    return False


@FUZZ
@given(st.one_of(st.binary(max_size=80),
                 st.sampled_from([path.read_bytes() for path in SCENARIO_FILES]).flatmap(
                     lambda data: st.tuples(st.just(data), st.integers(0, len(data)), st.binary(max_size=4)).map(
                         lambda parts: parts[0][:parts[1]] + parts[2] + parts[0][parts[1] + len(parts[2]):]))))
@example(b"\xff\xfe[scenario]\n")   # found: invalid UTF-8 escaped load_scenario as UnicodeDecodeError
def test_damaged_scenario_files_load_or_raise_scenario_error(data: bytes) -> None:
    try:
        _load_scenario_text(data)
    except ScenarioError as error:
        _assert_names_a_scenario_field(str(error))


# ------------------------------------------------------------------------------ gain tables

json_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.sampled_from([10**400, -(10**400)]),
    floats_of_every_kind, st.text(max_size=8), st.sampled_from(["1.5", "nan", "vfa-gain-table/1"]),
)
json_values = st.recursive(
    json_scalars,
    lambda children: st.one_of(st.lists(children, max_size=4), st.dictionaries(st.text(max_size=5), children,
                                                                               max_size=3)),
    max_leaves=12,
)


@st.composite
def reshaped(draw: st.DrawFn, value: Any) -> Any:
    """``value`` in a wrong shape: a row dropped or duplicated, transposed, wrapped, flattened."""
    if not isinstance(value, list) or not value:
        return [value]
    kind = draw(st.sampled_from(["drop", "duplicate", "wrap", "flatten", "transpose"]))
    if kind == "drop":
        return value[1:]
    if kind == "duplicate":
        return value + value[:1]
    if kind == "wrap":
        return [value]
    rows = [row for row in value if isinstance(row, list)]
    if kind == "flatten" and rows:
        return [x for row in rows for x in row]
    if kind == "transpose" and rows and len({len(row) for row in rows}) == 1:
        return [list(column) for column in zip(*rows, strict=True)]
    return value[:-1]


def _one_point_document(document: dict[str, Any]) -> dict[str, Any]:
    """The table cut down to its middle point (a valid table, faster to check), hash recomputed."""
    small = copy.deepcopy(document)
    middle = len(small["points"]) // 2
    small["points"] = [small["points"][middle]]
    small["params"]["eta_grid_deg"] = [small["params"]["eta_grid_deg"][middle]]
    small["provenance"]["content_sha256"] = content_hash(small)
    return small


@pytest.fixture(scope="session")
def small_gain_table_document(small_gain_table_path: Path) -> dict[str, Any]:
    return json.loads(small_gain_table_path.read_text(encoding="utf-8"))


@pytest.mark.slow   # shares the small gain table (~15 s to build)
def test_the_cut_down_table_is_valid(small_gain_table_document: dict[str, Any]) -> None:
    assert isinstance(validate_document(_one_point_document(small_gain_table_document)), GainTable)


def _mutate_table(document: dict[str, Any], data: st.DataObject) -> dict[str, Any]:
    document = copy.deepcopy(document)
    for _ in range(data.draw(st.integers(1, 3), label="mutations")):
        paths = [path for path in _paths(document) if path[-1] != "content_sha256"]
        path = data.draw(st.sampled_from(paths), label="path")
        parent = document
        for key in path[:-1]:
            parent = parent[key]
        last = path[-1]
        action = data.draw(st.sampled_from(["replace", "delete", "reshape", "nonfinite", "retype"]), label="action")
        if action == "replace":
            parent[last] = data.draw(json_values, label="value")
        elif action == "delete":
            del parent[last]
        elif action == "reshape":
            parent[last] = data.draw(reshaped(parent[last]), label="reshaped")
        elif action == "nonfinite":
            parent[last] = data.draw(st.sampled_from([math.nan, math.inf, -math.inf, 1e308, 10**400]),
                                     label="non-finite")
        else:
            parent[last] = data.draw(st.sampled_from([str(parent[last]), None, {}, [], True]), label="retyped")
    if data.draw(st.booleans(), label="rehash"):   # past the hash check, to reach the field checks
        try:
            document["provenance"]["content_sha256"] = content_hash(document)
        except (TypeError, ValueError, KeyError, AttributeError):
            pass   # NaN, or provenance itself mutated: the loader must say so
    return document


def _assert_names_a_gain_table_field(message: str, source: str) -> None:
    assert message.startswith(source), message
    assert ":" in message, message


@pytest.mark.slow   # the small gain table takes ~15 s to build, then ~7 s of examples
@FUZZ
@given(data=st.data())
def test_mutated_gain_tables_load_or_raise_gain_table_error_naming_the_field(
        small_gain_table_document: dict[str, Any], data: st.DataObject) -> None:
    base = _one_point_document(small_gain_table_document)
    document = _mutate_table(base, data)
    untouched = copy.deepcopy(document)
    try:
        table = validate_document(document, source="fuzzed")
    except GainTableError as error:
        _assert_names_a_gain_table_field(str(error), "fuzzed")
    else:
        assert isinstance(table, GainTable) and table.points
    assert _same_json(document, untouched)   # the loader never changes what it was given


def _same_json(left: Any, right: Any) -> bool:
    return json.dumps(left, sort_keys=True) == json.dumps(right, sort_keys=True)


@pytest.mark.slow   # the small gain table takes ~15 s to build, then ~7 s of examples
@FUZZ
@given(data=st.data())
def test_mutated_gain_table_files_load_or_raise_gain_table_error(small_gain_table_document: dict[str, Any],
                                                                  data: st.DataObject) -> None:
    document = _mutate_table(_one_point_document(small_gain_table_document), data)
    with tempfile.TemporaryDirectory(prefix="vfa-fuzz-") as directory:
        path = Path(directory) / "table.json"
        path.write_text(json.dumps(document), encoding="utf-8")   # NaN and huge ints as Python's json writes them
        try:
            load_gain_table(path)
        except GainTableError as error:
            message = str(error)
            _assert_names_a_gain_table_field(message, f"gain table {path}" if message.startswith("gain table ")
                                             else str(path))


@pytest.fixture(scope="session")
def small_gain_table_bytes(small_gain_table_path: Path) -> bytes:
    return small_gain_table_path.read_bytes()


@pytest.mark.slow   # the small gain table takes ~15 s to build, then ~7 s of examples
@FUZZ
@given(data=st.data())
def test_damaged_gain_table_files_load_or_raise_gain_table_error(small_gain_table_bytes: bytes,
                                                                 data: st.DataObject) -> None:
    text = small_gain_table_bytes
    at = data.draw(st.integers(0, len(text)), label="at")
    damage = data.draw(st.binary(min_size=1, max_size=4), label="damage")
    damaged = text[:at] + damage + text[at + data.draw(st.sampled_from([0, len(damage)]), label="overwrite"):]
    with tempfile.TemporaryDirectory(prefix="vfa-fuzz-") as directory:
        path = Path(directory) / "table.json"
        path.write_bytes(damaged)
        try:
            load_gain_table(path, verify_certificates=False)
        except GainTableError as error:
            assert str(error).startswith((f"gain table {path}:", f"{path}")), str(error)


# Crashes the fuzzing found (or that reading the loaders next to it did), kept as plain regression tests:
# each was an exception other than GainTableError; each now names the field.
@pytest.mark.slow   # shares the small gain table (~15 s to build)
@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        # found by hypothesis: float('') / float([...]) on the grid raised ValueError / TypeError
        (("params", "eta_grid_deg", 0), "", "fuzzed.params.eta_grid_deg: [''] does not match"),
        (("params", "eta_grid_deg", 0), [1.0], "fuzzed.params.eta_grid_deg: [[1.0]] does not match"),
        # found by hypothesis: math.isfinite(10**400) and np.asarray([10**400]) raised OverflowError
        (("points", 0, "epsilon"), 10**400, "fuzzed.points[0].epsilon: expected a finite number, got 1000000"),
        (("points", 0, "y_scale", 0), 10**400, "fuzzed.points[0].y_scale: not a numeric array"),
        (("params", "eta_grid_deg", 0), 10**400, "fuzzed.params.eta_grid_deg: [1000000"),
        # found by hypothesis: a huge finite entry overflowed the KYP check, eigvalsh raised LinAlgError
        (("points", 0, "rd1", "C", 0, 0), 1e308, "fuzzed.points[0].rd1.P_kyp: the stored design overflows"),
        (("points", 0, "C", 0, 0), 1e308, "fuzzed.points[0]."),
    ],
)
def test_gain_table_crashes_found_by_fuzzing_are_errors_naming_the_field(
        small_gain_table_document: dict[str, Any], path: tuple[Any, ...], value: Any, message: str) -> None:
    document = _one_point_document(small_gain_table_document)
    parent = document
    for key in path[:-1]:
        parent = parent[key]
    parent[path[-1]] = value
    document["provenance"]["content_sha256"] = content_hash(document)
    with pytest.raises(GainTableError) as raised:
        validate_document(document, source="fuzzed")
    assert str(raised.value).startswith(message), str(raised.value)


def test_gain_table_files_that_are_not_utf8_or_hold_an_unreadable_number_are_gain_table_errors(
        tmp_path: Path) -> None:
    not_utf8 = tmp_path / "latin1.json"
    not_utf8.write_bytes(b'{"format_version": "\xe9"}')   # found by hypothesis: UnicodeDecodeError escaped
    with pytest.raises(GainTableError, match="not valid JSON: not UTF-8 text"):
        load_gain_table(not_utf8)
    long_number = tmp_path / "long-number.json"
    long_number.write_text('{"format_version": ' + "9" * 5000 + "}", encoding="utf-8")   # found reading: json's
    with pytest.raises(GainTableError, match="not valid JSON"):                         # int digit limit, ValueError
        load_gain_table(long_number)


def test_scenario_files_that_are_not_utf8_are_scenario_errors(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'[scenario]\nname = "\xe9"\n')   # found by hypothesis: UnicodeDecodeError escaped
    with pytest.raises(ScenarioError, match="is not valid TOML: not UTF-8 text"):
        load_scenario(path)


@pytest.mark.slow   # the small gain table takes ~15 s to build
def test_a_design_variant_mismatch_names_its_field(small_gain_table_document: dict[str, Any]) -> None:
    """Found by the mutation fuzzer above: a provenance bs1_variant that differs from params.bs1_variant
    was reported without the "field: " form every other gain-table error has."""
    document = json.loads(json.dumps(_one_point_document(small_gain_table_document)))
    document["provenance"]["design_params"]["bs1_variant"] = ["relative-degree-one"]
    document["provenance"]["content_sha256"] = content_hash(document)   # a consistent file, not a damaged one
    with pytest.raises(GainTableError) as raised:
        validate_document(document, "table.json")
    _assert_names_a_gain_table_field(str(raised.value), "table.json")
    assert "provenance.design_params.bs1_variant: " in str(raised.value)
