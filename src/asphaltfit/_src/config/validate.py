"""One validator for every TOML table: walk a table, collect every problem, report them all at once.

A reader walks its table with a :class:`Checker`::

    c = Checker()
    c.keys(table, ("size", "variant"), "texture")                  # unknown keys, with a hint
    size = c.value(table, "size", "texture", integer(lo=4), default=512)
    ...
    c.raise_if_any(path)                                           # one ConfigErrors with every problem

A *check* (:class:`Check`) converts a TOML value or raises :class:`Invalid`; on failure the checker
records a :class:`~asphaltfit._src.core.errors.Problem` and returns the default, so the walk goes on and finds
the next problem. Every problem reads ``<dotted.key>: <what was wrong>; expected <what>[; try <TOML>]``:
values are shown as TOML (``"big"``, ``true``, ``[1, 2]``), and a hint after "try" is a line of valid TOML
for the key's table (``frequency = 0.009765625``, never ``5/512``), e.g. the closest allowed key with the
value that was given, or the closest allowed choice.

Numbers are computed in float32, so every number a check accepts (:func:`number`, :func:`vector`) is one that
float32 holds for what it means, whatever the key's own bounds (:func:`float32_number`, the one place this is
decided). What it means is one of three :class:`Scale` s, each with the largest absolute value float32 holds
for it:

* :data:`MAGNITUDE` (the default), at most 1e9: a depth, a colour, a weight, a light direction or intensity,
  whose products and squares in a render or a fit's loss and gradients stay finite in float32 (3.4e38).
* :data:`RELATIVE`, at most 1e34: an octave's amplitude, which only matters relative to the others' (the height
  is normalized by its range; a fit takes log-amplitudes): float32 holds a sum of many such.
* :data:`LATTICE`, at most 4096: a position on the noise lattice (``z``, ``offset``), where float32 still
  resolves 1/2048 of a cell (``noise/simplex.py``, Precision).

A non-zero number below float32's smallest normal :data:`FLOAT32_TINY` (1.2e-38; XLA flushes smaller ones to
zero) counts as the zero it becomes, so ``[1e-320, 0, 0]`` is "all 0" and ``repeat = 1e-320`` is not "> 0". A
number outside its scale is reported with that reason. Integers are always bounded (:func:`integer` takes
``hi``).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import tomli_w

from asphaltfit._src.core.errors import ConfigErrors, Problem
from asphaltfit._src.core.safe_text import has_control

__all__ = [
    "FLOAT32_TINY",
    "LATTICE",
    "MAGNITUDE",
    "RELATIVE",
    "REQUIRED",
    "Check",
    "Checker",
    "Invalid",
    "Scale",
    "boolean",
    "closest",
    "float32_number",
    "integer",
    "names",
    "number",
    "one_of",
    "short_number",
    "show",
    "text",
    "toml_key",
    "toml_value",
    "vector",
]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()
"""``Checker.value(..., default=REQUIRED)``: a missing key is a problem."""

_NO_SUGGESTION: Any = object()


class Invalid(Exception):
    """Raised by a check: the value does not fit.

    Args:
      expected: what was expected, when it says more than the check's own ``expected``.
      suggestion: a corrected value (any TOML value) for the hint, if one is close.
    """

    def __init__(self, expected: str = "", *, suggestion: Any = _NO_SUGGESTION):
        super().__init__(expected)
        self.expected = expected
        self.suggestion = suggestion


@dataclasses.dataclass(frozen=True)
class Check:
    """What a value must be (``expected``, for messages) and how to convert it (raises :class:`Invalid`)."""

    expected: str
    convert: Callable[[Any], Any]

    def __call__(self, value: Any) -> Any:
        return self.convert(value)


# --- TOML text ------------------------------------------------------------------------------------------


def toml_key(key: str) -> str:
    """``key`` as a TOML key: bare when it can be, else a quoted string."""
    key = str(key)
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else toml_value(key)


def toml_value(value: Any) -> str:
    """``value`` as inline TOML: ``"glm"``, ``0.009765625``, ``true``, ``[1, 2]``, ``{ quantiles = 20.0 }``.

    Raises:
      TypeError: ``value`` has no TOML form (``None``, an object).
    """
    if isinstance(value, dict):
        if not value:
            return "{}"
        return "{ " + ", ".join(f"{toml_key(k)} = {toml_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return tomli_w.dumps({"v": value}).removeprefix("v = ").rstrip("\n")


def show(value: Any) -> str:
    """A value for a message: its TOML form (its ``repr`` when it has none), at most 60 characters."""
    try:
        shown = toml_value(value)
    except TypeError:
        shown = repr(value)
    return shown if len(shown) <= 60 else shown[:57] + "..."


def closest(word: Any, choices: Sequence[str]) -> str | None:
    """The choice closest to ``word`` (ignoring case), or ``None`` when none is close."""
    lower = {c.lower(): c for c in choices}
    match = difflib.get_close_matches(str(word).lower(), list(lower), n=1)
    return lower[match[0]] if match else None


def _join(at: str, key: str) -> str:
    return f"{at}.{key}" if at else key


# --- checks ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Scale:
    """What a number means, for how large float32 lets it be (module docstring).

    Attributes:
      limit: the largest absolute value.
      meaning: what such a number is, for messages ("a magnitude").
    """

    limit: float
    meaning: str


#: A product of two magnitudes, squared (1e36), stays below float32's largest number, 3.4028235e38.
MAGNITUDE = Scale(1e9, "a magnitude")
#: An amplitude relative to the other octaves': float32 holds the sum of ten thousand of them (1e38).
RELATIVE = Scale(1e34, "an amplitude relative to the other octaves'")
#: A position on the noise lattice: float32's spacing at 4096 is 2**-11 of a cell.
LATTICE = Scale(4096.0, "a position on the noise lattice")
#: float32's smallest normal number, 2**-126: a non-zero number below it is flushed to zero.
FLOAT32_TINY = 2.0**-126


def _is_number(x: Any) -> bool:
    """A finite int or float (not a boolean); an integer beyond float64 is a number, and infinite."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return False
    return isinstance(x, int) or math.isfinite(x)


