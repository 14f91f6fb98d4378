"""YAML loading that keeps source positions, and pydantic errors mapped to them.

Like dagster's ``yaml_utils``: the document is composed into nodes, each value's line and
column is kept under its path, and a pydantic error ``loc`` is mapped back to the
nearest position, so that an error reads ``recipes/soic-8.yaml:14:7: autofocus.
coarse_step_mm: must be > 0 (got -0.5)``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from flexinspect.errors import InputError

Loc = tuple[str | int, ...]
M = TypeVar("M", bound=BaseModel)


@dataclass(frozen=True)
class Position:
    """1-based line and column in a YAML file."""

    line: int
    column: int


@dataclass
class YamlDocument:
    """Plain data of a YAML file plus the position of every key and item."""

    path: Path
    data: Any
    positions: dict[Loc, Position]

    def where(self, loc: Loc) -> str:
        """``file:line:col`` of the deepest known position on the way to ``loc``."""
        pos = self.position(loc)
        if pos is None:
            return str(self.path)
        return f"{self.path}:{pos.line}:{pos.column}"

    def position(self, loc: Loc) -> Position | None:
        """The position of ``loc``, or of its nearest ancestor that has one."""
        for n in range(len(loc), -1, -1):
            pos = self.positions.get(tuple(loc[:n]))
            if pos is not None:
                return pos
        return None


class _Loader(yaml.SafeLoader):
    pass


def _walk(node: yaml.Node, loc: Loc, positions: dict[Loc, Position]) -> None:
    positions[loc] = Position(node.start_mark.line + 1, node.start_mark.column + 1)
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else str(key_node)
            child = (*loc, key)
            _walk(value_node, child, positions)
            # Point at the key, where a person looks for it, not at its value.
            positions[child] = Position(
                key_node.start_mark.line + 1, key_node.start_mark.column + 1
            )
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _walk(item, (*loc, i), positions)


def load_yaml(path: str | Path, *, what: str = "file") -> YamlDocument:
    """Read a YAML file into data and positions.

    Raises :class:`InputError` naming the file (and the line and column when the YAML
    itself is broken) when the file is missing, unreadable or not YAML.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, expected a {what} (YAML)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc})") from None
    return parse_yaml(text, path, what=what)


def parse_yaml(text: str, path: str | Path, *, what: str = "file") -> YamlDocument:
    """Like :func:`load_yaml` over text already read; ``path`` names it in errors."""
    path = Path(path)
    try:
        node = yaml.compose(text, Loader=_Loader)
        data = yaml.load(text, Loader=_Loader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark else str(path)
        problem = exc.problem or exc.context or "invalid YAML"
        raise InputError(f"{where}: the {what} is not valid YAML ({problem})") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: the {what} is not valid YAML ({exc})") from None
    positions: dict[Loc, Position] = {}
    if node is not None:
        _walk(node, (), positions)
    return YamlDocument(path=path, data=data, positions=positions)


def format_loc(loc: Loc) -> str:
    """``autofocus.coarse_step_mm`` or ``frames[3].z_mm`` from a pydantic ``loc``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _clean_loc(loc: tuple[Any, ...]) -> Loc:
    # pydantic adds the tag of a union member or a function validator to ``loc``;
    # keep only the parts that are keys or indices of the document.
    return tuple(p for p in loc if isinstance(p, int) or not str(p).startswith("function-"))


def _message(err: dict[str, Any]) -> str:
    msg = str(err["msg"])
    msg = msg.removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        return "unknown key"
    if err["type"] == "missing":
        return "required key is missing"
    if "input" in err and err["type"] not in ("missing", "extra_forbidden"):
        shown = err["input"]
        if isinstance(shown, str | int | float | bool) or shown is None:
            return f"{msg} (got {shown!r})"
    return msg


def validation_messages(doc: YamlDocument, exc: ValidationError) -> Iterator[str]:
    """One ``file:line:col: field.path: message`` line per pydantic error."""
    for err in exc.errors():
        loc = _clean_loc(tuple(err["loc"]))
        field = format_loc(loc) or "(top level)"
        yield f"{doc.where(loc)}: {field}: {_message(dict(err))}"


class DocumentError(InputError):
    """A YAML document that does not validate; ``messages`` has one line per error."""

    def __init__(self, messages: list[str]) -> None:
        more = f" (and {len(messages) - 1} more)" if len(messages) > 1 else ""
        super().__init__(messages[0] + more)
        self.messages = messages


def validate(doc: YamlDocument, model: type[M]) -> M:
    """Validate a document against a pydantic model.

    Raises :class:`DocumentError` whose ``messages`` list every error with its place;
    the exception's text is the first of them (the CLI prints one line).
    """
    if not isinstance(doc.data, dict):
        kind = "empty" if doc.data is None else type(doc.data).__name__
        raise DocumentError([f"{doc.path}:1:1: expected a mapping at the top level (got {kind})"])
    try:
        return model.model_validate(doc.data)
    except ValidationError as exc:
        raise DocumentError(list(validation_messages(doc, exc))) from None


def load_model(path: str | Path, model: type[M], *, what: str = "file") -> tuple[M, YamlDocument]:
    """Read and validate a YAML file; see :func:`load_yaml` and :func:`validate`."""
    doc = load_yaml(path, what=what)
    return validate(doc, model), doc
