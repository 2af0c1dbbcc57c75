"""The docs against the code, so that neither can change without the other.

Three kinds of claim are checked, in README.md and docs/*.md:

- **Option tables.** Each row of the option tables of docs/environment.md, docs/variants.md and
  docs/agents.md names a field of ``EnvConfig`` / ``TrainConfig`` / ``BackboneConfig`` and its
  default; the default is parsed as a Python value and compared with the field's. A table
  introduced as "every field of" must list every field (read with ``dataclasses.fields``, so a
  new field fails here until the table has its row).
- **CLI flags.** Every ``--flag`` the docs write after ``coopvln SUBCOMMAND`` must be a flag of that
  subcommand in ``agents.cli.build_parser()`` (walked, so it does not matter which module adds a
  flag); a flag written alone must be a flag of some subcommand; a value written after a flag with
  ``choices`` must be one of them.
- **Quoted timings.** The time of ``coopvln train --quick`` and of ``coopvln reproduce --quick`` is
  quoted in one place; every other mention refers to it, so two quotes cannot disagree. The links
  between the docs (by which they refer to it) must resolve, anchors included.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC_FILES = [
    ROOT / "README.md",
    *sorted((ROOT / "docs").glob("*.md")),
    *sorted((ROOT / "docs" / "history").glob("*.md")),
    *sorted((ROOT / "docs" / "reports").glob("*/README.md")),
]


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


# --------------------------------------------------------------------------- markdown reading
@dataclasses.dataclass
class Table:
    doc: Path
    line: int  # 1-based line of the header row
    header: list[str]
    rows: list[tuple[int, list[str]]]  # (line, cells)
    intro: str  # the paragraph just above the table


def _cells(line: str) -> list[str]:
    # GitHub splits a row at every unescaped "|", inside code spans too: so does this.
    body = line.strip()
    body = body[1:] if body.startswith("|") else body
    body = body[:-1] if body.endswith("|") and not body.endswith("\\|") else body
    return [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", body)]


def _prose_lines(doc: Path) -> list[tuple[int, str]]:
    """(line number, text) of every line outside fenced code blocks."""
    out, fenced = [], False
    for n, line in enumerate(doc.read_text(encoding="utf-8").splitlines(), start=1):
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if not fenced:
            out.append((n, line))
    return out


def read_tables(doc: Path) -> list[Table]:
    lines = _prose_lines(doc)
    tables: list[Table] = []
    i = 0
    while i < len(lines):
        n, line = lines[i]
        is_rule = i + 1 < len(lines) and re.fullmatch(
            r"\s*\|?\s*:?-+:?\s*(\|\s*:?-+:?\s*)*\|?\s*", lines[i + 1][1]
        )
        if line.lstrip().startswith("|") and is_rule:
            intro: list[str] = []
            k = i - 1
            while k >= 0 and not lines[k][1].strip():
                k -= 1
            while k >= 0 and lines[k][1].strip() and not lines[k][1].lstrip().startswith("|"):
                intro.insert(0, lines[k][1].strip())
                k -= 1
            table = Table(doc, n, _cells(line), [], " ".join(intro))
            i += 2
            while i < len(lines) and lines[i][1].lstrip().startswith("|"):
                table.rows.append((lines[i][0], _cells(lines[i][1])))
                i += 1
            tables.append(table)
        else:
            i += 1
    return tables


def _code_spans(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


# --------------------------------------------------------------------------- option tables
def _config_class(name: str) -> type:
    if name == "EnvConfig":
        from coopvln_env.core.config import EnvConfig

        return EnvConfig
    if name == "TrainConfig":
        from agents.training import TrainConfig

        return TrainConfig
    if name == "BackboneConfig":
        from agents.models.config import BackboneConfig

        return BackboneConfig
    raise KeyError(name)


@dataclasses.dataclass(frozen=True)
class OptionTable:
    """One option table: where it is, the dataclasses its rows name, how it gives defaults."""

    doc: str
    header: str  # its first header cell, as written
    configs: tuple[str, ...]  # every row must hold for each of these dataclasses
    complete: bool  # introduced as "every field of ...": no field may be missing
    default_column: str | None = "default"  # None: the row whose value says "(default" gives it
    flag_commands: tuple[tuple[str, ...], ...] = ()  # the first cell's `--flag` must exist on each

    @property
    def id(self) -> str:
        return f"{self.doc}:{self.header}"


OPTION_TABLES = (
    OptionTable("docs/environment.md", "option", ("EnvConfig",), complete=True),
    OptionTable(
        "docs/variants.md",
        "option (env `EnvConfig` / `TrainConfig`)",
        ("EnvConfig", "TrainConfig"),
        complete=False,
        default_column=None,
    ),
    OptionTable(
        "docs/variants.md",
        "`TrainConfig` field / `coopvln train` flag",
        ("TrainConfig",),
        complete=False,
        flag_commands=(("train",), ("benchmark",)),  # "The same flags work on `coopvln benchmark`"
    ),
    OptionTable("docs/agents.md", "`TrainConfig` field", ("TrainConfig",), complete=True),
    OptionTable("docs/agents.md", "`BackboneConfig` field", ("BackboneConfig",), complete=True),
)


def _find_table(spec: OptionTable) -> Table:
    found = [t for t in read_tables(ROOT / spec.doc) if t.header and t.header[0] == spec.header]
    assert len(found) == 1, (
        f"{spec.doc}: expected one option table whose first header cell is {spec.header!r}, found "
        f"{len(found)} (tests/test_docs.py::OPTION_TABLES names the tables this test reads)"
    )
    return found[0]


def _field_default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    raise AssertionError(f"field {field.name} has no default")


def _field(cls: type, dotted: str) -> dataclasses.Field | None:
    """The field a row names; ``model.message_head`` is the ``message_head`` of ``TrainConfig.model``."""
    head, _, rest = dotted.partition(".")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if head not in fields:
        return None
    if not rest:
        return fields[head]
    inner = _field_default(fields[head])
    return _field(type(inner), rest) if dataclasses.is_dataclass(inner) else None


def _default_of(cls: type, dotted: str) -> Any:
    head, _, rest = dotted.partition(".")
    value = _field_default({f.name: f for f in dataclasses.fields(cls)}[head])
    for part in rest.split(".") if rest else ():
        value = getattr(value, part)
    return value


def _default_text(cell: str) -> str:
    """The default as written: a leading code span, else the text before a comment in parentheses."""
    cell = cell.strip()
    if cell.startswith("`"):
        return _code_spans(cell)[0]
    return re.split(r"\s*[(,;]", cell, maxsplit=1)[0].strip()


def parse_value(text: str) -> Any:
    """A default as written in a doc, as a Python value: ``None``, ``3``, ``"float32"``, ``RewardConfig()``."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        pass
    node = ast.parse(text, mode="eval").body
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and not node.args:
        from coopvln_env.core.config import RewardConfig

        known = {"RewardConfig": RewardConfig, "BackboneConfig": _config_class("BackboneConfig")}
        if node.func.id in known:
            return known[node.func.id](**{k.arg: ast.literal_eval(k.value) for k in node.keywords})
    raise ValueError(f"not a Python literal or a config constructor: {text!r}")