def float32_number(x: Any, *, scale: Scale = MAGNITUDE) -> float:
    """``x`` as the float the texture computes with: a finite number within ``scale.limit``, a non-zero one
    below :data:`FLOAT32_TINY` flushed to 0.0 (module docstring).

    Raises:
      Invalid: ``x`` is not a finite number (no reason given: the check's ``expected`` says it), or it is
        beyond the float32 range (the reason, for the check to add to its ``expected``).
    """
    if not _is_number(x):
        raise Invalid()
    value = float(x) if abs(x) <= 1e300 else math.inf  # an integer beyond float64 would overflow
    if abs(value) > scale.limit:
        raise Invalid(f"at most {short_number(scale.limit)} in absolute value ({scale.meaning} in float32)")
    return 0.0 if abs(value) < FLOAT32_TINY else value


def _float32(x: Any, scale: Scale, expected: str) -> float:
    """:func:`float32_number`, its float32 reason (if any) appended to ``expected``."""
    try:
        return float32_number(x, scale=scale)
    except Invalid as bad:
        raise Invalid(f"{expected}, {bad.expected}" if bad.expected else "") from None


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(float(x))


def short_number(x: float) -> str:
    """``x`` for a message, a power of ten as such: ``4096``, ``1e6``, ``1.2e-38``."""
    if 1e-4 <= abs(x) < 1e5 or x == 0:
        return _num(x)
    return f"{x:.2g}".replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")


_FLUSHED = f"in float32 (where a number below {short_number(FLOAT32_TINY)} in absolute value is 0)"


def _bounds(lo, hi, lo_open, hi_open) -> str:
    if lo is not None and hi is not None:
        return f" in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f" {'>' if lo_open else '>='} {_num(lo)}"
    if hi is not None:
        return f" {'<' if hi_open else '<='} {_num(hi)}"
    return ""


def _within(x, lo, hi, lo_open, hi_open) -> bool:
    if lo is not None and (x <= lo if lo_open else x < lo):
        return False
    return hi is None or (x < hi if hi_open else x <= hi)


def number(
    *, lo=None, hi=None, lo_open: bool = False, hi_open: bool = False, scale: Scale = MAGNITUDE
) -> Check:
    """A finite number (an integer is accepted) within the bounds and within float32's range for its ``scale``
    (module docstring); returns a ``float``."""
    bounds = _bounds(lo, hi, lo_open, hi_open)
    expected = "a number" + bounds if bounds else "a finite number"

    def convert(x):
        value = _float32(x, scale, expected)
        if not _within(value, lo, hi, lo_open, hi_open):
            raise Invalid(f"{expected} {_FLUSHED}" if value != x else "")
        return value

    return Check(expected, convert)


def integer(*, lo: int, hi: int) -> Check:
    """An integer (not a float, not a boolean) in ``[lo, hi]``; returns an ``int``. Both bounds are required:
    an integer goes into sizes, counts or a seed, none of which is unbounded."""

    def convert(x):
        if isinstance(x, bool) or not isinstance(x, int) or not _within(x, lo, hi, False, False):
            raise Invalid()
        return x

    return Check("an integer" + _bounds(lo, hi, False, False), convert)


def _boolean(x):
    if not isinstance(x, bool):
        raise Invalid()
    return x


boolean = Check("true or false", _boolean)


def one_of(choices: Sequence[str]) -> Check:
    """One of ``choices``; the hint is the closest choice."""
    choices = tuple(choices)

    def convert(x):
        if isinstance(x, str) and x in choices:
            return x
        match = closest(x, choices) if isinstance(x, str) else None
        raise Invalid(suggestion=match) if match else Invalid()

    return Check("one of " + ", ".join(toml_value(c) for c in choices), convert)


def names(choices: Sequence[str], *, noun: str) -> Check:
    """A list of distinct names from ``choices``; returns a tuple. The hint replaces each unknown name by
    its closest choice (or drops it)."""
    choices = tuple(choices)
    expected = f"a list of distinct {noun} names from " + ", ".join(toml_value(c) for c in choices)

    def convert(x):
        if not isinstance(x, list | tuple) or not all(isinstance(e, str) for e in x):
            raise Invalid()
        if all(e in choices for e in x) and len(set(x)) == len(x):
            return tuple(x)
        fixed = [e if e in choices else closest(e, choices) for e in x]
        raise Invalid(suggestion=list(dict.fromkeys(e for e in fixed if e is not None)))

    return Check(expected, convert)


