"""The protocol reference, docs/protocol.md, generated from the config classes themselves.

Every row comes from a dataclass field declared with planners.schema.option: its YAML path,
type, default, allowed range or choices (worded as the validation errors word them), unit (the
``[…]`` its doc names) and doc.  Nothing here describes a field by hand, so the reference
cannot drift from what lab.protocol.protocol accepts; a field without a doc is shown as
``(undocumented)``.

    python -m lab.protocol.protocol_doc          # writes docs/protocol.md
    python -m lab.protocol.protocol_doc --check  # exit 1 (one line) if docs/protocol.md is stale

Imports only the config modules (no pybullet, no CasADi).
"""
from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import re
import sys
import types
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from lab.protocol import steps
from lab.protocol.protocol import REQUIRED, SECTIONS, Protocol
from planners.atomic import write_atomic
from planners.constants import REPO
from planners.schema import _allowed
from planners.tasks import TASK_CONFIGS

OUTPUT = REPO / "docs" / "protocol.md"
COMMAND = "python -m lab.protocol.protocol_doc"
UNDOCUMENTED = "(undocumented)"
REQUIRED_VALUE = "required"          # the Default of a field that has none
NESTED = "(its fields below)"        # the Default of a nested mapping
_UNIT = re.compile(r"\[([^\[\]]+)\]")
_PLAIN = re.compile(r"[A-Za-z0-9_./-]+")


@dataclasses.dataclass(frozen=True)
class Row:
    """One field of the reference."""

    path: str               # as in YAML, e.g. task.block.mass
    type: str
    default: str
    allowed: str
    unit: str
    doc: str                # "" when the field has none


# -- reading the classes ---------------------------------------------------------------------

def class_doc(cls: type) -> str:
    """``cls``'s own docstring as one paragraph per blank-line block; "" when it has none
    (not its base's, nor the signature dataclasses puts there in its place)."""
    doc = cls.__dict__.get("__doc__") or ""
    if not doc or doc.startswith(f"{cls.__name__}("):
        return ""
    paragraphs = inspect.cleandoc(doc).replace("``", "`").split("\n\n")
    return "\n\n".join(" ".join(p.split()) for p in paragraphs)


