"""Validation of user input: one reader of TOML tables and one check for each kind of value.

Every input a user gives — a case file's sections, a ``[container]`` of any shape, a study
file, the numbers of a command-line flag — is checked here, so that the same fault gets
the same message wherever it is made. A message names the field (``[section] key``, or
``--flag``), says what is allowed and shows what was given as it looks in the TOML file,
for example::

    bad.toml: [model] gamma must be a finite number >= 0; given -0.1.

The checks raise :class:`~fem_granular.errors.CaseError` by default; command-line flags
pass ``error=InputError``. Both are :class:`~fem_granular.errors.InputError`, which the
CLI turns into exit status 2.

Examples
--------
>>> t = Table({"h": 0.5, "seed": 3}, "[mesh]")
>>> t.real("h", low=0, strict=True), t.integer("seed", 0)
(0.5, 3)
>>> t.real("width", 1.0, low=0)
1.0
>>> real("--eta", -1.0, low=0, strict=True, error=InputError)
Traceback (most recent call last):
  ...
fem_granular.errors.InputError: --eta must be a finite number > 0; given -1.0.
"""

from __future__ import annotations

import math
import os
import re
import sys
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from .errors import CaseError, InputError

__all__ = ["MISSING", "TOML_LIMIT", "Table", "as_float", "choice", "fmt", "integer", "options",
           "parse_toml", "path_problem", "read_toml", "real", "show", "toml_string"]

#: The default of a required key: :meth:`Table.get` fails when the key is absent.
MISSING: Any = object()


def fmt(x: float) -> str:
    """A number as titles and messages show it (``%g``)."""
    return f"{x:g}"

def toml_string(text: str) -> str:
    """``text`` as a TOML basic string (quotes, backslashes and control characters escaped)."""
    escaped = text.replace("\\", "\\\\").replace('"', '\\"')
    escaped = re.sub(r"[\x00-\x1f\x7f]", lambda c: f"\\u{ord(c.group()):04x}", escaped)
    return f'"{escaped}"'


def show(value: Any) -> str:
    """The given value as a physicist would recognise it from the TOML file (cut at 60)."""
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, str):
        text = f"{toml_string(value)} (a string)"
    elif isinstance(value, int | float | list):
        text = repr(value)
    else:
        return f"a value of type {type(value).__name__}"
    return text if len(text) <= 60 else f"{text[:50]}... (cut)"


def options(allowed: Iterable[str]) -> str:
    """``"a", "b", "c"``: the allowed strings of a choice, quoted as in TOML."""
    return ", ".join(f'"{o}"' for o in allowed)


def as_float(value: Any) -> float | None:
    """``value`` as a finite float, or None if it is not a finite real number.

    Booleans are not numbers here (``radius = true`` is a typo, not 1); NumPy scalars are.
    """
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        return None
    try:
        number = float(value)
    except OverflowError:  # a Python int beyond the float range (TOML integers are unbounded)
        return None
    return number if math.isfinite(number) else None


def _raise(error: type[InputError], prefix: str, message: str) -> NoReturn:
    raise error(prefix + message)


def real(name: str, value: Any, *, low: float | None = None, strict: bool = False,
         nonzero: bool = False, prefix: str = "", error: type[InputError] = CaseError) -> float:
    """``value`` as a finite float, with ``low`` a lower bound (exclusive when ``strict``).

    Raises ``error`` (``prefix`` + one sentence naming ``name``) otherwise.
    """
    what = _real_what(low, strict, nonzero)
    number = as_float(value)
    if (
        number is None
        or (low is not None and (number < low or (strict and number == low)))
        or (nonzero and number == 0)
    ):
        _raise(error, prefix, f"{name} must be {what}; given {show(value)}.")
    return number


def _real_what(low: float | None, strict: bool, nonzero: bool) -> str:
    what = "a finite number"
    if low is not None:
        what += f" {'>' if strict else '>='} {low:g}"
    if nonzero:
        what += " other than 0"
    return what