def _same(a: Any, b: Any) -> bool:
    # True == 1 and 0 == 0.0 in Python; a doc that writes 1 for True (or 0 for 0.0) is still wrong.
    return type(a) is type(b) and a == b


def _rows(spec: OptionTable, table: Table) -> Iterator[tuple[int, str, str]]:
    """(line, field name, default as written) of each row that states a default."""
    if spec.default_column is not None:
        assert spec.default_column in table.header, (
            f"{spec.doc}:{table.line}: the option table {spec.header!r} has no {spec.default_column!r} column"
        )
        col = table.header.index(spec.default_column)
        for line, cells in table.rows:
            assert len(cells) == len(table.header), (
                f"{spec.doc}:{line}: {len(cells)} cells for {len(table.header)} columns "
                "(an unescaped '|', e.g. inside a code span, splits a cell on GitHub: write \\|)"
            )
            spans = _code_spans(cells[0])
            assert spans, f"{spec.doc}:{line}: the first cell names no field in a code span: {cells[0]!r}"
            yield line, spans[0], _default_text(cells[col])
        return
    name = None
    for line, cells in table.rows:
        assert len(cells) == len(table.header), (
            f"{spec.doc}:{line}: {len(cells)} cells for {len(table.header)}"
        )
        if cells[0]:
            name = _code_spans(cells[0])[0]
        if "(default" in cells[1]:
            yield line, name, _default_text(cells[1])


