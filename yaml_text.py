"""A YAML file a user wrote (a rig file), read so that every problem of its text is named with
its line: a syntax error's line and column (:func:`yaml_problem`), every key given twice in one
mapping (:func:`duplicate_keys`: YAML itself keeps the last one without a word), and the line of
the key a settings problem names (:func:`locate`: ``plan.groups must be ...`` becomes ``line 31:
plan.groups must be ...``).

This module imports no layer of the project: every layer may use it (the rig file is read by
recordings/ and acquire/, the emulator's rig by drivers/).
"""

from __future__ import annotations

import re

import yaml


def yaml_problem(exc: yaml.YAMLError) -> str:
    """PyYAML's error in one line: what is wrong and where (1-based line and column)."""
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{getattr(exc, 'problem', None) or 'a syntax error'}{where}"


def load_mapping(text: str, where: str, error: type[Exception], sections: str) -> dict:
    """``text`` (a file's YAML, ``where`` naming it) parsed into the mapping it must be; ``error``
    naming the syntax error's line, or what the mapping holds (``sections``), otherwise."""
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f"{where} is not valid YAML ({yaml_problem(exc)}). Fix the syntax (indentation, colons, "
                    "brackets) and retry.") from None
    if not isinstance(raw, dict):
        raise error(f"{where} must be a YAML mapping with {sections}.")
    return raw


def _walk(text: str):
    """``(path, key, line, first_line_or_None)`` for every mapping key of the YAML ``text``
    (``path`` the keys above it; ``first_line_or_None`` the line where the same key was already
    given in that mapping); nothing for a text that does not compose."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError:
        return  # the parse reports it
    stack = [(root, ())]
    while stack:
        node, path = stack.pop()
        if isinstance(node, yaml.SequenceNode):
            stack += [(n, (*path, f"[{i}]")) for i, n in enumerate(node.value)]
        if not isinstance(node, yaml.MappingNode):
            continue
        first: dict[str, int] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                continue
            key, line = str(key_node.value), key_node.start_mark.line + 1
            yield path, key, line, first.get(key)
            first.setdefault(key, line)
            stack.append((value_node, (*path, key)))


def duplicate_keys(text: str, where: str) -> list[str]:
    """One problem (opened by ``where``) for every key given twice in one mapping of ``text``
    (two ``wrist:`` cameras, two ``mount:`` keys), naming both lines and the fix."""
    problems = []
    for path, key, line, first in _walk(text):
        if first is None:
            continue
        inside = f" in '{'.'.join(path)}'" if path else " at the top level"
        fix = (f"two cameras named '{key}'? Give each camera its own name" if path == ("cameras",) else
               "keep one of them")
        problems.append(f"{where}, line {line}: the key '{key}' is given twice{inside} (first at line {first}); "
                        f"YAML would keep only the last one. Fix: {fix}.")
    return sorted(problems, key=lambda p: int(re.search(r", line (\d+):", p).group(1)))


def key_lines(text: str) -> dict[str, int]:
    """The 1-based line of every key of ``text`` by its dotted path (``plan.groups``,
    ``cameras.wrist.intrinsics.K``); a key given twice keeps its first line."""
    lines: dict[str, int] = {}
    for path, key, line, _ in _walk(text):
        lines.setdefault(".".join((*path, key)).replace(".[", "["), line)
    return lines


_PATH = re.compile(r"[A-Za-z_][\w-]*(?:(?:\.[A-Za-z_][\w-]*)|\[\d+\])+|'[^'\s]+'")
_CAMERA = re.compile(r"camera '([^']+)'")


def _prefixes(path: str) -> list[str]:
    """``a.b[0].c`` and every path above it (a missing key is placed at its section's line)."""
    parts = re.split(r"(?=\.|\[)", path)
    return ["".join(parts[:i]).lstrip(".") for i in range(len(parts), 0, -1)]


def locate(problem: str, lines: dict[str, int]) -> str:
    """``problem`` (without its file) opened by the line of the first key it names that is in the
    file (``plan.groups``, ``'plann'``, ``camera 'wrist'``; a missing key: its section's line),
    unless the problem gives a line already."""
    if re.match(r"line \d+", problem):
        return problem
    named = sorted([(m.start(), m.group(0).strip("'")) for m in _PATH.finditer(problem)]
                   + [(m.start(), f"cameras.{m.group(1)}") for m in _CAMERA.finditer(problem)])
    for _, path in named:
        found = [prefix for prefix in _prefixes(path) if prefix in lines]
        if found:
            return f"line {lines[found[0]]}: {problem}"
    return problem


def locate_all(problems: list[str], where: str, text: str | None) -> list[str]:
    """Each of ``problems`` opened by ``where`` (the file, once: an opening ``where: ``,
    ``where, `` or ``rig file: `` is dropped) and, given the file's ``text``, the line of the key
    it names (:func:`locate`)."""
    lines = key_lines(text) if text else {}
    out = []
    for p in problems:
        for opening in (where + ": ", where + ", ", "rig file: "):
            if p.startswith(opening):
                p = p[len(opening):]
                break
        out.append(f"{where}: {locate(p, lines)}")
    return out


__all__ = ["duplicate_keys", "key_lines", "locate", "locate_all", "yaml_problem"]