def integer(name: str, value: Any, *, low: int = 0, prefix: str = "",
            error: type[InputError] = CaseError) -> int:
    """``value`` if it is a whole number ``>= low`` (not a boolean, not a float)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        _raise(error, prefix, f"{name} must be a whole number >= {low}; given {show(value)}.")
    return value


def choice(name: str, value: Any, allowed: Iterable[str], *, prefix: str = "",
           error: type[InputError] = CaseError) -> str:
    """``value`` if it is one of the strings ``allowed``."""
    allowed = tuple(allowed)
    if not isinstance(value, str) or value not in allowed:
        _raise(error, prefix, f"{name} must be one of {options(allowed)}; given {show(value)}.")
    return value


class Table:
    """A TOML table being validated: reads typed values and raises on misuse.

    Parameters
    ----------
    data : Any
        The table as ``tomllib`` gives it; anything but a dict is refused.
    label : str
        How the table is named in messages, e.g. ``"[model]"`` or ``"[initial] bumps #2"``;
        a key is named ``"<label> <key>"``.
    prefix : str, optional
        Put before every message, e.g. ``"case.toml: "``.
    error : type, optional
        The exception raised, :class:`~fem_granular.errors.CaseError` by default.
    """

    def __init__(self, data: Any, label: str, prefix: str = "",
                 error: type[InputError] = CaseError):
        self.label = label
        self.prefix = prefix
        self.error = error
        if not isinstance(data, dict):
            self.fail(f"{label} must be a table of keys, given {show(data)}.")
        self.data = data

    def fail(self, message: str) -> NoReturn:
        """Raise the table's error with ``message`` (after the prefix)."""
        _raise(self.error, self.prefix, message)

    def name(self, key: str) -> str:
        """The key as messages name it: ``"[model] gamma"``."""
        return f"{self.label} {key}"

    def check_keys(self, allowed: Iterable[str], context: str = "") -> None:
        """Refuse a key that is not ``allowed``; ``context`` says why, after its name."""
        allowed = tuple(allowed)
        for key in self.data:
            if key not in allowed:
                self.fail(
                    f"Unknown key {self.name(key)}{context}; the allowed keys are "
                    f"{', '.join(allowed)}."
                )

    def get(self, key: str, default: Any, what: str) -> Any:
        """The raw value of ``key``, or ``default``; ``what`` says what a missing key needs."""
        if key in self.data:
            return self.data[key]
        if default is MISSING:
            self.fail(f"Missing required key {self.name(key)}: give {what}.")
        return default

    def real(self, key: str, default: Any = MISSING, *, low: float | None = None,
             strict: bool = False, nonzero: bool = False) -> float:
        """A finite float; ``low`` is a lower bound (exclusive when ``strict``)."""
        value = self.get(key, default, _real_what(low, strict, nonzero))
        return real(self.name(key), value, low=low, strict=strict, nonzero=nonzero,
                    prefix=self.prefix, error=self.error)

    def integer(self, key: str, default: Any = MISSING, *, low: int = 0) -> int:
        """A whole number ``>= low``."""
        value = self.get(key, default, f"a whole number >= {low}")
        return integer(self.name(key), value, low=low, prefix=self.prefix, error=self.error)

    def choice(self, key: str, allowed: Iterable[str], default: Any = MISSING) -> str:
        """One of the strings ``allowed``."""
        allowed = tuple(allowed)
        value = self.get(key, default, f"one of {options(allowed)}")
        return choice(self.name(key), value, allowed, prefix=self.prefix, error=self.error)


_UTF8_HINT = "use a UTF-8 locale (e.g. LC_ALL=C.UTF-8, or PYTHONUTF8=1) and a UTF-8 name"
#: The longest file name and path Linux takes, in bytes (NAME_MAX; PATH_MAX less its NUL).
_NAME_MAX, _PATH_MAX = 255, 4095