@pytest.mark.parametrize("spec", OPTION_TABLES, ids=lambda s: s.id)
def test_option_table_rows_match_the_dataclass_fields(spec: OptionTable) -> None:
    table = _find_table(spec)
    problems = []
    for config_name in spec.configs:
        cls = _config_class(config_name)
        for line, name, written in _rows(spec, table):
            where = f"{spec.doc}:{line}: row `{name}`"
            if _field(cls, name) is None:
                problems.append(f"{where}: {config_name} has no field {name!r}")
                continue
            try:
                doc_value = parse_value(written)
            except (ValueError, SyntaxError) as exc:
                problems.append(f"{where}: cannot read the default {written!r} ({exc})")
                continue
            code_value = _default_of(cls, name)
            if not _same(doc_value, code_value):
                problems.append(
                    f"{where}: doc default {written!r} (= {doc_value!r}) but {config_name}.{name} "
                    f"defaults to {code_value!r}"
                )
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("spec", [s for s in OPTION_TABLES if s.complete], ids=lambda s: s.id)
def test_tables_of_every_field_list_every_field(spec: OptionTable) -> None:
    table = _find_table(spec)
    (config_name,) = spec.configs
    assert re.search(rf"every field of `[\w.]*{config_name}`", table.intro, re.IGNORECASE), (
        f"{spec.doc}:{table.line}: the table is checked as complete, but its introduction does not say "
        f"'Every field of `{config_name}`': {table.intro!r}"
    )
    listed = [name for _, name, _ in _rows(spec, table)]
    fields = [f.name for f in dataclasses.fields(_config_class(config_name))]
    missing = [f for f in fields if f not in listed]
    repeated = sorted({n for n in listed if listed.count(n) > 1})
    assert not missing and not repeated, (
        f"{spec.doc}:{table.line}: the table of every field of {config_name} lacks rows for {missing} "
        f"(add a row with its default) and repeats {repeated}"
    )


_QUICK_NOTE = re.compile(r"`?(?:--)?quick`?: (`[^`]+`|[^\s),;]+)")


