"""docs/protocol.md: generated from the config classes, complete, and checked for staleness."""
from __future__ import annotations

import dataclasses
import subprocess
import sys
import types
import typing

import pytest

from lab.protocol import protocol_doc as D
from lab.protocol import steps
from lab.protocol.protocol import SECTIONS, Protocol
from planners.config import SolverConfig
from planners.tasks import TASK_CONFIGS


def _config(tp):
    """The config dataclass a field of type ``tp`` holds, or None (the test's own walk)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        rest = [a for a in typing.get_args(tp) if a is not type(None)]
        tp = rest[0] if len(rest) == 1 else None
    return tp if isinstance(tp, type) and dataclasses.is_dataclass(tp) else None


def _fields(cls, prefix):
    """(YAML path, field, type) of every field of ``cls``, nested configs included."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        yield f"{prefix}.{f.name}", f, hints[f.name]
        sub = _config(hints[f.name])
        if sub is not None:
            yield from _fields(sub, f"{prefix}.{f.name}")
        args = typing.get_args(hints[f.name])     # a list of mappings: rig.buses[i].channel, ...
        if typing.get_origin(hints[f.name]) is tuple and args and _config(args[0]) is not None:
            yield from _fields(args[0], f"{prefix}.{f.name}[i]")


def _chunks(text, marker):
    """``text`` split at lines starting with ``marker``: heading line → its text."""
    out, head = {}, None
    for line in text.splitlines():
        if line.startswith(marker):
            head = line
            out[head] = []
        elif head is not None:
            out[head].append(line)
    return {h: "\n".join(lines) for h, lines in out.items()}


def _row(text, path):
    return next((line for line in text.splitlines() if line.startswith(f"| `{path}` |")), None)


def _assert_rows(text, where, fields):
    """Each field has its row in ``text``, with its default and its doc (a nested mapping
    without a doc may show its class's docstring instead)."""
    for path, f, tp in fields:
        line = _row(text, path)
        assert line is not None, f"{path} missing from {where}"
        doc = " ".join(f.metadata.get("doc", "").split()).replace("|", "\\|")
        if doc or _config(tp) is None:
            assert (doc or D.UNDOCUMENTED) in line, f"{path}: its doc is not in its row"
        else:
            assert "| mapping |" in line, f"{path}: not shown as a mapping"
        if _config(tp) is None and f.default is not dataclasses.MISSING:
            assert f"| `{D.yaml_value(f.default)}` |" in line, f"{path}: not its default"
        elif _config(tp) is None and f.default_factory is not dataclasses.MISSING:
            assert f"| `{D.yaml_value(f.default_factory())}` |" in line, f"{path}: not its default"


def test_docs_file_is_up_to_date(repo):
    path = repo / "docs" / "protocol.md"
    current = path.read_text(encoding="utf-8") if path.exists() else ""
    if current != D.render():
        pytest.fail("docs/protocol.md is out of date with the config classes: run "
                    "`python -m lab.protocol.protocol_doc` and commit the result", pytrace=False)


def test_render_is_deterministic_and_portable(repo):
    text = D.render()
    assert text == D.render()
    assert str(repo) not in text and " at 0x" not in text and "<function" not in text


def test_every_field_of_every_section_is_rendered():
    text = D.render()
    sections = _chunks(text, "## ")
    assert list(sections) == [f"## `{s}`" for s in SECTIONS]
    hints = typing.get_type_hints(Protocol)
    for s in SECTIONS:
        body = sections[f"## `{s}`"]
        if s == "task":
            parts = _chunks(body, "### ")
            for kind, cls in TASK_CONFIGS.items():
                own = parts[f"### `type: {kind}`"]
                shared = "\n".join(v for h, v in parts.items()
                                   if h.startswith("### Shared") and kind in h)
                for path, f, tp in _fields(cls, "task"):
                    # a field is in the type's own table, or in the shared table it takes
                    in_own = _row(own, path) is not None
                    _assert_rows(own if in_own else shared, f"task type {kind}",
                                 [(path, f, tp)])
        elif s == "steps":
            parts = _chunks(body, "### ")
            for name, cls in steps.STEPS.items():
                part = parts[f"### `{name}`"]
                fields = list(_fields(cls, f"steps[].{name}"))
                _assert_rows(part, f"step {name}", fields)
                assert fields or "No settings." in part
        elif _config(hints[s]) is not None:
            _assert_rows(body, s, list(_fields(_config(hints[s]), s)))
        else:                                   # a one-value section: name, seed, …
            _assert_rows(body, s, [(s, Protocol.__dataclass_fields__[s], hints[s])])


def test_field_count_matches_the_classes():
    """As many rows as fields: the shared arm-task fields once, plus what each type adds or
    redeclares, nothing invented."""
    hints = typing.get_type_hints(Protocol)
    expected = 0
    for s in SECTIONS:
        if s == "task":
            continue
        if s == "steps":
            expected += sum(len(list(_fields(c, "x"))) for c in steps.STEPS.values())
        elif _config(hints[s]) is not None:
            expected += len(list(_fields(_config(hints[s]), s)))
        else:
            expected += 1
    bases = {}
    for kind, cls in TASK_CONFIGS.items():
        base = next((b for b in cls.__mro__[1:] if dataclasses.is_dataclass(b)), None)
        bases.setdefault(base, []).append(cls)
    for base, classes in bases.items():
        if base is None or len(classes) < 2:
            expected += sum(len(list(_fields(c, "task"))) for c in classes)
            continue
        expected += len(list(_fields(base, "task")))
        base_fields = {f.name: f for f in dataclasses.fields(base)}
        for cls in classes:
            for path, f, _ in _fields(cls, "task"):
                top = path.split(".")[1]
                b = base_fields.get(top)
                if b is None or (f.default, dict(f.metadata)) != (b.default, dict(b.metadata)):
                    expected += 1
    assert len(D.rows()) == expected


def test_check_fails_when_a_doc_changes(tmp_path, monkeypatch, capsys):
    committed = D.render()
    copy = tmp_path / "protocol.md"
    copy.write_text(committed, encoding="utf-8")
    assert D.main(["--check", "--output", str(copy)]) == 0

    f = next(f for f in dataclasses.fields(SolverConfig) if f.name == "restarts")
    monkeypatch.setattr(f, "metadata", types.MappingProxyType({**f.metadata,
                                                                "doc": "a changed doc"}))
    changed = D.render()
    assert changed != committed and "a changed doc" in changed
    capsys.readouterr()
    assert D.main(["--check", "--output", str(copy)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "python -m lab.protocol.protocol_doc" in err
    assert copy.read_text(encoding="utf-8") == committed       # --check never writes

    assert D.main(["--output", str(copy)]) == 0                 # writing brings it up to date
    assert copy.read_text(encoding="utf-8") == changed
    assert D.main(["--check", "--output", str(copy)]) == 0
    assert D.main(["--check", "--output", str(tmp_path / "missing.md")]) == 1


def test_undocumented_field_is_marked(monkeypatch):
    f = next(f for f in dataclasses.fields(SolverConfig) if f.name == "restarts")
    monkeypatch.setattr(f, "metadata", types.MappingProxyType({**f.metadata, "doc": ""}))
    line = _row(D.render(), "solver.restarts")
    assert line.endswith(f"| {D.UNDOCUMENTED} |")


def test_import_pulls_in_no_physics_or_solver_library(repo):
    code = ("import sys, lab.protocol.protocol_doc; "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'pybullet', 'casadi'}))")
    out = subprocess.run([sys.executable, "-c", code], cwd=repo, capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "[]"
