"""Scenario fields set from the command line: ``--set apf.R=0.6`` (`formation sim`, `compare`,
`sweep`) and ``--vary apf.R=0.5,0.6,0.7`` (`formation sweep`).

A key is a dotted path into the scenario's TOML, as the file spells it: ``apf.R``,
``controller.alpha``, ``duration_s``, ``mocap.rate_hz``. An entry of ``[[followers]]`` or
``[[obstacles]]`` is named by its id (``followers.2.xi``, ``obstacles.101.position``), not by
its place in the file; an entry of ``[[faults]]``, which have no id, by its place, from 0
(``faults.0.loss``). A value is a TOML value (``0.6``, ``[4.0, 4.0, 4.0]``, ``inf``,
``"0.1 + 0.01*t"``, ``true``); a bare word that is no TOML value is taken as a string
(``apf.gain=static``). A table the file does not have is made (``arena.x=[-3, 4]``).

The overrides are applied to the decoded TOML before it is checked, so an overridden scenario
is checked exactly as a file holding those values would be, and a wrong key or value gets the
same one line, naming the file, the ``--set`` and the field.
"""

from __future__ import annotations

import argparse
import re
import tomllib
from dataclasses import dataclass

# arrays of tables whose entries are named by their `id` field
_BY_ID = ("followers", "obstacles")
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*|-?\d+")


@dataclass(frozen=True)
class Override:
    """One field to set: its path, its value, and how the user wrote it (for messages)."""

    path: tuple[str, ...]
    value: object
    text: str  # KEY=VALUE, as given
    option: str = "--set"  # the option it came from (--set, or --vary for one value of it), for messages


def _split_key(text: str, form: str = "KEY=VALUE (e.g. apf.R=0.6)") -> tuple[str, str]:
    key, sep, value = text.partition("=")
    key, value = key.strip(), value.strip()
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"{text!r} is not {form}")
    parts = key.split(".")
    if not all(_KEY.fullmatch(p) for p in parts):
        raise argparse.ArgumentTypeError(f"{text!r}: {key!r} is not a dotted key (e.g. apf.R, followers.2.xi)")
    if not value:
        raise argparse.ArgumentTypeError(f"{text!r}: no value after '='")
    return key, value


def parse_value(text: str) -> object:
    """A TOML value, or the text itself when it is none (a bare word: a string). Text that opens
    an array, an inline table or a string (``[``, ``{``, a quote) is meant as TOML: if it is no
    TOML value, argparse's error names what is wrong with it (``[1, 2`` is not the string "[1, 2")."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError as exc:
        if text[:1] in "[{\"'":
            raise argparse.ArgumentTypeError(f"{text!r} is not a TOML value: {_toml_problem(exc)}") from None
        return text


def _toml_problem(exc: tomllib.TOMLDecodeError) -> str:
    """tomllib's message without its position, which is in the ``v = ...`` line parsed here."""
    text = re.sub(r"\s*\(at (line \d+, )?column \d+\)$|\s*\(at end of document\)$", "", str(exc))
    return text[:1].lower() + text[1:]


def split_values(text: str) -> list[str]:
    """``a,b,c`` split at the commas outside brackets, braces, parentheses and quotes (``[1, 2],[3,
    4]`` is two, and so is ``0.2*tanh(t),minimum(0.35*t,0.35)``: a reference's function takes
    commas)."""
    out, depth, quote, start = [], 0, "", 0
    for k, ch in enumerate(text):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(text[start:k].strip())
            start = k + 1
    out.append(text[start:].strip())
    return out


def _arg_value(arg: str, text: str) -> object:
    try:
        return parse_value(text)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"{arg!r}: {exc}") from None


def set_arg(text: str) -> Override:
    """argparse type of ``--set KEY=VALUE``."""
    key, value = _split_key(text)
    return Override(tuple(key.split(".")), _arg_value(text, value), f"{key}={value}")


def vary_arg(text: str) -> list[Override]:
    """argparse type of ``--vary KEY=V1,V2,...``: one override per value, in the order given."""
    key, values = _split_key(text, "KEY=V1,V2,... (e.g. apf.R=0.5,0.7,0.9)")
    parts = split_values(values)
    if any(not p for p in parts):
        raise argparse.ArgumentTypeError(f"{text!r}: an empty value between commas")
    if len(set(parts)) != len(parts):
        raise argparse.ArgumentTypeError(f"{text!r}: a value given twice")
    return [Override(tuple(key.split(".")), _arg_value(text, p), f"{key}={p}", "--vary") for p in parts]