def _strip_none(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        rest = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(rest) == 1:
            return rest[0]
    return tp


def nested(tp: Any) -> type | None:
    """The config dataclass a field of type ``tp`` holds (a nested mapping), or None."""
    tp = _strip_none(tp)
    return tp if dataclasses.is_dataclass(tp) and isinstance(tp, type) else None


def type_name(tp: Any) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join("null" if a is type(None) else type_name(a) for a in args)
    if dataclasses.is_dataclass(tp):
        return "mapping"
    if origin in (tuple, list):
        return f"list[{type_name(args[0]) if args else 'any'}]"
    if origin is dict:
        key, value = args if args else (str, Any)
        return f"mapping {type_name(key)} → {type_name(value)}"
    if tp is Any:
        return "any"
    return tp.__name__


def yaml_value(v: Any) -> str:
    """``v`` as it would be written in a protocol (YAML flow style)."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return v if _PLAIN.fullmatch(v) else json.dumps(v, ensure_ascii=False)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(yaml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{yaml_value(k)}: {yaml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no readable form for a default {type(v).__name__}")  # a new kind of default


def _default(f: dataclasses.Field) -> Any:
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


def _is_list(tp: Any) -> bool:
    return typing.get_origin(_strip_none(tp)) in (tuple, list)


def allowed(tp: Any, meta: typing.Mapping[str, Any]) -> str:
    bounds = _allowed({k: meta.get(k) for k in ("lo", "hi", "choices")})
    parts = [("each " if bounds and _is_list(tp) else "") + bounds] if bounds else []
    if meta.get("length") is not None:
        parts.append(f"{meta['length']} values")
    return "; ".join(parts)


def field_row(path: str, f: dataclasses.Field, tp: Any) -> Row:
    doc = " ".join(str(f.metadata.get("doc", "")).split())
    sub = nested(tp)
    if sub is not None:
        default = NESTED
        doc = doc or class_doc(sub)
    elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
        default = REQUIRED_VALUE
    else:
        default = yaml_value(_default(f))
    unit = "; ".join(dict.fromkeys(_UNIT.findall(doc))) if sub is None else ""
    return Row(path, type_name(tp), default, allowed(tp, f.metadata), unit, doc)


def config_rows(cls: type, prefix: str, names: typing.Collection[str] | None = None
                ) -> list[Row]:
    """Rows of the fields of ``cls`` (only ``names``, if given), each nested config followed
    by its own fields, in declaration order."""
    hints = typing.get_type_hints(cls)
    rows = []
    for f in dataclasses.fields(cls):
        if not f.init or (names is not None and f.name not in names):
            continue
        path = f"{prefix}.{f.name}"
        rows.append(field_row(path, f, hints[f.name]))
        sub = nested(hints[f.name])
        if sub is not None:
            rows.extend(config_rows(sub, path))
        elif (item := list_item(hints[f.name])) is not None:   # a list of mappings
            rows.extend(config_rows(item, f"{path}[i]"))
    return rows


def list_item(tp: Any) -> type | None:
    """The config dataclass each item of a list field holds (e.g. rig.buses), or None."""
    tp = _strip_none(tp)
    args = typing.get_args(tp)
    return nested(args[0]) if typing.get_origin(tp) in (tuple, list) and args else None


def _same_field(a: dataclasses.Field, b: dataclasses.Field, ta: Any, tb: Any) -> bool:
    return (a.default == b.default and a.default_factory is b.default_factory
            and dict(a.metadata) == dict(b.metadata) and ta == tb)


def shared_bases() -> dict[type, list[str]]:
    """Config dataclasses that two or more task types extend → those task types."""
    users: dict[type, list[str]] = {}
    for kind, cls in TASK_CONFIGS.items():
        for base in cls.__mro__[1:]:
            if dataclasses.is_dataclass(base):
                users.setdefault(base, []).append(kind)
                break
    return {base: kinds for base, kinds in users.items() if len(kinds) > 1}


def own_fields(cls: type, base: type) -> tuple[list[str], list[str]]:
    """(fields ``cls`` adds to ``base``, fields of ``base`` it redeclares differently)."""
    hints, base_hints = typing.get_type_hints(cls), typing.get_type_hints(base)
    base_fields = {f.name: f for f in dataclasses.fields(base)}
    added, changed = [], []
    for f in dataclasses.fields(cls):
        if f.name not in base_fields:
            added.append(f.name)
        elif not _same_field(f, base_fields[f.name], hints[f.name], base_hints[f.name]):
            changed.append(f.name)
    return added, changed


def section_class(section: str) -> type | None:
    """The config class of a mapping section (robot, solver, controller, …), else None."""
    return nested(typing.get_type_hints(Protocol)[section])


# -- the document ------------------------------------------------------------------------------

_HEADER = ("| Field | Type | Default | Allowed | Unit | Description |",
           "|---|---|---|---|---|---|")


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _code(text: str) -> str:
    return f"`{_cell(text)}`" if text else ""


def table(rows: list[Row]) -> list[str]:
    lines = list(_HEADER)
    for r in rows:
        default = r.default if r.default in (REQUIRED_VALUE, NESTED) else _code(r.default)
        lines.append("| " + " | ".join((_code(r.path), _cell(r.type), default,
                                       _cell(r.allowed), _cell(r.unit),
                                       _cell(r.doc or UNDOCUMENTED))) + " |")
    return lines + [""]


def _blocks() -> Iterator[tuple[str, str, list[Row]]]:
    """(heading level and title, intro text, rows) of every part of the reference."""
    hints = typing.get_type_hints(Protocol)
    own_robot = [k for k, c in TASK_CONFIGS.items() if getattr(c, "OWN_ROBOT", False)]
    for section in SECTIONS:
        title = f"## `{section}`"
        if section == "task":
            yield title, _task_intro(), []
            yield from _task_blocks()
        elif section == "steps":
            yield title, _steps_intro(), []
            yield from _step_blocks()
        elif (cls := section_class(section)) is not None:
            intro = []
            if section in REQUIRED:
                intro.append(f"Required: {REQUIRED[section]}.")
                if section == "robot" and own_robot:
                    intro[-1] = (f"Required ({REQUIRED[section]}) unless the task type brings its "
                                 "own robot model (" + ", ".join(own_robot) + ").")
            else:
                intro.append("Optional: every field has a default.")
            if class_doc(cls):
                intro.insert(0, class_doc(cls))
            yield title, "\n\n".join(intro), config_rows(cls, section)
        else:
            f = Protocol.__dataclass_fields__[section]
            yield title, "", [field_row(section, f, hints[section])]


def _task_intro() -> str:
    return (f"Required: {REQUIRED['task']}.  `task.type` selects the fields: "
            + ", ".join(f"`{k}`" for k in TASK_CONFIGS) + ".")


def _task_blocks() -> Iterator[tuple[str, str, list[Row]]]:
    bases = shared_bases()
    for base, kinds in bases.items():
        intro = (f"Shared by the task types {', '.join(f'`{k}`' for k in kinds)} "
                 f"({base.__name__}); a type's own section below lists the fields it adds and "
                 "any shared field it gives another default.")
        if class_doc(base):
            intro = class_doc(base) + "\n\n" + intro
        yield "### Shared fields: " + ", ".join(kinds), intro, config_rows(base, "task")
    for kind, cls in TASK_CONFIGS.items():
        base = next((b for b in bases if issubclass(cls, b)), None)
        intro = [class_doc(cls)] if class_doc(cls) else []
        if getattr(cls, "OWN_ROBOT", False):
            intro.append("Brings its own robot model: the protocol has no `robot` section.")
        if base is None:
            rows = config_rows(cls, "task")
        else:
            added, changed = own_fields(cls, base)
            intro.append("Also takes the shared fields above"
                         + ("; gives " + ", ".join(f"`task.{n}`" for n in changed)
                            + " its own default." if changed else "."))
            rows = config_rows(cls, "task", added) + config_rows(cls, "task", changed)
        yield f"### `type: {kind}`", "\n\n".join(intro), rows


def _steps_intro() -> str:
    return ("A list of steps, each a step's name or a one-key mapping `{name: {settings}}`; each "
            "step at most once, in the order " + " → ".join(steps.ORDER) + ".  Without a "
            "`steps` section: " + ", ".join(steps.DEFAULT_STEPS) + ".")


def _step_blocks() -> Iterator[tuple[str, str, list[Row]]]:
    for name, cls in steps.STEPS.items():
        rows = config_rows(cls, f"steps[].{name}")
        intro = [class_doc(cls)] if class_doc(cls) else []
        if not rows:
            intro.append("No settings.")
        yield f"### `{name}`", "\n\n".join(intro), rows


def blocks() -> list[tuple[str, str, list[Row]]]:
    return list(_blocks())


def rows() -> list[Row]:
    """Every row of the reference (a shared field once per table it appears in)."""
    return [r for _, _, rs in _blocks() for r in rs]


def render() -> str:
    lines = ["# Protocol reference", "",
             f"<!-- Generated by `{COMMAND}` from the config classes' option() field docs; "
             "edit those, then run it again. Do not edit this file. -->", "",
             "A protocol is a YAML file (see `protocols/`) with the sections below. Each field is "
             "named by its path in the file; *Allowed* is what validation accepts (bounds are "
             "inclusive), *Unit* the one its description names.", "",
             "Sections: " + " · ".join(f"[`{s}`](#{s})" for s in SECTIONS), ""]
    for title, intro, rs in _blocks():
        lines += [title, ""]
        if intro:
            lines += [intro, ""]
        if rs:
            lines += table(rs)
    return "\n".join(lines).rstrip("\n") + "\n"


# -- the command -------------------------------------------------------------------------------

def _shown(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(REPO))
    except ValueError:
        return str(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=COMMAND, description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true",
                    help="exit 1 if the file differs from what would be written")
    ap.add_argument("--output", type=Path, default=OUTPUT,
                    help=f"the reference file (default {_shown(OUTPUT)})")
    args = ap.parse_args(argv)
    text = render()
    if args.check:
        try:
            current = args.output.read_text(encoding="utf-8")
        except FileNotFoundError:
            current = None
        if current != text:
            state = "is missing" if current is None else "is out of date"
            print(f"{_shown(args.output)} {state}: run `{COMMAND}`", file=sys.stderr)
            return 1
        return 0
    write_atomic(args.output, text)
    print(f"wrote {_shown(args.output)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