def test_quick_notes_match_train_config_quick() -> None:
    """A note "quick: 150" in a TrainConfig row is the value in ``TrainConfig.quick()`` (``train --quick``)."""
    train_config = _config_class("TrainConfig")
    if not hasattr(train_config, "quick"):
        pytest.skip("TrainConfig.quick() is gone: the tables' 'quick:' notes need another source")
    quick, default = train_config.quick(), train_config()
    problems = []
    for spec in OPTION_TABLES:
        if "TrainConfig" not in spec.configs or spec.default_column is None:
            continue
        table = _find_table(spec)
        for line, cells in table.rows:
            name = _code_spans(cells[0])[0]
            value = quick
            for part in name.split("."):
                value = getattr(value, part)
            note = _QUICK_NOTE.search(" ".join(cells[1:]))
            if note is None:
                if spec.complete and not _same(value, _default_of(type(default), name)):
                    problems.append(
                        f"{spec.doc}:{line}: `{name}` is {value!r} in TrainConfig.quick(): no 'quick:' note"
                    )
                continue
            if dataclasses.is_dataclass(value):
                continue  # described in words ("quick: hidden 128")
            written = note.group(1).strip("`")
            try:
                ok = _same(parse_value(written), value)
            except (ValueError, SyntaxError):
                ok = False
            if not ok:
                problems.append(
                    f"{spec.doc}:{line}: `{name}`: doc says quick {written!r}, TrainConfig.quick() has {value!r}"
                )
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("spec", [s for s in OPTION_TABLES if s.flag_commands], ids=lambda s: s.id)
def test_option_table_flags_exist_on_their_commands(spec: OptionTable) -> None:
    options = {path: _options(p) for path, p in command_parsers().items()}
    problems = []
    for line, cells in _find_table(spec).rows:
        flags = [span.split()[0] for span in _code_spans(cells[0]) if span.startswith("--")]
        if not flags:
            problems.append(f"{spec.doc}:{line}: the row names no flag: {cells[0]!r}")
        for flag in flags:
            for path in spec.flag_commands:
                if flag not in options[path]:
                    problems.append(f"{spec.doc}:{line}: `coopvln {' '.join(path)}` has no flag {flag}")
    assert not problems, "\n".join(problems)


def test_every_table_with_a_default_column_is_checked() -> None:
    checked = {(s.doc, s.header) for s in OPTION_TABLES}
    unchecked = [
        f"{_rel(t.doc)}:{t.line}: {t.header[0]!r}"
        for doc in DOC_FILES
        for t in read_tables(doc)
        if "default" in (h.lower() for h in t.header) and (_rel(t.doc), t.header[0]) not in checked
    ]
    assert not unchecked, f"option tables not in tests/test_docs.py::OPTION_TABLES: {unchecked}"


def test_parse_value_reads_defaults_as_python_values() -> None:
    from coopvln_env.core.config import RewardConfig

    assert parse_value("None") is None and parse_value("3") == 3 and parse_value('"float32"') == "float32"
    assert parse_value("True") is True and parse_value("1e-3") == 0.001
    assert parse_value("RewardConfig()") == RewardConfig()
    assert not _same(parse_value("1"), True) and not _same(parse_value("0"), 0.0)
    with pytest.raises(ValueError):
        parse_value("float32")  # a string default is written quoted


# --------------------------------------------------------------------------- CLI flags
# Flags the docs name for programs other than `coopvln` (the example scripts, pip, ray), each with
# where it lives; a flag of an example script must be in that script's source.
OTHER_PROGRAM_FLAGS = {
    "--smoke": "examples/*.py",
    "--address": "examples/rllib_ppo.py",
    "--num-env-runners": "examples/rllib_ppo.py",
    "--no-deps": "pip",
    "--head": "ray start",
}

# Flags the docs may name before the code has them: (subcommand, flag) -> why. Only flags the
# lead is adding in the same change belong here; each entry must go once its flag lands (a test
# below fails while a landed flag is still listed).
PENDING_FLAGS: dict[tuple[tuple[str, ...], str], str] = {}


@dataclasses.dataclass(frozen=True)
class FlagMention:
    doc: str
    line: int
    commands: tuple[tuple[str, ...], ...] | None  # None: written without a command
    flag: str
    value: str | None


def command_parsers() -> dict[tuple[str, ...], argparse.ArgumentParser]:
    """Every (sub)command of ``coopvln`` by its path, e.g. ``("data", "stats")``, from the parser itself.

    argparse has no public way to list subparsers; ``_actions`` / ``_SubParsersAction`` are the
    stable internals every completion tool walks.
    """
    from agents.cli import build_parser

    out: dict[tuple[str, ...], argparse.ArgumentParser] = {}

    def walk(parser: argparse.ArgumentParser, path: tuple[str, ...]) -> None:
        out[path] = parser
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, (*path, name))

    walk(build_parser(), ())
    return out


