"""Reading YAML safely, keeping where every value came from.

PyYAML's ``safe_load`` has traps that this module closes: duplicate keys
(PyYAML silently keeps the last), YAML 1.1 scalars (``yes`` is a boolean,
``1:20`` an integer in base 60, ``1e-8`` a string), alias bombs (a few lines
that expand to billions of nodes), tabs in indentation, bytes that are not
UTF-8, empty files and top levels that are not mappings. Every problem
becomes a :class:`~cavlc.errors.Diagnostic` at its line and column.

The result is plain data (dict, list, str, int, float, bool, None) plus a
map from each value's path to its position, so that later checks can point
at the line of any field.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from cavlc.errors import Diagnostic, ScenarioError

Path_ = tuple[str | int, ...]

#: Largest number of nodes a document may expand to (aliases counted each
#: time they are used). Real scenarios have a few hundred.
MAX_NODES = 100_000
#: Largest file accepted [bytes].
MAX_BYTES = 4 * 1024 * 1024
#: Deepest nesting accepted.
MAX_DEPTH = 64
#: Longest integer accepted [digits] (Python refuses to read one of more than 4,300).
MAX_DIGITS = 100

_TAG = "tag:yaml.org,2002:"

# YAML 1.2 core schema scalars, instead of PyYAML's YAML 1.1 ones.
_BOOL = re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$")
_NULL = re.compile(r"^(?:~|null|Null|NULL|)$")
_INT = re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$")
_FLOAT = re.compile(
    r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?"
    r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"
)


class _Loader(yaml.SafeLoader):
    """A SafeLoader that resolves plain scalars by the YAML 1.2 core schema.

    It also records where each alias (``*name``) is used: the composed node
    of an alias is the anchored node itself, whose marks are those of the
    anchor, so problems found at an alias would otherwise point there.
    ``alias_marks[(id(parent), index)]`` is the alias's (line, column), with
    ``index`` the item index in a sequence or ``id(key_node)`` in a mapping.
    """

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self.alias_marks: dict[tuple[int, int], tuple[int, int]] = {}

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        if parent is not None and self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark  # type: ignore[no-untyped-call]
            slot = index if isinstance(index, int) else id(index)
            self.alias_marks[(id(parent), slot)] = (mark.line + 1, mark.column + 1)
        node: yaml.Node | None = super().compose_node(parent, index)
        return node


_Loader.yaml_implicit_resolvers = {}
for _tag, _regexp, _first in (
    ("bool", _BOOL, list("tTfF")),
    ("null", _NULL, ["~", "n", "N", ""]),
    ("int", _INT, list("-+0123456789")),
    ("float", _FLOAT, list("-+0123456789.")),
):
    _Loader.add_implicit_resolver(_TAG + _tag, _regexp, _first)


class _Dumper(yaml.SafeDumper):
    """A SafeDumper that quotes every string the YAML 1.2 reader above would
    take for a number, boolean or null (``"1e3"``, ``"0o17"``, ``"null"``)."""


_Dumper.yaml_implicit_resolvers = _Loader.yaml_implicit_resolvers


def dump_yaml(document: Any) -> str:
    """YAML text that :func:`parse_source` reads back as ``document``."""
    return yaml.dump(document, Dumper=_Dumper, sort_keys=False, allow_unicode=True)


def display_path(path: Path_) -> str:
    """``("lane_changes", 0, "chdvs")`` -> ``lane_changes[0].chdvs``."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else part
    return out


#: What YAML 1.1 does not allow in a stream (PyYAML's reader refuses it): control characters but tab,
#: newline and carriage return, lone surrogates, and U+FFFE/U+FFFF.
_NON_PRINTABLE = re.compile("[^\x09\x0a\x0d\x20-\x7e\x85\xa0-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")

#: A value as the semantic checks show it: a number, perhaps with its SI unit.
_NUMERIC = re.compile(r"^[-+]?(?:[0-9.]|inf|nan)")