def path_problem(text: str, recorded: bool = False) -> str | None:
    """Why ``text`` cannot name a file at all (a NUL byte, a name longer than 255 bytes, a
    path longer than 4095), or None. Checked before the path reaches the file system, whose
    ValueError or ENAMETOOLONG would otherwise surface as a traceback.

    With ``recorded`` (a path that is written into a file or printed: an output, a case's
    paths), also a name that is not text: bytes that the file-system encoding could not
    decode (a non-UTF-8 name, or any non-ASCII name under an ASCII locale such as
    ``LC_ALL=C``), which no UTF-8 file can hold."""
    if "\0" in text:
        return "it contains a NUL byte"
    try:
        raw = os.fsencode(text)
    except UnicodeEncodeError:          # a non-ASCII name under an ASCII locale
        return (f"it has characters that the file-system encoding "
                f"({sys.getfilesystemencoding()}) cannot hold; {_UTF8_HINT}")
    longest = max(len(part) for part in raw.split(b"/"))
    if longest > _NAME_MAX:
        return f"one of its names is {longest} bytes long, and at most {_NAME_MAX} are allowed"
    if len(raw) > _PATH_MAX:
        return f"it is {len(raw)} bytes long, and at most {_PATH_MAX} are allowed"
    if recorded and not _is_text(text):
        return (f"its name is not text in the file-system encoding "
                f"({sys.getfilesystemencoding()}), so it cannot be recorded; {_UTF8_HINT}")
    return None


def _is_text(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:          # surrogate escapes of undecodable bytes
        return False
    return True


#: The largest TOML file read (a case, a study, a ``--set`` value): a case is a few kB, and
#: a polygon of 5000 vertices about 200 kB.
TOML_LIMIT = 1 << 20


def parse_toml(text: str, where: str) -> dict[str, Any]:
    """``text`` parsed as TOML, or a :class:`~fem_granular.errors.CaseError` that starts
    with ``where`` and gives the line and the parser's reason: also for what the parser
    does not report as TOML errors, nesting deeper than Python's recursion limit and
    integers of more than 4300 digits."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        reason = _describe_toml_error(err, text)
    except RecursionError:
        reason = "arrays or tables nested too deeply."
    except ValueError:                  # int() of more than sys.get_int_max_str_digits()
        reason = (f"an integer has more than {sys.get_int_max_str_digits()} digits; give "
                  "numbers of a sensible size.")
    raise CaseError(f"{where}: not valid TOML: {reason}")


def _describe_toml_error(err: tomllib.TOMLDecodeError, text: str) -> str:
    """The parser's reason, with the offending line quoted when the parser names one."""
    reason = str(err)
    found = re.search(r"\(at line (\d+), column (\d+)\)", reason)
    if not found:
        return reason + "."
    lineno = int(found.group(1))
    lines = text.splitlines()
    quoted = f": {lines[lineno - 1].strip()!r}" if 0 < lineno <= len(lines) else ""
    return f"line {lineno}, column {found.group(2)}{quoted}: {reason[: found.start()].strip()}."


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML file that a user names (``what``: "case file", "study file"), read as one
    regular file of at most :data:`TOML_LIMIT` bytes (:func:`fem_granular.safe_read.
    read_regular_text`: a FIFO or device is refused, not waited on) and parsed with
    :func:`parse_toml`.

    Raises
    ------
    CaseError
        A path that cannot name a file, a missing file ("not found"), one that is not a
        regular UTF-8 file within the limit, or not valid TOML.
    """
    from .safe_read import UnsafeFileError, read_regular_text

    problem = path_problem(str(path))
    if problem is not None:
        raise CaseError(f"{str(path)!r}: not a usable path: {problem}.")
    try:
        text = read_regular_text(path, what, TOML_LIMIT, follow=True)
    except UnsafeFileError as err:
        if isinstance(err.__cause__, FileNotFoundError):
            raise CaseError(f"{path}: {what} not found.") from None
        raise CaseError(str(err)) from None
    return parse_toml(text, str(path))