def _options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {opt: a for a in parser._actions for opt in a.option_strings}


_FLAG = re.compile(r"--[a-z0-9][a-z0-9-]*")


def _clean(token: str) -> str:
    return token.strip("[](){}`'\"").rstrip(",.;:").rstrip("])")


def _snippets(doc: Path) -> Iterator[tuple[int, str]]:
    """(line, text) of each shell line of a fenced block and each inline code span of the prose."""
    text = doc.read_text(encoding="utf-8").splitlines()
    fence, start, para = None, 0, []
    for n, line in enumerate([*text, ""], start=1):
        stripped = line.strip()
        if stripped.startswith("```"):
            fence = None if fence is not None else stripped[3:].strip()
            continue
        if fence is not None:
            if fence in ("", "bash", "sh", "shell", "console"):
                yield n, re.split(r"(?:^|\s)#", line, maxsplit=1)[0]
            continue
        if stripped:
            start = start if para else n
            para.append(line)
            continue
        joined = "\n".join(para)
        for m in re.finditer(r"`([^`]+)`", joined):
            yield start + joined[: m.start()].count("\n"), m.group(1).replace("\n", " ")
        para = []


def _join_continuations(doc: Path) -> Iterator[tuple[int, str]]:
    pending: tuple[int, str] | None = None
    for n, text in _snippets(doc):
        if pending is not None:
            n, text = pending[0], pending[1] + " " + text
            pending = None
        if text.rstrip().endswith("\\"):
            pending = (n, text.rstrip()[:-1])
            continue
        yield n, text


def flag_mentions(
    parsers: dict[tuple[str, ...], argparse.ArgumentParser], docs: list[Path] | None = None
) -> list[FlagMention]:
    """Every ``--flag`` the docs write in a shell line or a code span, with its command and value."""
    mentions = []
    for doc in DOC_FILES if docs is None else docs:
        for line, text in _join_continuations(doc):
            for segment in re.split(r"&&|;", text):
                tokens = segment.split()
                if "coopvln" in tokens:
                    rest = tokens[tokens.index("coopvln") + 1 :]
                    paths: list[tuple[str, ...]] = [()]
                    while rest:
                        alternatives = re.split(r"[|/]", _clean(rest[0]))
                        deeper = [(*p, a) for p in paths for a in alternatives if (*p, a) in parsers]
                        if len(deeper) != len(paths) * len(alternatives):
                            break
                        paths, rest = deeper, rest[1:]
                    commands: tuple[tuple[str, ...], ...] | None = tuple(paths)
                elif tokens and _clean(tokens[0]).startswith("--"):
                    rest, commands = tokens, None
                else:
                    continue  # another program (python, pip, ray), or no flag
                for j, token in enumerate(rest):
                    if token == "|" and j + 1 < len(rest) and not rest[j + 1].startswith(("-", "[")):
                        break  # piped into another program
                    for part in _clean(token).split("/"):
                        flag, eq, value = part.partition("=")
                        if not _FLAG.fullmatch(flag):
                            continue
                        if not eq:
                            after = _clean(rest[j + 1]) if j + 1 < len(rest) else ""
                            value = after if after and not after.startswith("-") and after != "..." else ""
                        mentions.append(FlagMention(_rel(doc), line, commands, flag, value or None))
    return mentions


def _choice_problems(m: FlagMention, actions: list[argparse.Action]) -> list[str]:
    with_choices = [a for a in actions if a.choices is not None]
    if not with_choices or m.value is None:
        return []
    # "leader|split" names two values; "FILE", "N" are placeholders, not values.
    written = [v for v in re.split(r"[|,]", m.value) if v and any(ch.islower() for ch in v)]
    allowed = {str(c) for a in with_choices for c in a.choices}
    return [
        f"{m.doc}:{m.line}: `{m.flag} {v}`: {v!r} is not one of its choices {sorted(allowed)}"
        for v in written
        if v not in allowed
    ]