def vector(n: int, *, nonnegative: bool = False, nonzero: bool = False, scale: Scale = MAGNITUDE) -> Check:
    """A list of ``n`` finite numbers, each within float32's range for its ``scale`` (module docstring;
    ``nonzero``: not all 0 once in float32); returns a tuple of floats."""
    expected = f"a list of {n} numbers" + (" >= 0" if nonnegative else "") + (", not all 0" if nonzero else "")

    def convert(x):
        if not isinstance(x, list | tuple) or len(x) != n:
            raise Invalid()
        values = tuple(_float32(e, scale, expected) for e in x)
        if (nonnegative and min(values) < 0) or (nonzero and not any(values)):
            raise Invalid(f"{expected} {_FLUSHED}" if values != tuple(x) else "")
        return values

    return Check(expected, convert)


def text(*, expected: str = "a string", nonempty: bool = False, one_line: bool = False) -> Check:
    """A string (non-empty if asked; with ``one_line``, without line breaks or other control characters,
    ``safe_text.has_control``: a name that goes into generated files' comments)."""
    if one_line:
        expected += " on one line, without control characters"

    def convert(x):
        if not isinstance(x, str) or (nonempty and not x) or (one_line and has_control(x)):
            raise Invalid()
        return x

    return Check(expected, convert)


# --- the checker ----------------------------------------------------------------------------------------


class Checker:
    """Collects the problems of one document while its tables are read (module docstring).

    ``at`` arguments are the dotted path of the table being read (``""`` for the document itself,
    ``"scene.camera"``, ``"octaves[2]"``).
    """

    def __init__(self) -> None:
        self.problems: list[Problem] = []

    def add(self, key: str, what: str, expected: str, *, hint: str = "") -> None:
        """Records a problem at the dotted ``key``."""
        self.problems.append(Problem(key=key, what=what, expected=expected, hint=hint))

    def got(self, key: str, value: Any, expected: str, *, hint: str = "", why: str = "") -> None:
        """Records ``<key>: got <value>[ (why)]; expected <expected>``."""
        self.add(key, f"got {show(value)}" + (f" ({why})" if why else ""), expected, hint=hint)

    def keys(self, table: dict, allowed: Sequence[str], at: str) -> None:
        """Reports each key of ``table`` not in ``allowed``; the hint is the closest allowed key with the
        value that was given."""
        for key, value in table.items():
            if key in allowed:
                continue
            match = closest(key, allowed)
            hint = ""
            if match is not None:
                try:
                    hint = f"{toml_key(match)} = {toml_value(value)}"
                except TypeError:
                    pass
            self.add(_join(at, str(key)), "unknown key", "one of " + ", ".join(allowed), hint=hint)

    def value(self, table: dict, key: str, at: str, check: Check, *, default: Any) -> Any:
        """``check(table[key])``; ``default`` when the key is absent (a problem if ``REQUIRED``) or the
        value does not fit (recorded as a problem)."""
        where = _join(at, key)
        fallback = None if default is REQUIRED else default
        if key not in table:
            if default is REQUIRED:
                self.add(where, "missing", check.expected)
            return fallback
        given = table[key]
        try:
            return check(given)
        except Invalid as bad:
            hint = ""
            if bad.suggestion is not _NO_SUGGESTION:
                hint = f"{toml_key(key)} = {toml_value(bad.suggestion)}"
            self.got(where, given, bad.expected or check.expected, hint=hint)
            return fallback

    def table(self, parent: dict, key: str, at: str) -> dict | None:
        """The table ``parent[key]`` (``{}`` when absent), or ``None`` (a problem) when it is not a table."""
        value = parent.get(key, {})
        if isinstance(value, dict):
            return value
        self.got(_join(at, key), value, f"a table [{_join(at, key)}]")
        return None

    def tables(self, parent: dict, key: str, at: str, *, required: bool = False) -> Iterator[tuple[str, dict]]:
        """Yields ``(dotted key, table)`` for each table of the array of tables ``parent[key]``; anything
        else is a problem (recorded in document order, as the tables are read). ``required``: at least
        one table."""
        where = _join(at, key)
        if key not in parent:
            if required:
                self.add(where, "missing", f"at least one [[{where}]] table")
            return
        value = parent[key]
        if not isinstance(value, list):
            self.got(where, value, f"an array of tables [[{where}]]")
            return
        if required and not value:
            self.got(where, value, f"at least one [[{where}]] table")
            return
        for k, item in enumerate(value):
            if isinstance(item, dict):
                yield f"{where}[{k}]", item
            else:
                self.got(f"{where}[{k}]", item, "a table")

    def raise_if_any(self, path: str) -> None:
        """Raises one :class:`ConfigErrors` with every problem recorded, if any."""
        if self.problems:
            raise ConfigErrors(str(path), self.problems)