@dataclass
class Source:
    """A parsed YAML document and where each of its values came from.

    ``marks[path]`` is the (line, column) of the value at ``path``;
    ``key_marks[path]`` that of the key naming it (mapping entries only).
    Lines and columns are 1-based.
    """

    file: str
    data: dict[str, Any]
    text: str = ""
    marks: dict[Path_, tuple[int, int]] = field(default_factory=dict)
    key_marks: dict[Path_, tuple[int, int]] = field(default_factory=dict)

    def where(self, path: Path_, *, key: bool = False) -> tuple[int, int]:
        """Position of ``path``, or of its nearest ancestor present in the file."""
        table = self.key_marks if key else self.marks
        p = tuple(path)
        while p:
            if p in table:
                return table[p]
            if p in self.marks:
                return self.marks[p]
            p = p[:-1]
        return self.marks.get((), (1, 1))

    def value_at(self, path: Path_) -> Any:
        """The document's value at ``path`` as written (``None`` where there is none)."""
        node: Any = self.data
        for part in path:
            if isinstance(node, dict):
                if part not in node:
                    return None
                node = node[part]
            elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
                node = node[part]
            else:
                return None
        return node

    def as_written(self, path: Path_, found: str) -> str:
        """``found`` (a value as the checks see it: a number, in SI units) with what the document says at
        ``path`` first, when that is a string such as ``-3 mph``: ``-3 mph (-1.34112 m/s)``."""
        raw = self.value_at(path)
        if isinstance(raw, str) and raw.strip() and raw.strip() not in found and _NUMERIC.match(found):
            return f"{raw.strip()} ({found})"
        return found

    def diagnostic(
        self, path: Path_, expected: str, found: str, *, key: bool = False, hint: str = "", written: bool = True
    ) -> Diagnostic:
        """A problem at ``path``; ``written``: ``found`` is the value at ``path``, shown as written too."""
        line, column = self.where(path, key=key)
        shown = self.as_written(path, found) if written else found
        return Diagnostic(self.file, line, column, display_path(path), expected, shown, hint)


def read_source(path: str | Path) -> Source:
    """Read and parse a YAML file; raises :class:`ScenarioError` on any problem. At most
    ``MAX_BYTES + 1`` bytes are read, so that a huge or endless file (``/dev/zero``) is refused at once."""
    name = str(path)
    try:
        if Path(path).is_dir():
            raise IsADirectoryError(21, "Is a directory")
        with open(path, "rb") as handle:
            raw = handle.read(MAX_BYTES + 1)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise ScenarioError([Diagnostic(name, 1, 1, "", "a readable file", reason)]) from None
    if len(raw) > MAX_BYTES:
        raise ScenarioError([Diagnostic(name, 1, 1, "", f"a file of at most {MAX_BYTES} bytes", "more")])
    return parse_source(raw, name)


def parse_source(raw: bytes, name: str) -> Source:
    """Parse YAML bytes into a :class:`Source`; raises :class:`ScenarioError`."""

    def fail(line: int, column: int, expected: str, found: str, hint: str = "") -> ScenarioError:
        return ScenarioError([Diagnostic(name, line, column, "", expected, found, hint)])

    if len(raw) > MAX_BYTES:
        raise fail(1, 1, f"a file of at most {MAX_BYTES} bytes", f"{len(raw)} bytes")
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        column = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise fail(line, column, "UTF-8 text", f"the byte 0x{raw[exc.start]:02x}, which is not UTF-8") from None
    for number, line_text in enumerate(text.splitlines(), start=1):
        indent = re.match(r"^[ \t]*", line_text)
        if indent and "\t" in indent.group(0) and line_text.strip():
            raise fail(
                number,
                indent.group(0).index("\t") + 1,
                "indentation with spaces",
                "a tab",
                "YAML does not allow tabs for indentation",
            )
    bad = _NON_PRINTABLE.search(text)
    if bad is not None:
        line = text.count("\n", 0, bad.start()) + 1
        column = bad.start() - (text.rfind("\n", 0, bad.start()) + 1) + 1
        raise fail(line, column, "printable text", f"the character U+{ord(bad.group()):04X}")
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line, column = (mark.line + 1, mark.column + 1) if mark else (1, 1)
        problem = exc.problem or "invalid YAML"
        if "expected a single document" in str(exc.context or ""):
            raise fail(line, column, "a single YAML document", "a second document ('---')") from None
        raise fail(line, column, "valid YAML", f"a syntax error: {problem}") from None
    except yaml.YAMLError as exc:
        raise fail(1, 1, "valid YAML", str(exc)) from None
    except RecursionError:
        raise fail(1, 1, f"nesting at most {MAX_DEPTH} levels deep", "deeper nesting") from None
    finally:
        loader.dispose()
    if node is None:
        raise fail(1, 1, "a mapping of scenario fields", "an empty document")
    source = Source(file=name, data={}, text=text)
    builder = _Builder(source, loader.alias_marks)
    data = builder.build(node, (), 0)
    if builder.errors:
        raise ScenarioError(builder.errors)
    if not isinstance(data, dict):
        line, column = node.start_mark.line + 1, node.start_mark.column + 1
        found = "a list" if isinstance(node, yaml.SequenceNode) else f"the scalar {node.value!r}"
        raise fail(line, column, "a mapping of scenario fields at the top level", found)
    source.data = data
    return source


class _TooLargeError(Exception):
    pass


