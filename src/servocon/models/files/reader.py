"""Reading a model file safely: UTF-8 text, YAML without aliases or tags (or TOML), and the line of every key.

The YAML is composed by PyYAML's *safe* loader, refusing before anything is built:

* aliases (``*name``): the "billion laughs" file expands nine aliases of nine aliases ... into 10^9
  strings; a model file never needs them,
* explicit tags (``!!python/object``, ``!!binary``, ``!custom``): values are plain text, numbers, lists and
  mappings,
* nesting deeper than :data:`MAX_NESTING` (PyYAML's composer recurses),
* duplicate keys (YAML keeps the last silently) and keys that are not text.

Each node's line is kept by its path of keys and list positions, so that later errors name the line.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from servocon.exceptions import ModelFileError
from servocon.files.reading import read_regular_file

# A model file is a page of formulas; a megabyte is ~100x the largest one written so far.
MAX_FILE_BYTES = 1_000_000
# Nesting of YAML collections: a model file needs 4 (trajectory -> start -> list); 50 leaves room and stays
# far below Python's recursion limit in PyYAML's composer.
MAX_NESTING = 50
# Characters of an integer: more digits than any measured constant carries (as servocon.symbolic.expressions allows).
MAX_INTEGER_DIGITS = 40
YAML_SUFFIXES = (".yaml", ".yml")
TOML_SUFFIXES = (".toml",)
SUFFIXES = YAML_SUFFIXES + TOML_SUFFIXES


@dataclass(frozen=True)
class FileContent:
    """The data of a model file and the line of each of its keys and list items, by path."""

    path: Path
    data: object
    lines: dict[tuple, int] = field(default_factory=dict)

    def line_of(self, location: tuple) -> int | None:
        """The line of the longest prefix of ``location`` that has one (None for the whole file)."""
        for end in range(len(location), 0, -1):
            if location[:end] in self.lines:
                return self.lines[location[:end]]
        return None

    def error(self, location: tuple, message: str) -> ModelFileError:
        """A ModelFileError naming the file, the line and the key of ``location``."""
        line = self.line_of(location)
        where = f"{self.path}" + (f", line {line}" if line is not None else "")
        key = ".".join(str(part) for part in location)
        return ModelFileError(f"{where}" + (f", key '{key}'" if key else "") + f": {message}")


class _RefusingLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader, refusing aliases, explicit tags and deep nesting as the events arrive."""

    depth = 0

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            raise _Refused(
                event.start_mark,
                f"the alias *{event.anchor} is not allowed: model files may not use YAML anchors and aliases "
                f"(a file of aliases of aliases can expand to billions of values). Write the value out.",
            )
        if getattr(event, "tag", None) not in (None, "!"):
            raise _Refused(
                event.start_mark,
                f"the YAML tag {event.tag} is not allowed: values are plain text, numbers, lists and mappings.",
            )
        self.depth += 1
        if self.depth > MAX_NESTING:
            raise _Refused(event.start_mark, f"lists and mappings are nested deeper than {MAX_NESTING} levels.")
        try:
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


def _construct_integer(loader: _RefusingLoader, node) -> int:
    """YAML integers up to :data:`MAX_INTEGER_DIGITS` characters (Python refuses 4300 digits without a line)."""
    if len(node.value) > MAX_INTEGER_DIGITS:
        raise _Refused(node.start_mark, f"an integer of {len(node.value)} characters (at most {MAX_INTEGER_DIGITS}).")
    return yaml.SafeLoader.construct_yaml_int(loader, node)


_RefusingLoader.add_constructor("tag:yaml.org,2002:int", _construct_integer)


class _Refused(Exception):
    def __init__(self, mark, message: str):
        super().__init__(message)
        self.mark, self.message = mark, message


def read_file(path) -> FileContent:
    """The data of the model file at ``path`` (YAML by .yaml/.yml, TOML by .toml), or ModelFileError."""
    return parse_file_text(path, read_text(path))


def read_text(path) -> str:
    """The text of the model file at ``path``: at most :data:`MAX_FILE_BYTES` of UTF-8, or ModelFileError.

    Only regular files are read (a pipe, a device or a link to one is refused before a byte is read), and the
    cap binds the bytes actually read (:func:`servocon.files.reading.read_regular_file`)."""
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise ModelFileError(f"{path}: a model file must end in {', '.join(SUFFIXES)}.")
    raw = read_regular_file(path, MAX_FILE_BYTES, "model file", ModelFileError)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ModelFileError(
            f"{path}, line {line}: the byte {raw[exc.start : exc.start + 1]!r} at offset {exc.start} is not UTF-8; "
            f"model files are UTF-8 text."
        ) from exc
    return text.removeprefix("\ufeff")


