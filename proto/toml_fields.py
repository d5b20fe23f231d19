"""One reader of TOML fields for the scenario, campaign and airframe parameter files (project issue 26, item 8).

A loader wraps each decoded table in a :class:`TomlTable`: the table, its dotted path for messages
(``""`` for the document itself, whose tables are sections) and the error type to raise. Its typed
getters - :meth:`~TomlTable.number`, :meth:`~TomlTable.integer`, :meth:`~TomlTable.boolean`,
:meth:`~TomlTable.string`, :meth:`~TomlTable.numbers`, :meth:`~TomlTable.matrix`, :meth:`~TomlTable.array`,
:meth:`~TomlTable.table`, :meth:`~TomlTable.tables` - return the value or the default of an absent
field, and refuse a bad one with one message in one form (issue 25, item 17): ``field must be ...,
got VALUE``, naming the field (``[i]`` for an element of an array) and the value as the file writes
it, an array described by its shape (:func:`shown_value`). :meth:`~TomlTable.check_known` refuses
unknown keys, :meth:`~TomlTable.check_sections` unknown sections and the unknown keys of each. The
``*_value`` functions check one bare value (an element of an array) the same way.

Booleans are not numbers (TOML ``true`` is no 1); a number getter refuses NaN and infinities
unless told ``finite=False``, and an integer too large for a double always.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, Final, overload

__all__ = ["REQUIRED", "TomlTable", "boolean_value", "compact", "integer_value", "matrix_value", "number_value",
           "numbers_value", "shown_value", "string_value"]


class _Required:
    """The default of a field that must be given."""

    def __repr__(self) -> str:
        return "REQUIRED"


#: The default that makes a field required: an absent one is refused with ``field is required``.
REQUIRED: Final = _Required()

#: (name, unit) of each element of an array of numbers, for :meth:`TomlTable.numbers`.
Components = Sequence[tuple[str, str]]


def compact(value: object, limit: int = 60) -> str:
    """``value`` written the way the file writes it (TOML arrays, tables, booleans and numbers), cut at
    ``limit`` characters."""
    def text(v: object) -> str:
        if isinstance(v, list | tuple):
            return "[" + ", ".join(text(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {text(x)}" for k, x in v.items()) + "}"
        if isinstance(v, bool):
            return "true" if v else "false"
        return repr(v)
    out = text(value)
    return out if len(out) <= limit else out[:limit - 3] + "..."


def shown_value(value: object) -> str:
    """A file's value as a person reads it in an error (issue 25, item 17): an array or table says what
    it is (``an array of 2 numbers [0.0, 0.0]``, ``an array of 1 array [[0.0, 0.0]]``), a scalar is itself."""
    if isinstance(value, list):
        if not value:
            return "an empty array []"
        if all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
            kind = "number"
        elif all(isinstance(x, list) for x in value):
            kind = "array"
        else:
            kind = "item"
        return f"an array of {len(value)} {kind}{'s' if len(value) != 1 else ''} {compact(value)}"
    if isinstance(value, dict):
        return f"a table {compact(value)}"
    return compact(value)


def _check_bounds(number: float, label: str, error: type[Exception], lo: float | None, hi: float | None,
                  positive: bool, unit: str = "") -> float:
    """``number`` if it is > 0 (``positive``), >= ``lo`` and <= ``hi``; else ``error`` naming ``label``.
    ``unit`` follows the value in the message."""
    suffix = f" {unit}" if unit else ""
    if positive and number <= 0:
        raise error(f"{label} must be > 0, got {number!r}{suffix}")
    if lo is not None and number < lo:
        raise error(f"{label} must be >= {lo}, got {number!r}{suffix}")
    if hi is not None and number > hi:
        raise error(f"{label} must be <= {hi}, got {number!r}{suffix}")
    return number


def _as_float(value: object, label: str, error: type[Exception], finite: bool) -> float:
    """``value`` (a TOML integer or float, not a boolean) as a float; NaN and infinities refused when ``finite``."""
    wanted = "a finite number" if finite else "a number"
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise error(f"{label} must be {wanted}, got {shown_value(value)}")
    try:
        number = float(value)
    except OverflowError:   # a TOML integer beyond the doubles (tomllib reads any length)
        raise error(f"{label} must be a finite number, got {shown_value(value)}") from None
    if finite and not math.isfinite(number):
        raise error(f"{label} must be {wanted}, got {shown_value(value)}")
    return number


def number_value(value: object, path: str, error: type[Exception], *, lo: float | None = None,
                 hi: float | None = None, positive: bool = False, finite: bool = True) -> float:
    """``value`` as a float: a number (not a boolean), finite unless ``finite`` is False, > 0 when
    ``positive``, in [``lo``, ``hi``]; else ``error`` naming ``path`` and the value."""
    return _check_bounds(_as_float(value, path, error, finite), path, error, lo, hi, positive)


def integer_value(value: object, path: str, error: type[Exception], *, lo: int | None = None,
                  hi: int | None = None) -> int:
    """``value`` as an int: a TOML integer (not a boolean, not a float) in [``lo``, ``hi``]; else ``error``
    naming ``path``, the range and the value."""
    if lo is not None and hi is not None:
        wanted = f"an integer in [{lo}, {hi}]"
    elif lo is not None:
        wanted = f"an integer >= {lo}"
    elif hi is not None:
        wanted = f"an integer <= {hi}"
    else:
        wanted = "an integer"
    if (isinstance(value, bool) or not isinstance(value, int) or (lo is not None and value < lo)
            or (hi is not None and value > hi)):
        raise error(f"{path} must be {wanted}, got {shown_value(value)}")
    return value


def boolean_value(value: object, path: str, error: type[Exception]) -> bool:
    """``value`` if it is a TOML boolean; else ``error`` naming ``path`` and the value."""
    if not isinstance(value, bool):
        raise error(f"{path} must be true or false, got {shown_value(value)}")
    return value


def string_value(value: object, path: str, error: type[Exception], *, choices: Sequence[str] | None = None,
                 non_empty: bool = False) -> str:
    """``value`` if it is a string (one of ``choices`` when given, not empty when ``non_empty``); else
    ``error`` naming ``path``, the choices and the value."""
    if choices is not None:
        if not isinstance(value, str) or value not in choices:
            raise error(f"{path} must be one of {tuple(choices)}, got {shown_value(value)}")
        return value
    if not isinstance(value, str) or (non_empty and not value):
        raise error(f"{path} must be a {'non-empty ' if non_empty else ''}string, got {shown_value(value)}")
    return value


def numbers_value(value: object, path: str, error: type[Exception], length: int, *,
                  components: Components | None = None, lo: float | None = None, hi: float | None = None,
                  positive: bool = False) -> tuple[float, ...]:
    """``value`` as a tuple of ``length`` finite numbers, each > 0 (``positive``) and in [``lo``, ``hi``];
    else ``error`` naming ``path`` (``path[i]`` for an element) and the value. ``components`` ((name, unit)
    per element) puts the layout and each element's name and unit in the messages."""
    if components is not None and len(components) != length:
        raise ValueError(f"{path}: {len(components)} components for an array of {length}")
    if not isinstance(value, list) or len(value) != length:
        layout = "" if components is None else " [" + ", ".join(f"{name} {unit}" for name, unit in components) + "]"
        raise error(f"{path} must be an array of {length} numbers{layout}, got {shown_value(value)}")
    out = []
    for i, item in enumerate(value):
        if components is None:
            out.append(number_value(item, f"{path}[{i}]", error, lo=lo, hi=hi, positive=positive))
        else:
            name, unit = components[i]
            number = _as_float(item, f"{path}[{i}] ({name}, {unit})", error, finite=True)
            out.append(_check_bounds(number, f"{path}[{i}] ({name})", error, lo, hi, positive, unit))
    return tuple(out)