class _Builder:
    """Turns a composed node graph into plain data with a node budget."""

    def __init__(self, source: Source, alias_marks: dict[tuple[int, int], tuple[int, int]] | None = None) -> None:
        self.source = source
        self.alias_marks = alias_marks or {}
        self.errors: list[Diagnostic] = []
        self.count = 0
        self.active: set[int] = set()
        #: The outermost alias being expanded (its path and where it is used),
        #: where an exceeded node budget is reported.
        self.outer_alias: tuple[Path_, tuple[int, int]] | None = None

    def _error(
        self,
        node: yaml.Node,
        path: Path_,
        expected: str,
        found: str,
        hint: str = "",
        at: tuple[int, int] | None = None,
    ) -> None:
        line, column = at or (node.start_mark.line + 1, node.start_mark.column + 1)
        self.errors.append(
            Diagnostic(
                self.source.file,
                line,
                column,
                display_path(path),
                expected,
                found,
                hint,
            )
        )

    def build(self, node: yaml.Node, path: Path_, depth: int) -> Any:
        try:
            return self._build(node, path, depth)
        except _TooLargeError:
            return None

    def _build(self, node: yaml.Node, path: Path_, depth: int, at: tuple[int, int] | None = None) -> Any:
        """``at``: where the alias naming ``node`` is used, if it is one."""
        if at is None or self.outer_alias is not None:
            return self._build_node(node, path, depth, at)
        self.outer_alias = (path, at)
        try:
            return self._build_node(node, path, depth, at)
        finally:
            self.outer_alias = None

    def _build_node(self, node: yaml.Node, path: Path_, depth: int, at: tuple[int, int] | None) -> Any:
        self.count += 1
        if self.count > MAX_NODES:
            where, alias_at = self.outer_alias or (path, None)
            self._error(
                node,
                where,
                f"a document of at most {MAX_NODES} nodes",
                "more once aliases are expanded",
                "an alias bomb?",
                at=alias_at,
            )
            raise _TooLargeError
        if depth > MAX_DEPTH:
            self._error(node, path, f"nesting at most {MAX_DEPTH} levels deep", "deeper nesting")
            raise _TooLargeError
        self.source.marks.setdefault(path, at or (node.start_mark.line + 1, node.start_mark.column + 1))
        if id(node) in self.active:
            self._error(node, path, "no recursive aliases", "an alias that contains itself", at=at)
            return None
        if isinstance(node, yaml.ScalarNode):
            return self._scalar(node, path)
        self.active.add(id(node))
        try:
            if isinstance(node, yaml.SequenceNode):
                if node.tag != _TAG + "seq":
                    self._error(node, path, "no YAML tags", f"the tag {node.tag!r}")
                return [
                    self._build(item, (*path, i), depth + 1, self.alias_marks.get((id(node), i)))
                    for i, item in enumerate(node.value)
                ]
            assert isinstance(node, yaml.MappingNode)
            return self._mapping(node, path, depth)
        finally:
            self.active.discard(id(node))

    def _mapping(self, node: yaml.MappingNode, path: Path_, depth: int) -> dict[str, Any]:
        if node.tag != _TAG + "map":
            self._error(node, path, "no YAML tags", f"the tag {node.tag!r}")
        out: dict[str, Any] = {}
        first_line: dict[str, int] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                self._error(key_node, path, "a plain key", "a list or mapping used as a key")
                continue
            key = key_node.value
            if key == "<<" and key_node.style is None:
                self._error(key_node, path, "no merge keys ('<<')", "'<<'", "write the fields out")
                continue
            child = (*path, key)
            if key in out or key in first_line:
                self._error(
                    key_node,
                    child,
                    "each key once per mapping",
                    f"a duplicate key {key!r}",
                    f"first given on line {first_line[key]}",
                )
                continue
            first_line[key] = key_node.start_mark.line + 1
            self.source.key_marks[child] = (key_node.start_mark.line + 1, key_node.start_mark.column + 1)
            out[key] = self._build(value_node, child, depth + 1, self.alias_marks.get((id(node), id(key_node))))
        return out

    def _scalar(self, node: yaml.ScalarNode, path: Path_) -> Any:
        tag, value = node.tag, node.value
        if node.style in ("'", '"', "|", ">") or tag == _TAG + "str":
            bad = _NON_PRINTABLE.search(value)  # an escape ("\ud800", "\0") makes what the text check cannot see
            if bad is not None:
                self._error(node, path, "printable text", f"the character U+{ord(bad.group()):04X} (from an escape)")
                return ""
            return value
        if tag == _TAG + "null":
            return None
        if tag == _TAG + "bool":
            return value.lower() == "true"
        if tag == _TAG + "int":
            if len(value) > MAX_DIGITS:
                self._error(node, path, f"an integer of at most {MAX_DIGITS} digits", f"{len(value)} characters")
                return None
            return int(value, 0) if value[:2] in ("0o", "0x") else int(value, 10)
        if tag == _TAG + "float":
            number = float(value) if value.lstrip("+-").lower() not in (".inf", ".nan") else math.inf
            if not math.isfinite(number):
                self._error(node, path, "a finite number (at most about 1.8e308)", repr(value))
                return None
            return number + 0.0
        if tag.startswith("!") or tag.startswith(_TAG):
            self._error(node, path, "no YAML tags", f"the tag {tag!r}")
            return value
        return value
