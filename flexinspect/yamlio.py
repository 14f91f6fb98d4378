"""YAML loading that keeps source positions, and pydantic errors mapped to them.

Like dagster's ``yaml_utils``: the document is composed into nodes, each value's line and
column is kept under its path, and a pydantic error ``loc`` is mapped back to the
nearest position, so that an error reads ``recipes/soic-8.yaml:14:7: autofocus.
coarse_step_mm: must be > 0 (got -0.5)``.

This is the one place where flexinspect reads YAML (recipes, scenes, stations, stacks,
the part library), so the rules that keep a document from hurting live here:

- the file is at most :data:`MAX_BYTES` (per kind of file, checked before it is read and
  by a bounded read), UTF-8 text without control characters;
- a document has at most :data:`MAX_NODES` nodes (keys, values and items), and aliases
  may reach at most :data:`MAX_ALIAS_NODES` nodes in all (a "billion laughs"
  document is refused at the alias that crosses the limit, while it is composed), the
  document may nest at most :data:`MAX_DEPTH` levels (aliases included), and no alias may
  refer to a node that contains it;
- a key given twice in a mapping is an error naming both lines;
- every number is finite: ``.nan``, ``.inf``, ``-.inf`` (any spelling YAML resolves to a
  non-finite float, ``1e999`` included) anywhere in the document, and a text such as
  ``nan`` or ``inf`` where the model expects a number (pydantic would read it as one).

Validation errors name the format, not pydantic's internals: an unknown key gets a
"did you mean" from the model's field names at that place, and a union (``candidates:
{on_off: all}`` or a list of light states) reports the errors of the member the input
looks like, or ``expected {on_off: all} or a list of light states`` when it looks like
none of them.
"""

from __future__ import annotations

import difflib
import math
import re
import stat
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml
from pydantic import BaseModel, ValidationError
from yaml.composer import Composer
from yaml.constructor import SafeConstructor
from yaml.resolver import Resolver

from flexinspect.errors import InputError

Loc = tuple[str | int, ...]
M = TypeVar("M", bound=BaseModel)

MiB = 1 << 20
#: The largest file of each kind (bytes); a kind not listed gets :data:`DEFAULT_MAX_BYTES`.
#: A stack file lists every frame, so it may be much larger than a recipe.
MAX_BYTES: dict[str, int] = {"stack file": 64 * MiB}
DEFAULT_MAX_BYTES = 1 * MiB
#: The most nodes (keys, values and items, those reached through aliases counted each time)
#: a document of each kind may have; a kind not listed gets :data:`DEFAULT_MAX_NODES`.
MAX_NODES: dict[str, int] = {"stack file": 4_000_000}
DEFAULT_MAX_NODES = 100_000
#: The most nodes a document may reach through aliases, counted with repetition.
MAX_ALIAS_NODES = 100_000
#: The deepest nesting of mappings and sequences, aliases expanded.
MAX_DEPTH = 100