def matrix_value(value: object, path: str, error: type[Exception], rows: int,
                 cols: int) -> tuple[tuple[float, ...], ...]:
    """``value`` as ``rows`` tuples of ``cols`` finite numbers; else ``error`` naming ``path`` (``path[i]``
    for a row, ``path[i][j]`` for an element), the expected shape and the value."""
    shape = f"{path} must be a {rows}x{cols} array of numbers ({rows} arrays of {cols})"
    if not isinstance(value, list) or len(value) != rows:
        raise error(f"{shape}, got {shown_value(value)}")
    out = []
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != cols:
            raise error(f"{shape}: {path}[{i}] must be an array of {cols} numbers, got {shown_value(row)}")
        out.append(tuple(number_value(x, f"{path}[{i}][{j}]", error) for j, x in enumerate(row)))
    return tuple(out)


class TomlTable:
    """One table of a decoded TOML document, read field by field (project issue 26, item 8).

    ``where`` is the table's dotted path in messages (``"trim"``, ``"commands[0]"``), ``""`` for the
    document itself, whose fields are sections (``[trim]`` in messages); ``error`` is the exception type
    the getters raise (a ``ValueError`` subclass taking the message). A getter's ``default`` is returned
    as given when the field is absent; :data:`REQUIRED` (the default) refuses an absent field. The reader
    never changes the table.
    """

    def __init__(self, table: Mapping[str, Any], where: str, error: type[Exception]) -> None:
        self.fields = table
        self.where = where
        self.error = error

    def name(self, key: str) -> str:
        """The dotted path of field ``key`` in messages: ``where.key``, ``key`` in the document."""
        return f"{self.where}.{key}" if self.where else key

    def _label(self, key: str) -> str:
        """``key`` as a message names a key of this table: a section of the document is ``[key]``."""
        return f"{self.where}.{key}" if self.where else f"[{key}]"

    def __contains__(self, key: object) -> bool:
        return key in self.fields

    def __iter__(self) -> Iterator[str]:
        return iter(self.fields)

    def raw(self, key: str, default: Any = REQUIRED) -> Any:
        """The field's value as decoded, unchecked (or ``default``)."""
        if key not in self.fields:
            return self._absent(key, default)
        return self.fields[key]

    def _absent(self, key: str, default: Any) -> Any:
        if default is REQUIRED:
            raise self.error(f"{self.name(key)} is required")
        return default

    def check_known(self, known: Sequence[str], noun: str | None = None) -> None:
        """Refuse the first key not in ``known``: ``unknown NOUN PATH (known: a, b)``, ``known`` listed in
        the order given. ``noun`` defaults to "section" for the document, else "field"."""
        for key in self.fields:
            if key not in known:
                noun = noun or ("field" if self.where else "section")
                raise self.error(f"unknown {noun} {self._label(key)} (known: {', '.join(known)})")

    def check_sections(self, known: Mapping[str, Sequence[str]], noun: str = "field",
                       arrays: Sequence[str] = ()) -> None:
        """For the document: section by section in the file's order, refuse an unknown section (``known``'s
        sections listed in its order), a section that is not a table and an unknown key of a section
        (``unknown NOUN section.key``, :meth:`check_known`). The ``arrays`` sections are arrays of tables
        ([[section]]) and check their own keys."""
        for section in self.fields:
            if section not in known:
                raise self.error(f"unknown section [{section}] (known: {', '.join(known)})")
            if section not in arrays:
                self.table(section).check_known(known[section], noun)

    @overload
    def number(self, key: str, default: float | _Required = ..., *, lo: float | None = ...,
               hi: float | None = ..., positive: bool = ..., finite: bool = ...) -> float: ...

    @overload
    def number(self, key: str, default: None, *, lo: float | None = ..., hi: float | None = ...,
               positive: bool = ..., finite: bool = ...) -> float | None: ...

    def number(self, key: str, default: float | None | _Required = REQUIRED, *, lo: float | None = None,
               hi: float | None = None, positive: bool = False, finite: bool = True) -> float | None:
        """A number field as a float (see :func:`number_value`), or ``default``."""
        if key not in self.fields:
            return self._absent(key, default)
        return number_value(self.fields[key], self.name(key), self.error, lo=lo, hi=hi, positive=positive,
                            finite=finite)

    def integer(self, key: str, default: int | _Required = REQUIRED, *, lo: int | None = None,
                hi: int | None = None) -> int:
        """An integer field (see :func:`integer_value`), or ``default``."""
        if key not in self.fields:
            return self._absent(key, default)
        return integer_value(self.fields[key], self.name(key), self.error, lo=lo, hi=hi)

    def boolean(self, key: str, default: bool | _Required = REQUIRED) -> bool:
        """A boolean field, or ``default``."""
        if key not in self.fields:
            return self._absent(key, default)
        return boolean_value(self.fields[key], self.name(key), self.error)

    def string(self, key: str, default: str | _Required = REQUIRED, *, choices: Sequence[str] | None = None,
               non_empty: bool = False) -> str:
        """A string field, one of ``choices`` when given (see :func:`string_value`), or ``default``."""
        if key not in self.fields:
            return self._absent(key, default)
        return string_value(self.fields[key], self.name(key), self.error, choices=choices,
                            non_empty=non_empty)

    def numbers(self, key: str, length: int, default: Any = REQUIRED, *, components: Components | None = None,
                lo: float | None = None, hi: float | None = None, positive: bool = False) -> Any:
        """An array of ``length`` numbers as a tuple of floats (see :func:`numbers_value`), or ``default``."""
        if key not in self.fields:
            return self._absent(key, default)
        return numbers_value(self.fields[key], self.name(key), self.error, length, components=components,
                             lo=lo, hi=hi, positive=positive)

    def matrix(self, key: str, rows: int, cols: int, default: Any = REQUIRED) -> Any:
        """A ``rows`` x ``cols`` array of arrays of numbers as tuples of floats (see :func:`matrix_value`),
        or ``default``."""
        if key not in self.fields:
            return self._absent(key, default)
        return matrix_value(self.fields[key], self.name(key), self.error, rows, cols)

    def array(self, key: str, default: Any = REQUIRED, *, non_empty: bool = False) -> Any:
        """An array field as the decoded list (its elements unchecked: read them with the ``*_value``
        functions, naming ``name(key)[i]``), or ``default``."""
        if key not in self.fields:
            return self._absent(key, default)
        value = self.fields[key]
        if not isinstance(value, list) or (non_empty and not value):
            raise self.error(f"{self.name(key)} must be {'a non-empty' if non_empty else 'an'} array, "
                             f"got {shown_value(value)}")
        return value

    def table(self, key: str, *, required: bool = False) -> TomlTable:
        """A table field as a reader of its own (named ``where.key``); an absent one reads as an empty
        table, or is refused when ``required``."""
        if key not in self.fields:
            self._absent(key, REQUIRED if required else None)
            return TomlTable({}, self.name(key), self.error)
        value = self.fields[key]
        if not isinstance(value, dict):
            raise self.error(f"{self._label(key)} must be a table, got {shown_value(value)}")
        return TomlTable(value, self.name(key), self.error)

    def tables(self, key: str) -> Iterator[TomlTable]:
        """The tables of an array of tables (``[[key]]``), each a reader named ``where.key[i]``, each checked
        as it is reached (a bad element after a bad field of an earlier one is not the one named); absent:
        none."""
        if key not in self.fields:
            return
        value = self.fields[key]
        name = self.name(key)
        if not isinstance(value, list):
            raise self.error(f"{name} must be an array of tables [[{key}]], got {shown_value(value)}")
        for i, item in enumerate(value):
            if not isinstance(item, dict):
                raise self.error(f"{name}[{i}] must be a table, got {shown_value(item)}")
            yield TomlTable(item, f"{name}[{i}]", self.error)