def parse_file_text(path, text: str) -> FileContent:
    """The data of a model file's ``text`` (YAML or TOML by the suffix of ``path``), or ModelFileError."""
    path = Path(path)
    if path.suffix.lower() in TOML_SUFFIXES:
        return _read_toml(path, text)
    return _read_yaml(path, text)


def _read_toml(path: Path, text: str) -> FileContent:
    """The data of a TOML text, refused as the YAML path refuses: nesting deeper than :data:`MAX_NESTING`,
    integers of more than :data:`MAX_INTEGER_DIGITS` characters (and, as TOML itself demands, beyond 64 bits).

    tomllib parses nested arrays and inline tables recursively and converts integers with ``int()``: a file of
    10^4 brackets ends in RecursionError, one of 5000 digits in Python's ValueError; both become ModelFileError
    here, and what tomllib accepts is checked afterwards, key by key."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(f"{path}: not valid TOML: {exc}.") from None
    except RecursionError:
        raise ModelFileError(
            f"{path}: arrays or inline tables are nested too deeply to be read (model files allow {MAX_NESTING} "
            f"levels)."
        ) from None
    except ValueError as exc:  # int() of an integer of more than 4300 digits
        raise ModelFileError(f"{path}: a value cannot be read: {exc}.") from None
    content = FileContent(path, data)
    _check_toml_values(content, data, (), 1)
    return content


def _check_toml_values(content: FileContent, value, location: tuple, depth: int) -> None:
    if depth > MAX_NESTING:
        raise content.error(location, f"arrays and tables are nested deeper than {MAX_NESTING} levels.")
    if isinstance(value, dict):
        for key, item in value.items():
            _check_toml_values(content, item, (*location, key), depth + 1)
    elif isinstance(value, list):
        for index, item in enumerate(value):
            _check_toml_values(content, item, (*location, index), depth + 1)
    elif isinstance(value, int) and not isinstance(value, bool):
        if len(str(value)) > MAX_INTEGER_DIGITS or not -(2**63) <= value < 2**63:
            raise content.error(
                location,
                f"an integer of {len(str(value))} characters (TOML integers are 64-bit; model files allow at most "
                f"{MAX_INTEGER_DIGITS} characters).",
            )


def _read_yaml(path: Path, text: str) -> FileContent:
    try:
        loader = _RefusingLoader(text)  # PyYAML's reader refuses non-printable characters here
    except yaml.YAMLError as exc:
        raise ModelFileError(f"{path}: not valid YAML: {exc}.") from None
    try:
        node = loader.get_single_node()
        if node is None:
            raise ModelFileError(f"{path}: the file is empty; a model file is a mapping of keys (see docs).")
        lines: dict[tuple, int] = {}
        _collect_lines(path, node, (), lines)
        data = loader.construct_document(node)
    except ModelFileError:
        raise
    except _Refused as exc:
        raise ModelFileError(f"{path}, line {exc.mark.line + 1}: {exc.message}") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = f", line {mark.line + 1}" if mark is not None else ""
        raise ModelFileError(f"{path}{line}: not valid YAML: {exc.problem or exc.context}.") from None
    except (yaml.YAMLError, ValueError, OverflowError) as exc:  # int("1" * 5000) in the constructor, ...
        raise ModelFileError(f"{path}: a value cannot be read: {exc}.") from None
    finally:
        loader.dispose()
    return FileContent(path, data, lines)


def _collect_lines(path: Path, node, location: tuple, lines: dict) -> None:
    """The line of every key and list item under ``node``; duplicate and non-text keys are refused."""
    lines.setdefault(location, node.start_mark.line + 1)
    if isinstance(node, yaml.SequenceNode):
        for index, item in enumerate(node.value):
            _collect_lines(path, item, (*location, index), lines)
    elif isinstance(node, yaml.MappingNode):
        seen: set[str] = set()
        for key, value in node.value:
            where = f"{path}, line {key.start_mark.line + 1}"
            if not isinstance(key, yaml.ScalarNode) or key.tag != "tag:yaml.org,2002:str":
                raise ModelFileError(
                    f"{where}: keys must be plain text, got {key.value!r}, which YAML reads as "
                    f'{key.tag.rsplit(":", 1)[-1]}; write it in quotes ("{key.value}":) if it is a name.'
                )
            if key.value in seen:
                raise ModelFileError(f"{where}: the key '{key.value}' appears twice; give each key once.")
            seen.add(key.value)
            lines[(*location, key.value)] = key.start_mark.line + 1
            _collect_lines(path, value, (*location, key.value), lines)