def add_set_option(p: argparse.ArgumentParser) -> None:
    """``--set KEY=VALUE`` (repeatable) on a command's parser, into ``args.overrides``."""
    p.add_argument("--set", dest="overrides", type=set_arg, action="append", default=[], metavar="KEY=VALUE",
                   help="set a scenario field for this run, as the TOML spells it (apf.R=0.6, "
                        "controller.alpha=0.5, followers.2.xi=[-1,0], apf.gain=static); repeatable")


def apply(raw: dict, override: Override) -> str | None:
    """Set ``override`` in the decoded TOML ``raw`` (in place); what is wrong with its key, or None."""
    node: dict = raw  # (every step below leaves a table)
    path = override.path
    k = 0
    while k < len(path) - 1:
        name = path[k]
        child = node.get(name)
        if child is None:
            ident = path[k + 1]
            if ident.lstrip("-").isdigit():  # an entry of an array of tables the file has none of
                return (f"no entry of {name} has id {ident} (ids: none)" if name in _BY_ID
                        else f"{name} has 0 entries: no {name}.{ident}")
            child = node[name] = {}  # a table the file leaves out
        if isinstance(child, list) and (name in _BY_ID or any(isinstance(e, dict) for e in child)):  # [[tables]]
            k += 1
            ident = path[k]
            if name not in _BY_ID:  # (no ids: by place)
                if not ident.isdigit():
                    return f"name an entry of {name} by its place from 0 ({name}.0.<field>), not {ident!r}"
                if int(ident) >= len(child):
                    return f"{name} has {len(child)} entr{'y' if len(child) == 1 else 'ies'}: no {name}.{ident}"
                entries = [child[int(ident)]]
            elif not ident.lstrip("-").isdigit():
                return f"name an entry of {name} by its id ({name}.<id>.<field>), not {ident!r}"
            else:
                ids = [_entry_id(name, place, e) for place, e in enumerate(child)]
                entries = [e for e, i in zip(child, ids) if isinstance(e, dict) and i == int(ident)]
            if not entries:
                ids = [i for e, i in zip(child, ids) if isinstance(e, dict)]
                return f"no entry of {name} has id {ident} (ids: {', '.join(map(str, ids)) or 'none'})"
            if not isinstance(entries[0], dict):
                return f"{name}.{ident} is a value, not a table"
            if k == len(path) - 1:
                return f"{'.'.join(path)} names a whole entry: name one of its fields"
            child = entries[0]
        elif not isinstance(child, dict):
            return f"{'.'.join(path[:k + 1])} is a value, not a table"
        node = child
        k += 1
    node[path[-1]] = override.value
    return None


def _entry_id(name: str, place: int, entry: object) -> object:
    """The id an entry of ``name`` goes by: its ``id``, or for an obstacle without one the
    schema's default, 100 + its place (``obstacles.100`` is the first obstacle of a file that
    numbers none)."""
    from deploy.scenario import default_obstacle_id

    if not isinstance(entry, dict):
        return None
    if name == "obstacles" and "id" not in entry:
        return default_obstacle_id(place)
    return entry.get("id")


def describe(overrides) -> str:
    """``--set a=1 --set b=2`` (``--vary b=2`` for a sweep's value), as a source's suffix in messages."""
    return " ".join(f"{o.option} {o.text}" for o in overrides)


def to_toml(raw: dict) -> str:
    """TOML text of a decoded scenario (tables, arrays of tables, strings, numbers, booleans,
    arrays): what `formation run --set` and `formation hosts --set` hand their processes as the
    scenario file. ``tomllib.loads(to_toml(raw)) == raw`` (floats are written by repr, which
    reads back to the same float)."""
    lines: list[str] = []
    _table(lines, raw, ())
    return "\n".join(lines).lstrip("\n") + "\n"


def _is_table_array(value: object) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(e, dict) for e in value)


def _table(lines: list[str], table: dict, where: tuple[str, ...]) -> None:
    nested = []
    for key, value in table.items():
        if isinstance(value, dict) or _is_table_array(value):
            nested.append((key, value))
        else:
            lines.append(f"{_bare_or_quoted(key)} = {_value(value)}")
    for key, value in nested:
        path = (*where, key)
        name = ".".join(_bare_or_quoted(p) for p in path)
        if isinstance(value, dict):
            lines += ["", f"[{name}]"]
            _table(lines, value, path)
        else:
            for entry in value:
                lines += ["", f"[[{name}]]"]
                _table(lines, entry, path)


def _bare_or_quoted(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _string(key)


def _string(text: str) -> str:
    import json

    return json.dumps(text)  # (a JSON string is a TOML basic string: the same escapes)


def _value(value: object) -> str:
    import math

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
        return _string(value)
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_bare_or_quoted(k)} = {_value(v)}" for k, v in value.items()) + "}"
    return _string(str(value))  # (a TOML date or time: the scenario schema has none)