_FLOAT_TAG = "tag:yaml.org,2002:float"
_MERGE_TAG = "tag:yaml.org,2002:merge"
# What YAML 1.1 accepts as text: tab, newline, carriage return, printable ASCII, NEL and
# the printable ranges of Unicode (the BOM, U+FEFF, included).
_NOT_TEXT = re.compile("[^\t\n\r\x20-\x7e\x85\xa0-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


@dataclass(frozen=True)
class Limits:
    """The limits a YAML document must stay within (see the module docstring)."""

    max_bytes: int = DEFAULT_MAX_BYTES
    max_nodes: int = DEFAULT_MAX_NODES
    max_alias_nodes: int = MAX_ALIAS_NODES
    max_depth: int = MAX_DEPTH

    @classmethod
    def for_kind(cls, what: str) -> Limits:
        """The limits of a kind of file (``"recipe"``, ``"stack file"``, ...)."""
        return cls(
            max_bytes=MAX_BYTES.get(what, DEFAULT_MAX_BYTES),
            max_nodes=MAX_NODES.get(what, DEFAULT_MAX_NODES),
        )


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
    #: Where each value itself starts (``positions`` has its key, for a mapping's value).
    values: dict[Loc, Position] = field(default_factory=dict)

    def where(self, loc: Loc) -> str:
        """``file:line:col`` of the deepest known position on the way to ``loc``."""
        pos = self.position(loc)
        if pos is None:
            return str(self.path)
        return f"{self.path}:{pos.line}:{pos.column}"

    def where_value(self, loc: Loc) -> str:
        """``file:line:col`` of the value at ``loc`` (else as :meth:`where`)."""
        pos = self.values.get(tuple(loc))
        return f"{self.path}:{pos.line}:{pos.column}" if pos else self.where(loc)

    def position(self, loc: Loc) -> Position | None:
        """The position of ``loc``, or of its nearest ancestor that has one."""
        for n in range(len(loc), -1, -1):
            pos = self.positions.get(tuple(loc[:n]))
            if pos is not None:
                return pos
        return None


class DocumentError(InputError):
    """A YAML document that does not validate; ``messages`` has one line per error."""

    def __init__(self, messages: list[str]) -> None:
        more = f" (and {len(messages) - 1} more)" if len(messages) > 1 else ""
        super().__init__(messages[0] + more)
        self.messages = messages


def _human_bytes(n: int) -> str:
    if n >= MiB:
        return f"{n / MiB:.3g} MiB"
    if n >= 1024:
        return f"{n / 1024:.3g} KiB"
    return f"{n} bytes"


# -- reading --------------------------------------------------------------------------


def load_yaml(
    path: str | Path, *, what: str = "file", limits: Limits | None = None
) -> YamlDocument:
    """Read a YAML file into data and positions.

    Raises :class:`InputError` naming the file (and the line and column where there is
    one) when the file is missing, unreadable, too large, not UTF-8 text or not YAML,
    and :class:`DocumentError` for a key given twice or a number that is not finite.
    """
    path = Path(path)
    limits = limits or Limits.for_kind(what)
    raw = _read_bounded(path, what, limits.max_bytes)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line, col = _line_col_bytes(raw, exc.start)
        raise InputError(
            f"{path}:{line}:{col}: the {what} is not UTF-8 text (byte 0x{raw[exc.start]:02x}); "
            "expected YAML"
        ) from None
    return parse_yaml(text, path, what=what, limits=limits)


def _read_bounded(path: Path, what: str, max_bytes: int) -> bytes:
    """At most ``max_bytes`` of the file, or :class:`InputError` when it holds more."""
    too_big = f"the {what} is larger than {_human_bytes(max_bytes)}, the limit of a {what}"
    try:
        st = path.stat()
        if stat.S_ISDIR(st.st_mode):
            raise InputError(f"{path}: is a directory, expected a {what} (YAML)")
        if not stat.S_ISREG(st.st_mode):
            kind = (
                "a FIFO"
                if stat.S_ISFIFO(st.st_mode)
                else "a socket"
                if stat.S_ISSOCK(st.st_mode)
                else "a device"
            )
            raise InputError(
                f"{path}: is {kind}, not a regular file; expected a {what} file (reading "
                "it could block or never end)"
            )
        if st.st_size > max_bytes:
            raise InputError(f"{path}: {too_big} ({_human_bytes(st.st_size)})")
        with path.open("rb") as fh:
            raw = fh.read(max_bytes + 1)
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, expected a {what} (YAML)") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if len(raw) > max_bytes:
        raise InputError(f"{path}: {too_big}")
    return raw


def _line_col_bytes(raw: bytes, offset: int) -> tuple[int, int]:
    line = raw.count(b"\n", 0, offset) + 1
    start = raw.rfind(b"\n", 0, offset) + 1
    return line, len(raw[start:offset].decode("utf-8", errors="replace")) + 1


def _line_col(text: str, offset: int) -> tuple[int, int]:
    line = text.count("\n", 0, offset) + 1
    return line, offset - (text.rfind("\n", 0, offset) + 1) + 1


class _LimitError(Exception):
    """A document beyond the limits, found while composing (converted to InputError)."""

    def __init__(self, mark: Any, message: str) -> None:
        super().__init__(message)
        self.mark = mark
        self.message = message


def _event_source(text: str) -> Any:
    """A YAML event parser: libyaml's when PyYAML has it (about 6x faster), else PyYAML's."""
    try:
        from yaml.cyaml import CParser  # type: ignore[attr-defined]
    except ImportError:  # PyYAML built without libyaml
        return yaml.SafeLoader(text)
    return CParser(text)


class _Composer(Composer, SafeConstructor, Resolver):
    """PyYAML's composer and safe constructor over a parser's events, composing within
    :class:`Limits`: aliases are counted (with the size of what they reach) as they are
    met, nesting is bounded, and an alias into a node still being composed is refused."""

    def __init__(self, text: str, limits: Limits) -> None:
        self._events = _event_source(text)
        Composer.__init__(self)
        SafeConstructor.__init__(self)
        Resolver.__init__(self)
        self._limits = limits
        self._depth = 0
        self._reached = 0
        self._nodes = 0
        self._open: set[str] = set()
        self._measured: dict[int, tuple[int, int]] = {}

    # The parser half: events come from the parser object.
    def check_event(self, *choices: Any) -> bool:
        return bool(self._events.check_event(*choices))

    def peek_event(self) -> Any:
        return self._events.peek_event()

    def get_event(self) -> Any:
        return self._events.get_event()

    def dispose(self) -> None:
        self._events.dispose()

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            self._alias(event)
            return super().compose_node(parent, index)
        self._nodes += 1
        if self._nodes > self._limits.max_nodes:
            raise _LimitError(event.start_mark, f"it has more than {self._limits.max_nodes} nodes")
        self._depth += 1
        if self._depth > self._limits.max_depth:
            raise _LimitError(
                event.start_mark, f"nested deeper than {self._limits.max_depth} levels"
            )
        anchor = event.anchor
        if anchor is not None:
            self._open.add(anchor)
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1
            if anchor is not None:
                self._open.discard(anchor)

    def _alias(self, event: Any) -> None:
        name = event.anchor
        node = self.anchors.get(name)
        if node is None:
            return  # PyYAML reports the undefined alias
        if name in self._open:
            raise _LimitError(event.start_mark, f"alias *{name} refers to a node that contains it")
        size, depth = self._measure(node)
        self._reached += size
        self._nodes += size
        if self._nodes > self._limits.max_nodes:
            raise _LimitError(
                event.start_mark,
                f"alias *{name} expands it to more than {self._limits.max_nodes} nodes",
            )
        if self._reached > self._limits.max_alias_nodes:
            raise _LimitError(
                event.start_mark,
                f"alias *{name} makes the aliases reach more than "
                f"{self._limits.max_alias_nodes} nodes",
            )
        if self._depth + depth > self._limits.max_depth:
            raise _LimitError(
                event.start_mark,
                f"alias *{name} nests the document deeper than {self._limits.max_depth} levels",
            )

    def _measure(self, node: yaml.Node) -> tuple[int, int]:
        """(nodes, depth) of ``node`` with aliases expanded; memoised, so linear."""
        known = self._measured.get(id(node))
        if known is not None:
            return known
        size, depth = 1, 1
        if isinstance(node, yaml.MappingNode):
            for key, value in node.value:
                for child in (key, value):
                    s, d = self._measure(child)
                    size, depth = size + s, max(depth, d + 1)
        elif isinstance(node, yaml.SequenceNode):
            for child in node.value:
                s, d = self._measure(child)
                size, depth = size + s, max(depth, d + 1)
        self._measured[id(node)] = (size, depth)
        return size, depth


def parse_yaml(
    text: str, path: str | Path, *, what: str = "file", limits: Limits | None = None
) -> YamlDocument:
    """Like :func:`load_yaml` over text already read; ``path`` names it in errors."""
    path = Path(path)
    limits = limits or Limits.for_kind(what)
    if len(text) > limits.max_bytes or len(text.encode("utf-8")) > limits.max_bytes:
        raise InputError(
            f"{path}: the {what} is larger than {_human_bytes(limits.max_bytes)}, "
            f"the limit of a {what}"
        )
    bad = _NOT_TEXT.search(text)
    if bad is not None:
        line, col = _line_col(text, bad.start())
        raise InputError(
            f"{path}:{line}:{col}: the {what} is not text (character U+{ord(bad.group()):04X}); "
            "expected YAML"
        )
    loader = _Composer(text, limits)
    try:
        node = loader.get_single_node()
        positions: dict[Loc, Position] = {}
        checks = _Checks(loader, path)
        if node is not None:
            checks.walk(node, (), positions)
            values = checks.values
        if checks.errors:
            raise DocumentError(checks.errors)
        data = loader.construct_document(node) if node is not None else None
    except (ValueError, TypeError, KeyError, AttributeError, OverflowError) as exc:
        # Every scalar was constructed once above; this is a safety net for the rest.
        raise InputError(f"{path}: the {what} is not valid YAML ({exc})") from None
    except _LimitError as exc:
        raise InputError(f"{_mark(path, exc.mark)}: the {what} is refused: {exc.message}") from None
    except yaml.MarkedYAMLError as exc:
        raise InputError(
            f"{_mark(path, exc.problem_mark or exc.context_mark)}: the {what} is not valid "
            f"YAML ({_problem(exc)})"
        ) from None
    except yaml.YAMLError as exc:
        text_ = " ".join(str(exc).split())
        raise InputError(f"{path}: the {what} is not valid YAML ({text_})") from None
    finally:
        loader.dispose()
    return YamlDocument(
        path=path, data=data, positions=positions, values=values if node is not None else {}
    )


def _mark(path: Path, mark: Any) -> str:
    return f"{path}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(path)


def _problem(exc: yaml.MarkedYAMLError) -> str:
    context = " ".join(str(exc.context or "").split())
    problem = " ".join(str(exc.problem or "").split())
    if context.startswith("found duplicate anchor") and exc.context_mark is not None:
        name = context.removeprefix("found duplicate anchor ").split(";")[0]
        return f"anchor {name} given twice (first at line {exc.context_mark.line + 1})"
    return problem or context or "invalid YAML"


class _Checks:
    """Positions of every key and item, and the rules of the document: no key twice,
    every number finite. Each node is checked once, however often aliases reach it."""

    def __init__(self, loader: _Composer, path: Path) -> None:
        self.loader = loader
        self.path = path
        self._errors: list[tuple[int, int, str]] = []
        self.values: dict[Loc, Position] = {}
        self._checked: set[int] = set()

    def _error(self, node: yaml.Node, loc: Loc, message: str) -> None:
        field_ = format_loc(loc) or "(top level)"
        mark = node.start_mark
        self._errors.append(
            (mark.line, mark.column, f"{_mark(self.path, mark)}: {field_}: {message}")
        )

    @property
    def errors(self) -> list[str]:
        """The errors found, in the order of the document."""
        return [text for _, _, text in sorted(self._errors)]

    def _first(self, node: yaml.Node) -> bool:
        if id(node) in self._checked:
            return False
        self._checked.add(id(node))
        return True

    def walk(self, node: yaml.Node, loc: Loc, positions: dict[Loc, Position]) -> None:
        positions[loc] = Position(node.start_mark.line + 1, node.start_mark.column + 1)
        self.values[loc] = positions[loc]
        if isinstance(node, yaml.ScalarNode):
            if self._first(node):
                self._finite(node, loc)
        elif isinstance(node, yaml.MappingNode):
            first = self._first(node)
            explicit = self._keys(node, loc, check=first)
            for key_node, value_node in node.value:
                if key_node.tag == _MERGE_TAG:
                    continue
                child = (*loc, _key_of(key_node))
                self.walk(value_node, child, positions)
                # Point at the key, where a person looks for it, not at its value.
                positions[child] = Position(
                    key_node.start_mark.line + 1, key_node.start_mark.column + 1
                )
            self._merged(node, loc, positions, set(explicit))
        elif isinstance(node, yaml.SequenceNode):
            self._first(node)
            for i, item in enumerate(node.value):
                self.walk(item, (*loc, i), positions)

    def _keys(self, node: yaml.MappingNode, loc: Loc, *, check: bool) -> dict[Any, yaml.Node]:
        """The explicit keys of a mapping; with ``check``, a key given twice is an error."""
        seen: dict[Any, yaml.Node] = {}
        for key_node, _ in node.value:
            if key_node.tag == _MERGE_TAG:
                continue
            if check and isinstance(key_node, yaml.ScalarNode):
                self._finite(key_node, (*loc, key_node.value))
            key = self._hashable_key(key_node)
            if key is None:
                continue
            if key in seen and check:
                first_mark = seen[key].start_mark
                first = f"line {first_mark.line + 1}"
                if first_mark.line == key_node.start_mark.line:
                    first += f", column {first_mark.column + 1}"
                self._error(
                    key_node, (*loc, _key_of(key_node)), f"key given twice (first at {first})"
                )
            seen.setdefault(key, key_node)
        return seen

    def _hashable_key(self, key_node: yaml.Node) -> Any:
        if not isinstance(key_node, yaml.ScalarNode):
            return None
        value = self._scalar(key_node)
        if value is _MISSING:
            return None
        try:
            hash(value)
        except TypeError:
            return None
        return (type(value).__name__, value)

    def _merged(
        self,
        node: yaml.MappingNode,
        loc: Loc,
        positions: dict[Loc, Position],
        explicit: set[Any],
    ) -> None:
        """Positions of the keys a ``<<`` merge brings in (explicit keys win)."""
        for key_node, value_node in node.value:
            if key_node.tag != _MERGE_TAG:
                continue
            sources = (
                value_node.value if isinstance(value_node, yaml.SequenceNode) else [value_node]
            )
            for src in sources:
                if not isinstance(src, yaml.MappingNode):
                    continue  # the constructor reports it
                first = self._first(src)
                for key, key_node2 in self._keys(src, loc, check=first).items():
                    if key in explicit:
                        continue
                    explicit.add(key)
                    value2 = next(v for k, v in src.value if k is key_node2)
                    child = (*loc, _key_of(key_node2))
                    self.walk(value2, child, positions)
                    positions[child] = Position(
                        key_node2.start_mark.line + 1, key_node2.start_mark.column + 1
                    )

    def _scalar(self, node: yaml.ScalarNode) -> Any:
        """The value of a scalar, or ``_MISSING`` when it cannot be one (an error)."""
        try:
            return self.loader.construct_object(node)
        except (ValueError, TypeError, KeyError, AttributeError, OverflowError):
            # PyYAML's constructors fail so on ``!!float x``, ``!!int x``, ``!!bool x``,
            # ``!!timestamp x``; forget the node, or it would read as a recursive one.
            self.loader.recursive_objects.pop(node, None)
            return _MISSING

    def _finite(self, node: yaml.ScalarNode, loc: Loc) -> None:
        value = self._scalar(node)
        if value is _MISSING:
            tag = node.tag.removeprefix("tag:yaml.org,2002:")
            self._error(node, loc, f"expected a valid !!{tag} (got {node.value!r})")
        elif node.tag == _FLOAT_TAG and not math.isfinite(value):
            self._error(node, loc, f"expected a finite number (got {node.value})")


def _key_of(key_node: yaml.Node) -> str | int:
    if isinstance(key_node, yaml.ScalarNode):
        return str(key_node.value)
    return str(key_node)


# -- pydantic errors ------------------------------------------------------------------


def format_loc(loc: Sequence[str | int]) -> str:
    """``autofocus.coarse_step_mm`` or ``frames[3].z_mm`` from a pydantic ``loc``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


_MISSING: Any = object()

# Errors that say the input has the wrong shape for a union member (rather than a wrong
# value inside the right shape); a member whose only error is one of these at its top is
# a member the input does not look like.
_SHAPE_ERRORS = frozenset(
    {
        "model_type",
        "model_attributes_type",
        "dataclass_type",
        "dict_type",
        "list_type",
        "tuple_type",
        "set_type",
        "frozen_set_type",
        "iterable_type",
        "float_type",
        "float_parsing",
        "int_type",
        "int_parsing",
        "int_from_float",
        "bool_type",
        "bool_parsing",
        "string_type",
        "literal_error",
        "enum",
        "none_required",
        "is_instance_of",
    }
)


def _child(data: Any, part: str | int) -> Any:
    if isinstance(data, Mapping):
        return data.get(part, _MISSING)
    if isinstance(data, list | tuple) and isinstance(part, int) and 0 <= part < len(data):
        return data[part]
    return _MISSING


def _unwrap(tp: Any) -> Any:
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    return tp


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _union_members(tp: Any) -> list[Any] | None:
    """The members of a union other than ``None`` (``None`` when ``tp`` is no union)."""
    tp = _unwrap(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return [_unwrap(a) for a in typing.get_args(tp) if a is not type(None)]
    return None


def _step(tp: Any, part: str | int) -> Any:
    """The type of ``part`` (a key or an index) inside a value of type ``tp``."""
    tp = _unwrap(tp)
    if tp is None or tp is Any:
        return None
    if _is_model(tp):
        info = tp.model_fields.get(part) if isinstance(part, str) else None
        if info is None:
            info = next((f for f in tp.model_fields.values() if f.alias == part), None)
        return None if info is None else info.annotation
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (list, set, frozenset, Sequence) and args:
        return args[0]
    if origin is tuple and args:
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0]
        if isinstance(part, int) and 0 <= part < len(args):
            return args[part]
        return None
    if origin in (dict, Mapping) and len(args) == 2:
        return args[1]
    return None


def _tag_matches(member: Any, tag: str) -> bool:
    """Whether pydantic's union tag ``tag`` names ``member``."""
    if _is_model(member):
        if member.__name__ == tag:
            return True
        for info in member.model_fields.values():
            annotation = _unwrap(info.annotation)
            if typing.get_origin(annotation) is Literal and tag in typing.get_args(annotation):
                return True
        return False
    origin = typing.get_origin(member)
    name = getattr(origin or member, "__name__", str(member)).lower()
    return tag.lower().startswith(name) or tag.lower().removeprefix("constrained-") == name


def _kind_ok(member: Any, value: Any) -> bool:
    """Whether ``value`` has the shape of ``member`` (a mapping for a model, ...)."""
    member = _unwrap(member)
    origin = typing.get_origin(member) or member
    if _is_model(member) or origin in (dict, Mapping):
        return isinstance(value, Mapping)
    if origin in (list, tuple, set, frozenset, Sequence):
        return isinstance(value, list | tuple)
    if origin is Literal:
        return any(type(v) is type(value) for v in typing.get_args(member))
    if member in (float, int):
        return isinstance(value, int | float) and not isinstance(value, bool)
    if member is str:
        return isinstance(value, str)
    if member is bool:
        return isinstance(value, bool)
    return True


def _pick_member(members: list[Any], tag: str | None, value: Any) -> Any:
    if tag is not None:
        for m in members:
            if _tag_matches(m, tag):
                return m
    for m in members:
        if _kind_ok(m, value):
            return m
    return None


@dataclass
class _Error:
    """One pydantic error, its loc reduced to the document's keys and indices."""

    loc: Loc
    type: str
    msg: str
    input: Any
    ctx: dict[str, Any]
    tp: Any = None  # the type expected at ``loc`` (None when unknown)
    parent: Any = None  # the type holding ``loc[-1]``
    unions: list[tuple[Loc, str, Any]] = field(default_factory=list)  # (at, tag, union)
    text: str | None = None  # a message of our own, replacing pydantic's


def _resolve(err: Mapping[str, Any], model: Any, data: Any) -> _Error:
    """Walk ``err["loc"]`` through the data and the model's types together: keep the
    keys and indices of the document, note the union tags pydantic puts in between."""
    raw = list(err["loc"])
    kind = str(err["type"])
    loc: list[str | int] = []
    unions: list[tuple[Loc, str, Any]] = []
    tp, parent, value = model, None, data
    for i, part in enumerate(raw):
        if isinstance(part, str) and part.startswith("function-"):
            continue  # a validator's wrapper
        key_at_end = i == len(raw) - 1 and kind in ("missing", "extra_forbidden")
        members = _union_members(tp)
        absent = _child(value, part) is _MISSING
        if isinstance(part, str) and not key_at_end and absent:
            if members is not None and len(members) > 1:
                unions.append((tuple(loc), part, tp))
                tp = _pick_member(members, part, value)
                continue
            if tp is None and isinstance(value, Mapping):
                continue  # a tag of a type we cannot see
        if members is not None:
            tp = members[0] if len(members) == 1 else _pick_member(members, None, value)
        parent = tp
        loc.append(part)
        tp = _step(tp, part)
        value = _child(value, part)
    return _Error(
        loc=tuple(loc),
        type=kind,
        msg=str(err["msg"]),
        input=err.get("input", _MISSING),
        ctx=dict(err.get("ctx") or {}),
        tp=tp,
        parent=parent,
        unions=unions,
    )


def _data_at(data: Any, loc: Loc) -> Any:
    for part in loc:
        data = _child(data, part)
        if data is _MISSING:
            break
    return data


def _resolve_unions(errors: list[_Error], data: Any) -> list[_Error]:
    """Keep, at each union, the errors of the member the input looks like: the member
    with the fewest errors among those whose errors are not all "wrong shape" at the
    top. When every member has the wrong shape, one error says what was expected."""
    points: dict[Loc, Any] = {}
    for e in errors:
        for at, _, tp in e.unions:
            points.setdefault(at, tp)
    for at in sorted(points, key=len):
        groups: dict[str, list[_Error]] = {}
        for e in errors:
            tag = next((t for where, t, _ in e.unions if where == at), None)
            if tag is not None:
                groups.setdefault(tag, []).append(e)
        if not groups:
            continue
        involved = {id(e) for group in groups.values() for e in group}
        fitting = [
            g
            for g in groups.values()
            if not all(e.loc == at and e.type in _SHAPE_ERRORS for e in g)
        ]
        if fitting:
            keep = {id(e) for e in min(fitting, key=len)}
            errors = [e for e in errors if id(e) not in involved or id(e) in keep]
            continue
        first = next(i for i, e in enumerate(errors) if id(e) in involved)
        expected = _describe_union(points[at], groups)
        summary = _Error(
            loc=at, type="union", msg=expected, input=_data_at(data, at), ctx={}, text=expected
        )
        rest = [e for e in errors[first:] if id(e) not in involved]
        errors = [*errors[:first], summary, *rest]
    return errors


def _human(name: str) -> str:
    words = re.sub(r"(?<=[a-z0-9])(?=[A-Z])", " ", name).lower()
    return words


def _article(noun: str) -> str:
    return ("an " if noun[:1] in "aeiou" else "a ") + noun


def _join(parts: list[str]) -> str:
    parts = list(dict.fromkeys(parts))
    if len(parts) <= 1:
        return "".join(parts)
    return ", ".join(parts[:-1]) + " or " + parts[-1]


def _literal_text(value: Any) -> str:
    return f"'{value}'" if isinstance(value, str) else str(value)


def _describe(tp: Any) -> list[str]:
    """What a value of type ``tp`` looks like in the file, as short noun phrases."""
    tp = _unwrap(tp)
    members = _union_members(tp)
    if members is not None:
        return [text for m in members for text in _describe(m)]
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Literal:
        return [_literal_text(v) for v in args]
    if _is_model(tp):
        fields = tp.model_fields
        literal_only = fields and all(
            typing.get_origin(_unwrap(f.annotation)) is Literal
            and len(typing.get_args(_unwrap(f.annotation))) == 1
            for f in fields.values()
        )
        if literal_only:
            inner = ", ".join(
                f"{f.alias or name}: {typing.get_args(_unwrap(f.annotation))[0]}"
                for name, f in fields.items()
            )
            return ["{" + inner + "}"]
        return [_article(_human(tp.__name__))]
    if origin in (list, tuple, set, frozenset, Sequence):
        items = [a for a in args if a is not Ellipsis]
        if len({_noun_plural(a) for a in items}) == 1:
            return [f"a list of {_noun_plural(items[0])}"]
        return ["a list"]
    if origin in (dict, Mapping) or tp is dict:
        return ["a mapping"]
    simple = {float: "a number", int: "a whole number", str: "a text", bool: "true or false"}
    if tp in simple:
        return [simple[tp]]
    if tp is type(None):
        return ["null"]
    return [str(getattr(tp, "__name__", tp))]


def _noun_plural(tp: Any) -> str:
    tp = _unwrap(tp)
    if _is_model(tp):
        return _human(tp.__name__) + "s"
    plural = {float: "numbers", int: "whole numbers", str: "texts", bool: "booleans"}
    return plural.get(tp, "items")


def _describe_union(tp: Any, groups: Mapping[str, list[_Error]]) -> str:
    members = _union_members(tp) if tp is not None else None
    if members:
        return "expected " + _join([text for m in members for text in _describe(m)])
    msgs = [e.msg for g in groups.values() for e in g]
    return "; or ".join(dict.fromkeys(msgs))


def did_you_mean(word: str, choices: Sequence[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest choice, or nothing: a choice that begins
    with the word (``dy`` for ``dy_mm``, a unit left out), else a close spelling."""
    prefixed = [c for c in choices if len(word) >= 2 and c.startswith(word + "_")]
    match = prefixed[:1] or difflib.get_close_matches(word, list(choices), n=1, cutoff=0.75)
    return f" (did you mean '{match[0]}'?)" if match else ""


def _model_keys(tp: Any) -> list[str]:
    tp = _unwrap(tp)
    if not _is_model(tp):
        return []
    return [f.alias or name for name, f in tp.model_fields.items()]


def _shown(value: Any) -> bool:
    return value is not _MISSING and (isinstance(value, str | int | float | bool) or value is None)


def _message(e: _Error, data: Any) -> tuple[Loc, str]:
    loc, got = e.loc, e.input
    if e.text is not None:
        msg = e.text
    elif e.type == "extra_forbidden":
        present = _data_at(data, loc[:-1])
        given = set(present) if isinstance(present, Mapping) else set()
        keys = [k for k in _model_keys(e.parent) if k not in given]
        return loc, "unknown key" + did_you_mean(str(loc[-1]), keys)
    elif e.type == "missing":
        return loc, "required key is missing"
    elif e.type == "union_tag_invalid":
        key = str(e.ctx.get("discriminator", "")).strip("'")
        tags = re.findall(r"'([^']*)'", str(e.ctx.get("expected_tags", "")))
        tag = str(e.ctx.get("tag", ""))
        text = f"expected one of {', '.join(tags)} (got {tag!r})" + did_you_mean(tag, tags)
        return ((*loc, key) if key else loc), text
    elif e.type == "union_tag_not_found":
        key = str(e.ctx.get("discriminator", "")).strip("'")
        return ((*loc, key) if key else loc), "required key is missing"
    elif e.type in ("model_type", "model_attributes_type", "dict_type"):
        msg = "expected a mapping"  # not pydantic's "instance of LightState"
    else:
        msg = e.msg.removeprefix("Value error, ")
    if _shown(got):
        msg += f" (got {_yaml_text(got)})"
    return loc, msg


def _yaml_text(value: Any) -> str:
    """A scalar as the file would spell it: ``null``, ``true``, ``'text'``, ``1.5``."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


def describe_errors(
    exc: ValidationError, model: Any = None, data: Any = None
) -> list[tuple[Loc, str]]:
    """``(loc, message)`` per pydantic error of validating ``data`` against ``model``,
    in the words of the format (see the module docstring)."""
    errors = [_resolve(err, model, data) for err in exc.errors()]
    out = [_message(e, data) for e in _resolve_unions(errors, data)]
    return list(dict.fromkeys(out))


def validation_messages(
    doc: YamlDocument, exc: ValidationError, model: Any = None
) -> Iterator[str]:
    """One ``file:line:col: field.path: message`` line per pydantic error."""
    for loc, msg in describe_errors(exc, model, doc.data):
        yield f"{doc.where(loc)}: {format_loc(loc) or '(top level)'}: {msg}"


def _non_finite_text(value: str) -> bool:
    try:
        return not math.isfinite(float(value))
    except ValueError:
        return False


def non_finite_texts(model: Any, data: Any) -> list[Loc]:
    """Where ``data`` holds a text such as ``nan`` or ``inf`` where ``model`` expects a
    number: pydantic would read it as a non-finite float."""
    return [loc for loc, kind in _number_mistakes(model, data) if kind == "non-finite"]


def _number_mistakes(model: Any, data: Any) -> list[tuple[Loc, str]]:
    """Where ``data`` holds what pydantic would read as a number but a person did not
    write as one: a text such as ``nan`` (``non-finite``), or a YAML boolean such as
    ``yes`` or ``true`` (``boolean``: pydantic reads it as 1 or 0)."""
    out: list[tuple[Loc, str]] = []
    _scan_texts(model, data, (), out)
    return out


_NUMBERS = (int, float)


def _scan_texts(tp: Any, value: Any, loc: Loc, out: list[tuple[Loc, str]]) -> None:
    tp = _unwrap(tp)
    members = _union_members(tp)
    if members is not None:
        if isinstance(value, str):
            if float in members and str not in members and _non_finite_text(value):
                out.append((loc, "non-finite"))
            return
        if isinstance(value, bool):
            if bool not in members and any(m in _NUMBERS for m in members):
                out.append((loc, "boolean"))
            return
        tp = members[0] if len(members) == 1 else _pick_member(members, None, value)
    tp = _unwrap(tp)
    if tp is None:
        return
    if isinstance(value, bool):
        if tp in _NUMBERS:
            out.append((loc, "boolean"))
    elif isinstance(value, str):
        if tp is float and _non_finite_text(value):
            out.append((loc, "non-finite"))
    elif isinstance(value, Mapping):
        if _is_model(tp) or typing.get_origin(tp) in (dict, Mapping):
            for k, v in value.items():
                _scan_texts(_step(tp, k), v, (*loc, k), out)
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _scan_texts(_step(tp, i), v, (*loc, i), out)


def validate(doc: YamlDocument, model: type[M]) -> M:
    """Validate a document against a pydantic model.

    Raises :class:`DocumentError` whose ``messages`` list every error with its place;
    the exception's text is the first of them (the CLI prints one line).
    """
    if not isinstance(doc.data, dict):
        kind = "empty" if doc.data is None else type(doc.data).__name__
        raise DocumentError([f"{doc.path}:1:1: expected a mapping at the top level (got {kind})"])
    mistakes = _number_mistakes(model, doc.data)
    if mistakes:
        raise DocumentError(
            [
                f"{doc.where_value(loc)}: {format_loc(loc)}: expected "
                f"{'a finite number' if kind == 'non-finite' else 'a number'} "
                f"(got {_yaml_text(_data_at(doc.data, loc))}"
                f"{'' if kind == 'non-finite' else ', a YAML boolean'})"
                for loc, kind in mistakes
            ]
        )
    try:
        return model.model_validate(doc.data)
    except ValidationError as exc:
        raise DocumentError(list(validation_messages(doc, exc, model))) from None


def load_model(
    path: str | Path, model: type[M], *, what: str = "file", limits: Limits | None = None
) -> tuple[M, YamlDocument]:
    """Read and validate a YAML file; see :func:`load_yaml` and :func:`validate`."""
    doc = load_yaml(path, what=what, limits=limits)
    return validate(doc, model), doc