def test_cli_flags_in_the_docs_exist() -> None:
    parsers = command_parsers()
    options = {path: _options(p) for path, p in parsers.items()}
    mentions = flag_mentions(parsers)
    assert len(mentions) > 100, "the doc reader found almost no flags: has the docs' format changed?"
    problems = []
    for m in mentions:
        if m.commands is None:
            actions = [o[m.flag] for o in options.values() if m.flag in o]
            if not actions and m.flag not in OTHER_PROGRAM_FLAGS:
                problems.append(f"{m.doc}:{m.line}: `{m.flag}` is a flag of no coopvln subcommand")
            problems += _choice_problems(m, actions)
            continue
        for path in m.commands:
            if m.flag in options[path]:
                problems += _choice_problems(m, [options[path][m.flag]])
            elif (path, m.flag) not in PENDING_FLAGS:
                command = " ".join(("coopvln", *path))
                problems.append(f"{m.doc}:{m.line}: `{command}` has no flag {m.flag}")
    assert not problems, "\n".join(sorted(set(problems)))


def test_flags_of_other_programs_are_theirs() -> None:
    for flag, where in OTHER_PROGRAM_FLAGS.items():
        if where.startswith("examples/"):
            sources = sorted(ROOT.glob(where))
            assert sources and all(flag in p.read_text(encoding="utf-8") for p in sources), (
                f"{flag} is documented as a flag of {where}, which does not take it"
            )


def test_pending_flags_are_still_pending() -> None:
    options = {path: _options(p) for path, p in command_parsers().items()}
    landed = [f"coopvln {' '.join(p)} {f}" for p, f in PENDING_FLAGS if f in options.get(p, {})]
    assert not landed, f"{landed} now exist: remove them from tests/test_docs.py::PENDING_FLAGS"


def test_the_flag_reader_reads_commands_alternatives_and_values(tmp_path: Path) -> None:
    doc = tmp_path / "doc.md"
    doc.write_text(
        "Run `coopvln train|benchmark --instruction-access leader|split` or\n"
        "`--threads N` alone; `pip install x --no-deps` is not ours.\n\n"
        "```bash\ncoopvln bench env --json \\\n    --device cuda   # a comment --not-a-flag\n```\n",
        encoding="utf-8",
    )
    parsers = command_parsers()
    got = [(m.line, m.commands, m.flag, m.value) for m in flag_mentions(parsers, [doc])]
    assert got == [
        (1, (("train",), ("benchmark",)), "--instruction-access", "leader|split"),
        (2, None, "--threads", "N"),
        (5, (("bench", "env"),), "--json", None),
        (5, (("bench", "env"),), "--device", "cuda"),
    ]
    fake = FlagMention("x", 1, (("eval",),), "--message-control", "shuffled|bogus")
    problems = _choice_problems(fake, [_options(parsers[("eval",)])["--message-control"]])
    assert problems == [
        "x:1: `--message-control bogus`: 'bogus' is not one of its choices ['noise', 'shuffled']"
    ]


