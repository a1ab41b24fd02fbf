"""The validator kit: a settings section (a rig-file mapping, a driver's config) is parsed once, at
the edge, into a frozen dataclass, and library code takes that object.

A settings class is a frozen dataclass whose fields carry their own rules::

    @dataclass(frozen=True)
    class PlanSettings:
        groups: int = setting(5, lo=1)
        min_angle_deg: float = setting(15.0, lo=0, hi=90, lo_open=True)
        mode: str = setting("auto", choices=("auto", "freedrive"))

    plan = parse_section(PlanSettings, rig_raw.get("plan"), "rig file: plan", error=SessionError)

The field's default is the only default (nothing restates it); an unknown key is an error that
lists the keys the section takes; types are strict (``'false'`` is not a bool, ``True`` is not an
int, ``40`` is a float but ``'40'`` is not); ranges and choices are checked with a message that
names the key, the value and what is allowed. Fields typed with another settings class are parsed
recursively. ``convert`` turns a checked value into the stored one (a pose6 into a 4x4, say) and
may raise ``ValueError`` with the reason. Every problem of a section is reported in one error
(:func:`raise_all`); :func:`gather` does the same across sections.

This module imports no layer of the project: every layer may use it.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any


class SettingsError(ValueError):
    """A setting the user must fix; the message names the key, the value and what is allowed."""


_RULES = "hybrid_handeye.settings"


def setting(default: Any = dataclasses.MISSING, *, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False, hi_open: bool = False, choices: tuple | None = None, length: int | None = None,
            convert: Callable[[Any], Any] | None = None, help: str = "") -> Any:
    """A dataclass field with validation rules (see the module docstring). Without a default the
    key is required. A mutable default (list, dict) is stored as a factory."""
    rules = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "choices": choices, "length": length,
             "convert": convert, "help": help}
    if isinstance(default, list | dict):
        return dataclasses.field(default_factory=lambda d=default: type(d)(d), metadata={_RULES: rules})
    return dataclasses.field(default=default, metadata={_RULES: rules})


def keys(cls) -> list[str]:
    """The keys a settings class takes, in declaration order."""
    return [f.name for f in dataclasses.fields(cls) if f.init]


def parse_section(cls, section: Mapping | None, where: str, *, error: type[Exception] = SettingsError,
                  prefix: str | None = None, base=None):
    """Parse ``section`` (None or a mapping) into ``cls``. ``where`` opens every message (``"rig
    file"``); ``prefix`` names the section in it (``"plan."``; default: none). Raises ``error``.

    ``base``, an instance of ``cls``, supplies the values of the keys the section leaves out in
    place of the field defaults: a second set of defaults (a simulated robot's roomier motion
    limits, say) written once, as an instance, not as a dict restating the fields."""
    prefix = prefix or ""
    if section is None:
        section = {}
    if not isinstance(section, Mapping):
        raise error(f"{where}: {prefix.rstrip('.') or 'the section'} must be a mapping of keys to values, "
                    f"got {section!r}.")
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    problems: list[Exception] = []
    unknown = sorted(str(k) for k in section if k not in fields)
    if unknown:
        section_name = f"the {prefix.rstrip('.')} section" if prefix else "this section"
        listed = ", ".join(prefix + u + _did_you_mean(u, fields) for u in unknown)
        problems.append(error(f"{where}: unknown key{'s' if len(unknown) > 1 else ''} {listed}; {section_name} takes "
                              f"{', '.join(fields)}."))
    values = {}
    for name, f in fields.items():
        if name not in section:
            if base is None and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                problems.append(error(f"{where}: {prefix}{name} is missing; it is required"
                                      f"{' (' + _rules(f)['help'] + ')' if _rules(f)['help'] else ''}."))
            continue
        try:
            values[name] = _value(section[name], hints[name], f, f"{prefix}{name}", where, error)
        except error as exc:  # every key's problem is named in one run
            problems.append(exc)
    raise_all(problems, where, error)
    return cls(**values) if base is None else dataclasses.replace(base, **values)


def _did_you_mean(key: str, known) -> str:
    """`` (did you mean groups?)`` for a misspelt key with a close known one, else ``""``."""
    close = difflib.get_close_matches(key, list(known), n=1)
    return f" (did you mean {close[0]}?)" if close else ""


@functools.cache
def _hints(cls) -> dict:
    """A settings class's resolved annotations, once per class: resolving compiles each string
    annotation (``from __future__ import annotations``), 150 ``compile`` calls per rig parse."""
    return typing.get_type_hints(cls)


def problems_of(exc: BaseException) -> list[str]:
    """The problems one error stands for (several when :func:`raise_all` joined them)."""
    return list(getattr(exc, "problems", None) or [str(exc)])


def raise_all(problems: list[BaseException], where: str, error: type[Exception]) -> None:
    """Raise nothing for no problem, the problem itself for one, and for several one ``error``
    listing them all (its ``problems`` attribute keeps them), so that a file with five mistakes
    is fixed in one run instead of five."""
    if not problems:
        return
    if len(problems) == 1:
        raise problems[0]
    listed = [p for exc in problems for p in problems_of(exc)]
    short = [p[len(where) + 2:] if p.startswith(where + ": ") else p for p in listed]
    exc = error(f"{where} has {len(listed)} problems (all of them are listed; fix them and run again):\n"
                + "\n".join(f"- {p}" for p in short))
    exc.problems = listed
    raise exc


def gather(parsers: Mapping[str, Callable[[], Any]], where: str, error: type[Exception],
           catch: tuple[type[Exception], ...]) -> dict[str, Any]:
    """Run every parser (a section each), collecting the ``catch`` errors of all of them; returns
    their results by name or raises them together (:func:`raise_all`)."""
    results, problems = {}, []
    for name, parse in parsers.items():
        try:
            results[name] = parse()
        except catch as exc:
            problems.append(exc)
    raise_all(problems, where, error)
    return results


def _rules(f: dataclasses.Field) -> dict:
    return f.metadata.get(_RULES, {"lo": None, "hi": None, "lo_open": False, "hi_open": False, "choices": None,
                                   "length": None, "convert": None, "help": ""})


def _value(v, hint, f: dataclasses.Field, key: str, where: str, error):
    rules = _rules(f)
    args = typing.get_args(hint)
    optional = (typing.get_origin(hint) in (typing.Union, types.UnionType)) and type(None) in args
    if optional:
        if v is None:
            return None
        rest = [a for a in args if a is not type(None)]
        hint = rest[0] if len(rest) == 1 else typing.Union[tuple(rest)]  # noqa: UP007
        if isinstance(v, str) and v.strip().lower() in ("none", "null") and str not in rest:
            raise error(f"{where}: {key} is the string {v!r}; write null (or ~) without quotes for none.")
    v = _typed(v, hint, key, where, error, rules)
    _check_range(v, key, where, error, rules)
    if rules["choices"] is not None and v not in rules["choices"]:
        raise error(f"{where}: {key} is {v!r}; use one of {', '.join(repr(c) for c in rules['choices'])}.")
    if rules["convert"] is not None:
        try:
            v = rules["convert"](v)
        except (TypeError, ValueError) as exc:
            raise error(f"{where}: {key}: {exc}") from None
    return v


def _describe(hint) -> str:
    origin = typing.get_origin(hint)
    if hint is bool:
        return "true or false"
    if hint is int:
        return "a whole number"
    if hint is float:
        return "a number"
    if hint is str:
        return "a string"
    if origin is tuple:
        return "a list"
    if dataclasses.is_dataclass(hint):
        return "a mapping"
    return getattr(hint, "__name__", str(hint))


def _typed(v, hint, key: str, where: str, error, rules: dict):
    origin = typing.get_origin(hint)
    bad = f"{where}: {key} must be {_describe(hint)}, got {v!r}."
    if hint is Any:
        return v
    if dataclasses.is_dataclass(hint):
        return parse_section(hint, v, where, error=error, prefix=key + ".")
    if hint is bool:
        if not isinstance(v, bool):
            raise error(bad + (" Write true or false without quotes." if isinstance(v, str) else ""))
        return v
    if hint is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise error(bad)
        return v
    if hint is float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise error(f"{where}: {key} must be a finite number, got {v!r}.")
        return float(v)
    if hint is str:
        if not isinstance(v, str) or not v:
            raise error(f"{where}: {key} must be a non-empty string, got {v!r}.")
        return v
    if origin is tuple:
        if not isinstance(v, list | tuple):
            raise error(bad)
        item_hints = typing.get_args(hint)
        n = rules["length"] if rules["length"] is not None else (
            None if len(item_hints) == 2 and item_hints[1] is Ellipsis else len(item_hints))
        if n is not None and len(v) != n:
            raise error(f"{where}: {key} must be a list of {n} values, got {v!r}.")
        item = item_hints[0] if item_hints else Any
        plain = dataclasses.field()
        return tuple(_value(x, item, plain, f"{key}[{i}]", where, error) for i, x in enumerate(v))
    if origin in (dict, Mapping) or hint is dict:
        if not isinstance(v, Mapping):
            raise error(bad)
        return dict(v)
    if isinstance(hint, type) and not isinstance(v, hint):
        raise error(bad)
    return v


def _check_range(v, key: str, where: str, error, rules: dict) -> None:
    lo, hi = rules["lo"], rules["hi"]
    if lo is None and hi is None:
        return
    for x in (v if isinstance(v, tuple) else (v,)):
        if not isinstance(x, int | float) or isinstance(x, bool):
            continue
        low_bad = lo is not None and (x <= lo if rules["lo_open"] else x < lo)
        high_bad = hi is not None and (x >= hi if rules["hi_open"] else x > hi)
        if low_bad or high_bad:
            raise error(f"{where}: {key} is {v!r}; it must be {_interval(rules)}.")


def _interval(rules: dict) -> str:
    lo, hi = rules["lo"], rules["hi"]
    if hi is None:
        return f"{'>' if rules['lo_open'] else '>='} {lo:g}"
    if lo is None:
        return f"{'<' if rules['hi_open'] else '<='} {hi:g}"
    return f"in {'(' if rules['lo_open'] else '['}{lo:g}, {hi:g}{')' if rules['hi_open'] else ']'}"


__all__ = ["SettingsError", "keys", "parse_section", "setting"]
