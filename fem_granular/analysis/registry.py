"""The registry of measures and the frozen result of a frame's analysis.

A measure is a :class:`Measure`: a name, the CSV columns it adds (each a dotted path into
the JSON result, or a function of it), a ``compute`` that returns its part of the JSON
result, and optionally a phrase for ``fem-granular analyze``. :func:`register` adds one;
:func:`~fem_granular.analysis.analyze_frame` runs every registered measure in order and
returns a :class:`FrameResult`, whose :meth:`~FrameResult.row`,
:meth:`~FrameResult.columns` and :meth:`~FrameResult.to_json` are what ``analysis.csv``,
``analysis.json``, the study's ``results.csv`` and the CLI are made of. Nothing else lists
the measures.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["FrameResult", "Measure", "analysis_columns", "describe", "measures", "register",
           "unregister"]

#: A column's value: a dotted path into the JSON result, or a function of it.
Getter = str | Callable[[Mapping], Any]


@dataclass(frozen=True)
class Measure:
    """One registered measure.

    Attributes
    ----------
    name
        Unique name.
    columns
        The CSV columns it adds, in order: column name -> a dotted path into the JSON
        result (``"oscillons.count"``) or a function of the JSON result.
    compute
        ``compute(frame, so_far)`` -> its part of the JSON result, a dict of JSON-ready
        values (None for undefined) that is merged into the result: new keys are added, a
        dict under an existing key is merged into that dict, nothing is overwritten.
        ``frame`` is the :class:`~fem_granular.analysis.frame.FrameData` (the fields, the
        mesh's sampler, the model's scales, shared intermediates), ``so_far`` the result of
        the measures registered before.
    text
        ``text(result)`` -> a short phrase for the line ``fem-granular analyze`` prints, or
        None for no phrase.
    """

    name: str
    columns: Mapping[str, Getter]
    compute: Callable[[Any, Mapping], Mapping]
    text: Callable[[Mapping], str] | None = None


_MEASURES: dict[str, Measure] = {}
#: The column every row starts with, from the classifier (not a measure: it reads them all).
CLASS_COLUMN = "classification"


def register(measure: Measure) -> Measure:
    """Add a measure after those registered so far (its columns after theirs).

    Raises
    ------
    ValueError
        A measure of that name, or a column of that name, is registered already.
    """
    if measure.name in _MEASURES:
        raise ValueError(f"a measure named {measure.name!r} is registered already")
    taken = set(analysis_columns()) & set(measure.columns)
    if taken:
        raise ValueError(f"measure {measure.name!r}: columns {sorted(taken)} are taken")
    _MEASURES[measure.name] = measure
    return measure


def unregister(name: str) -> None:
    """Remove the measure ``name`` (a plug-in's, or a test's)."""
    del _MEASURES[name]


def measures() -> tuple[Measure, ...]:
    """The registered measures, in the order they run."""
    return tuple(_MEASURES.values())


def analysis_columns() -> tuple[str, ...]:
    """The columns of a frame's row: ``classification``, then every measure's."""
    return (CLASS_COLUMN, *(c for m in _MEASURES.values() for c in m.columns))


def describe(result: Mapping) -> str:
    """The phrases of the measures for a JSON result, after its class (the CLI's line)."""
    phrases = [m.text(result) for m in _MEASURES.values() if m.text is not None]
    return ", ".join([result[CLASS_COLUMN], *(p for p in phrases if p)])


def merge(into: dict, part: Mapping, where: str = "") -> None:
    """Merge a measure's ``part`` into the result ``into`` (see :attr:`Measure.compute`)."""
    for key, value in part.items():
        old = into.get(key)
        if isinstance(old, dict) and isinstance(value, Mapping):
            merge(old, value, f"{where}{key}.")
        elif key in into:
            raise ValueError(f"two measures write the result's {where}{key}")
        else:
            into[key] = value


def column_value(result: Mapping, getter: Getter) -> Any:
    """A column's value in a JSON result: follow the dotted path, or call the function."""
    if callable(getter):
        return getter(result)
    value: Any = result
    for key in getter.split("."):
        value = value[key]
    return value


# ----------------------------------------------------------------------------- the result


class _ReadOnly(dict):
    """A dict that refuses changes: the nested parts of a :class:`FrameResult`."""

    __slots__ = ()

    def _refuse(self, *_args: Any, **_kwargs: Any) -> None:
        raise TypeError("an analysis result is read-only; change a copy of to_json()")

    __setitem__ = __delitem__ = __ior__ = _refuse
    clear = pop = popitem = setdefault = update = _refuse

    def __reduce__(self) -> tuple:
        return type(self), (dict(self),)

    def __copy__(self) -> _ReadOnly:
        return self

    def __deepcopy__(self, _memo: dict) -> _ReadOnly:
        return self


def _freeze(value: Any) -> Any:
    if isinstance(value, Mapping):
        return _ReadOnly({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(_freeze(v) for v in value)
    return value


def _thaw(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [_thaw(v) for v in value]
    return value


class FrameResult(_ReadOnly):
    """The analysis of one frame: a read-only mapping of its JSON result.

    ``result["oscillons"]["count"]`` reads it as the dict of earlier versions did (lists are
    tuples here); :meth:`to_json` is a plain, writable copy; :meth:`row` the CSV row, with
    the columns :meth:`columns` in order; :meth:`text` the CLI's phrase. Built by
    :func:`~fem_granular.analysis.analyze_frame` from the measures registered then.
    """

    __slots__ = ("_row", "_text")

    def __init__(self, result: Mapping, row: Mapping[str, Any], text: str) -> None:
        dict.__init__(self, _freeze(result))
        self._row = tuple(row.items())
        self._text = text

    @classmethod
    def of(cls, result: Mapping) -> FrameResult:
        """The result of a JSON ``result`` with the registered measures' columns and text."""
        getters = {CLASS_COLUMN: CLASS_COLUMN,
                   **{c: g for m in _MEASURES.values() for c, g in m.columns.items()}}
        return cls(result, {c: column_value(result, g) for c, g in getters.items()},
                   describe(result))

    def __reduce__(self) -> tuple:
        return type(self), (dict(self), dict(self._row), self._text)

    def columns(self) -> tuple[str, ...]:
        """The names of :meth:`row`, in order (``classification`` first)."""
        return tuple(c for c, _ in self._row)

    def row(self) -> dict[str, Any]:
        """The scalars that go into a CSV row (None for undefined values)."""
        return dict(self._row)

    def to_json(self) -> dict[str, Any]:
        """The whole result as plain JSON-ready dicts and lists (a copy)."""
        return _thaw(self)

    def text(self) -> str:
        """The class and the measures' phrases, as ``fem-granular analyze`` prints them."""
        return self._text