# --------------------------------------------------------------------------- quoted timings
_TIME = re.compile(
    r"(?P<min>\d+)\s*min(?:utes?)?(?:\s+(?P<minsec>\d+)\s*s\b)?"
    r"|(?P<word>one|two|three|four|five|ten)[- ]minutes?\b"
    r"|(?P<mm>\d+):(?P<ss>\d{2})\b"
    r"|(?P<lo>\d+(?:\.\d+)?)(?:\s*[-–]\s*(?P<hi>\d+(?:\.\d+)?))?\s*(?:s|sec|seconds)\b"
)
_WORDS = {"one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "ten": 10}


def _seconds(m: re.Match) -> tuple[float, ...]:
    if m["min"]:
        return (int(m["min"]) * 60 + int(m["minsec"] or 0),)
    if m["word"]:
        return (_WORDS[m["word"].lower()] * 60,)
    if m["mm"]:
        return (int(m["mm"]) * 60 + int(m["ss"]),)
    return (float(m["lo"]),) if m["hi"] is None else (float(m["lo"]), float(m["hi"]))


def _clauses(doc: Path) -> Iterator[tuple[int, str]]:
    """(line, text) of each table row, each line of a code block and each clause of the prose.

    A clause ends at '.', '?', '!' or ';', so that "X takes 2 minutes; Y took 422 s" gives X one time.
    """
    para: list[tuple[int, str]] = []
    prose = dict(_prose_lines(doc))
    for n, line in enumerate([*doc.read_text(encoding="utf-8").splitlines(), ""], start=1):
        if n not in prose or line.lstrip().startswith("|"):
            yield n, line  # a code block's line or a table row
        elif line.strip():
            para.append((n, line.strip()))
            continue
        if para:
            text = " ".join(t for _, t in para)
            for clause in re.split(r"(?<=[.!?;])\s+(?=[A-Z`(*\[])|;\s+", text):
                yield para[0][0], clause
        para = []


def quoted_times(
    command: str, docs: list[Path] | None = None
) -> list[tuple[str, int, tuple[float, ...], str]]:
    """(doc, line, seconds, text) of each time quoted beside ``command`` itself.

    A mention with further flags (`train --quick --threads 2`) times another configuration, so a
    time counts only beside the command with no flag after it.
    """
    bare = re.compile(rf"(?<![\w-]){re.escape(command)}(?![\w-]| +--)")
    out = []
    for doc in DOC_FILES if docs is None else docs:
        for line, clause in _clauses(doc):
            if bare.search(clause):
                out += [(_rel(doc), line, _seconds(m), m.group(0)) for m in _TIME.finditer(clause)]
    return out


@pytest.mark.parametrize("command", ["train --quick", "reproduce --quick"])
def test_a_measured_time_is_quoted_in_one_place(command: str) -> None:
    quotes = quoted_times(command)
    places = sorted({(doc, line) for doc, line, _, _ in quotes})
    assert len(places) <= 1, (
        f"the time of `coopvln {command}` is quoted in {len(places)} places, "
        f"{len({q[2] for q in quotes})} different: "
        + "; ".join(f"{doc}:{line}: {text!r}" for doc, line, _, text in quotes)
        + " (quote it in one place and refer to that place from the others)"
    )


def test_the_time_reader_finds_the_units_docs_write() -> None:
    found = [_seconds(m) for m in _TIME.finditer("31 s, 73-91 s, 4 min 43 s, 2:26, the two-minute run")]
    assert found == [(31.0,), (73.0, 91.0), (283,), (146,), (120,)]


def test_the_time_reader_counts_only_the_bare_command(tmp_path: Path) -> None:
    doc = tmp_path / "doc.md"
    doc.write_text(
        "`coopvln train --quick` takes 31 s; the full run took 422 s.\n"
        "`coopvln train --quick --threads 2` took 89 s.\n",
        encoding="utf-8",
    )
    assert [(line, seconds) for _, line, seconds, _ in quoted_times("train --quick", [doc])] == [(1, (31.0,))]


# --------------------------------------------------------------------------- links
def _anchors(doc: Path) -> set[str]:
    """GitHub's anchors of a page's headings: lower case, punctuation dropped, spaces to hyphens."""
    headings = [line.lstrip("#").strip() for _, line in _prose_lines(doc) if line.startswith("#")]
    return {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in headings}


def test_links_between_the_docs_resolve() -> None:
    """A figure is quoted once and referred to by link: a link that stops resolving loses it."""
    broken = []
    for doc in DOC_FILES:
        for m in re.finditer(r"\]\(([^)\s]+)\)", doc.read_text(encoding="utf-8")):
            target = m.group(1)
            if re.match(r"[a-z]+:", target):
                continue  # a URL
            path, _, anchor = target.partition("#")
            page = doc.parent / path if path else doc
            if not page.exists() or (anchor and page.suffix == ".md" and anchor not in _anchors(page)):
                broken.append(f"{_rel(doc)}: ({target})")
    assert not broken, f"links that lead nowhere: {broken}"


# --------------------------------------------------------------------------- published numbers
REPORTS = ROOT / "docs" / "reports"
BACKED_DOCS = ("docs/variants.md", "docs/data.md")
"""Docs whose tables may hold only numbers that a committed result file holds (issue 21)."""
_DECIMAL = re.compile(r"(?<![\w.])[-+−]?(\d+\.\d+)")
_REPORT_LINK = re.compile(r"\]\((?:\.\./)*(?:docs/)?reports/([\w.-]+)/")


def report_numbers(name: str) -> set[str]:
    """Every decimal number that the committed report ``docs/reports/<name>/`` prints (report.md,
    summary.md, its .txt files): a doc copies a figure from the report one command made
    (results.csv holds the same figures unrounded, so a rounded match there would prove little)."""
    found: set[str] = set()
    for path in (REPORTS / name).glob("*"):
        if path.suffix in (".md", ".txt") and path.name != "README.md":
            found |= set(_DECIMAL.findall(path.read_text(encoding="utf-8")))
    return found


def result_tables(doc: Path) -> Iterator[tuple[str | None, list[tuple[int, str]]]]:
    """Each table of ``doc``: the report its section links last before it (None: no link since
    the last heading), and the (line, number) of every decimal number in its rows (none for an
    option table, whose header names a ``default`` column)."""
    source: str | None = None
    options = False
    rows: list[tuple[int, str]] = []
    in_table = False
    for n, line in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
        if line.lstrip().startswith("|"):
            if not in_table:
                options = "| default |" in line.replace("`", "")  # an option table, not results
            in_table = True
            if not options:
                rows += [(n, m.group(1)) for m in _DECIMAL.finditer(line)]
            continue
        if in_table:
            yield source, rows
            rows, in_table = [], False
        if line.startswith("#"):
            source = None
        links = _REPORT_LINK.findall(line)
        if links:
            source = links[-1]
    if in_table:
        yield source, rows


@pytest.mark.parametrize("doc", BACKED_DOCS)
def test_every_number_in_the_result_tables_is_in_the_committed_report_they_cite(doc: str) -> None:
    wrong = []
    for source, rows in result_tables(ROOT / doc):
        if not rows:
            continue
        if source is None:
            wrong.append(
                f"{doc}:{rows[0][0]}: a table of results that cites no docs/reports/<suite>/ above it"
            )
            continue
        printed = report_numbers(source)
        assert printed, f"{doc} cites docs/reports/{source}/, which holds no committed report"
        wrong += [f"{doc}:{n}: {x} (not in reports/{source}/)" for n, x in rows if x not in printed]
    assert not wrong, (
        "numbers in the docs' tables that the committed report they cite does not print (run the "
        f"suite's command and commit its report, or drop the number): {wrong}"
    )


def test_the_table_reader_finds_each_tables_report_and_numbers(tmp_path: Path) -> None:
    doc = tmp_path / "doc.md"
    doc.write_text(
        "From [the report](reports/split/report.md):\n\n| a | +0.044 [+0.036, +0.051] | 2.13× | B = 3 |\n\n"
        "prose 0.999 is not a table\n\n## Next\n\n| b | 0.5 |\n",
        encoding="utf-8",
    )
    tables = list(result_tables(doc))
    assert tables == [
        ("split", [(3, "0.044"), (3, "0.036"), (3, "0.051"), (3, "2.13")]),
        (None, [(9, "0.5")]),
    ]
