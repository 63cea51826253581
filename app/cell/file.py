"""Reading a cell file (JSON, or TOML by its .toml suffix) into a `Cell`, or refusing it with the
line and the field at fault.

JSON's decoder gives the line of a syntax error; for a bad field the text is walked once more
(`_json_lines`, relying on the text being valid JSON by then) to find the line of every key and
list item. TOML's decoder names its own line; its fields are found by scanning for the
`[[obstacles]]` headers and `key =` lines.
"""

from __future__ import annotations

import bisect
import json
import math
import re
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import numpy as np

from app.cell.model import KINDS, Box, Cell, CellError, Cylinder, Plane, Sphere

SHIPPED = resources.files("app") / "cells"
FieldPath = tuple[str | int, ...]


def shipped_cells() -> list[str]:
    """The names `load_cell` resolves without a path (app/cells/*.json)."""
    return sorted(p.name.removesuffix(".json") for p in SHIPPED.iterdir() if p.name.endswith(".json"))


def load_cell(name_or_path: str | Path) -> Cell:
    """A shipped cell by its name (`vessel`), or a cell file by its path."""
    text_name = str(name_or_path)
    if text_name in shipped_cells():
        source = SHIPPED / f"{text_name}.json"
        return parse_cell(source.read_text(), f"cell {text_name!r}", toml=False)
    path = Path(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CellError(f"cannot read cell file {path}: {exc.strerror} "
                        f"(shipped cells: {', '.join(shipped_cells())})") from exc
    except UnicodeDecodeError as exc:
        raise CellError(f"cell file {path} is not UTF-8 text (byte {exc.start})") from exc
    return parse_cell(text, f"cell file {path}", toml=path.suffix == ".toml")


def parse_cell(text: str, source: str = "cell", toml: bool = False) -> Cell:
    """Validate a cell file's text; every error names `source`, the line and the field."""
    try:
        return _parse(text, source, toml)
    except RecursionError:
        raise CellError(f"{source}: nested too deeply to be a cell file") from None


def _parse(text: str, source: str, toml: bool) -> Cell:
    if toml:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise CellError(f"{source}: not valid TOML: {exc}") from exc
        lines = _toml_lines(text)
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CellError(f"{source} line {exc.lineno}: not valid JSON "
                            f"({exc.msg}, column {exc.colno})") from exc
        lines = _json_lines(text)
    return _Reader(source, lines).cell(data)


class _Reader:
    """Builds the cell, raising CellError at the first bad field with its line."""

    def __init__(self, source: str, lines: dict[FieldPath, int]) -> None:
        self.source = source
        self.lines = lines

    def fail(self, path: FieldPath, message: str) -> CellError:
        line = next((self.lines[path[:n]] for n in range(len(path), -1, -1) if path[:n] in self.lines), 1)
        where = "".join(f"[{p}]" if isinstance(p, int) else (f".{p}" if i else p)
                        for i, p in enumerate(path))
        return CellError(f"{self.source} line {line}: {where or 'the file'}: {message}")

    def cell(self, data: object) -> Cell:
        if not isinstance(data, dict):
            raise self.fail((), "must hold an object with 'obstacles'")
        unknown = sorted(set(data) - {"name", "obstacles"})
        if unknown:
            raise self.fail((unknown[0],), "unknown field (a cell has 'name' and 'obstacles')")
        name = data.get("name", "cell")
        if not isinstance(name, str) or not name:
            raise self.fail(("name",), "must be a non-empty string")
        rows = data.get("obstacles")
        if not isinstance(rows, list):
            raise self.fail(("obstacles",), "must be a list of obstacles")
        obstacles = [self.obstacle(row, ("obstacles", i)) for i, row in enumerate(rows)]
        seen: set[str] = set()
        for i, obstacle in enumerate(obstacles):
            if obstacle.name in seen:
                raise self.fail(("obstacles", i, "name"), f"{obstacle.name!r} is used twice")
            seen.add(obstacle.name)
        return Cell(name, tuple(obstacles))

    def obstacle(self, row: object, path: FieldPath) -> Box | Sphere | Cylinder | Plane:
        if not isinstance(row, dict):
            raise self.fail(path, "must be an object with 'name' and 'kind'")
        name = row.get("name")
        if not isinstance(name, str) or not name:
            raise self.fail((*path, "name"), "must be a non-empty string")
        kind = row.get("kind")
        if kind not in KINDS:
            raise self.fail((*path, "kind"), f"must be one of {', '.join(KINDS)}, got {kind!r}")
        fields = FIELDS[kind]
        for key in row:
            if key not in ("name", "kind") and key not in fields:
                raise self.fail((*path, key), f"unknown field for a {kind} "
                                              f"(it has {', '.join(fields)})")
        values = {}
        for key, (check, default) in fields.items():
            if key not in row and default is None:
                raise self.fail(path, f"{kind} {name!r} needs {key!r}")
            try:
                values[key] = check(row[key]) if key in row else default
            except ValueError as exc:
                raise self.fail((*path, key), f"{exc}, got {row[key]!r}") from None
        return CLASSES[kind](name=name, **values)


def _number(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError("must be a finite number")
    return float(value)


def _positive(value: object) -> float:
    if _number(value) <= 0:
        raise ValueError("must be positive")
    return float(value)


def _vector(value: object) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise ValueError("must be 3 numbers")
    try:
        x, y, z = (_number(v) for v in value)
    except ValueError:
        raise ValueError("must be 3 finite numbers") from None
    return x, y, z


def _size(value: object) -> tuple[float, float, float]:
    size = _vector(value)
    if min(size) <= 0:
        raise ValueError("must be 3 positive numbers")
    return size


def _direction(value: object) -> tuple[float, float, float]:
    v = np.array(_vector(value))
    norm = float(np.linalg.norm(v))
    if norm < 1e-9:
        raise ValueError("must not be zero")
    x, y, z = (float(c) for c in v / norm)
    return x, y, z


ZERO = (0.0, 0.0, 0.0)
# Per kind: field -> (check, default; None when the field is required).
FIELDS: dict[str, dict[str, tuple[Callable[[object], object], object]]] = {
    "box": {"center": (_vector, None), "size": (_size, None), "rpy": (_vector, ZERO)},
    "sphere": {"center": (_vector, None), "radius": (_positive, None)},
    "cylinder": {"center": (_vector, None), "radius": (_positive, None),
                 "length": (_positive, None), "rpy": (_vector, ZERO)},
    "plane": {"point": (_vector, None), "normal": (_direction, None)},
}
CLASSES = {"box": Box, "sphere": Sphere, "cylinder": Cylinder, "plane": Plane}


def _json_lines(text: str) -> dict[FieldPath, int]:
    """The line of every key and list item of a valid JSON text, by its path."""
    newlines = [m.start() for m in re.finditer("\n", text)]
    decoder = json.JSONDecoder()
    blank = re.compile(r"\s*")
    lines: dict[FieldPath, int] = {}

    def skip(i: int) -> int:
        return blank.match(text, i).end()

    def line(i: int) -> int:
        return bisect.bisect_right(newlines, i) + 1

    def walk(i: int, path: FieldPath) -> int:
        i = skip(i)
        lines.setdefault(path, line(i))
        opener = text[i]
        if opener not in "{[":
            return decoder.raw_decode(text, i)[1]
        closer, i, index = ("}" if opener == "{" else "]"), skip(i + 1), 0
        while text[i] != closer:
            if opener == "{":
                key, end = decoder.raw_decode(text, i)
                lines[(*path, key)] = line(i)
                i = walk(skip(end) + 1, (*path, key))
            else:
                i = walk(i, (*path, index))
                index += 1
            i = skip(i)
            if text[i] == ",":
                i = skip(i + 1)
        return i + 1

    walk(0, ())
    return lines


def _toml_lines(text: str) -> dict[FieldPath, int]:
    """The line of each `[[obstacles]]` table and of each `key =` in it (and at the top)."""
    header = re.compile(r"\[\[\s*obstacles\s*\]\]\s*(#.*)?")
    key = re.compile(r"([A-Za-z0-9_-]+)\s*=")
    lines: dict[FieldPath, int] = {}
    section: FieldPath = ()
    count = 0
    for number, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.strip()
        if header.fullmatch(stripped):
            lines.setdefault(("obstacles",), number)
            section = ("obstacles", count)
            lines[section] = number
            count += 1
        elif stripped.startswith("["):
            section = ("?",)
        elif match := key.match(stripped):
            lines.setdefault((*section, match.group(1)), number)
    return lines
