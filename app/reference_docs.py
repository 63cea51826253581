"""The reference pages in docs/ that are generated from the code, so they cannot drift from it:
the settings table (app/config.py's `Settings`, with each setting's `serve` flag), the teleop
protocol's messages (app/wire/teleop.py's `json_schema`) and the status table
(app/wire/statuses.py). `python -m app docs` rewrites them; `python -m app docs --check` fails
naming each stale file.

A page is prose written by hand around generated blocks, each between
`<!-- generated: NAME -->` and `<!-- end generated: NAME -->`; only the blocks are rewritten.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Callable
from pathlib import Path

from pydantic import BaseModel

from app.errors import DpsoError

DOCS_DIR = Path(__file__).resolve().parents[1] / "docs"
COMMAND = "python -m app docs"


class DocsError(DpsoError):
    """A page or block that cannot be generated (missing file, missing markers)."""


# ----- the settings table ------------------------------------------------------------------------
def _flags() -> dict[str, str]:
    """Setting name -> its `serve` flag, read from the command line parser itself."""
    from app.__main__ import build_parser

    commands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    serve = commands.choices["serve"]
    return {a.dest: a.option_strings[0] for a in serve._actions
            if a.option_strings and a.dest not in ("help", "config")}


def _shown(default: object) -> str:
    if default is None:
        return "none"
    return json.dumps(default.as_posix() if isinstance(default, Path) else default)


def _setting_rows(model: type[BaseModel], prefix: str, flags: dict[str, str]) -> list[str]:
    rows = []
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        kind = field.annotation
        if isinstance(kind, type) and issubclass(kind, BaseModel):
            rows += _setting_rows(kind, key + ".", flags)
            continue
        sources = f"`DPSO_{key.replace('.', '__').upper()}`"
        if key in flags:
            sources += f", `{flags[key]}`"
        default = field.get_default(call_default_factory=True)
        rows.append(f"| `{key}` | {sources} | `{_shown(default)}` | {field.description} |")
    return rows


def settings_table() -> str:
    from app.config import Settings

    return "\n".join(["| setting (TOML key) | environment variable, flag | default | what |",
                      "|---|---|---|---|", *_setting_rows(Settings, "", _flags())])


# ----- the protocol ------------------------------------------------------------------------------
def _type_of(schema: dict) -> str:
    """A JSON Schema type in a few characters: `number`, `"rate" | "absolute"`, `Button[]`."""
    if "$ref" in schema:
        return schema["$ref"].rsplit("/", 1)[-1]
    if "const" in schema:
        return json.dumps(schema["const"])
    if "enum" in schema:
        return " \\| ".join(json.dumps(v) for v in schema["enum"])
    for key in ("anyOf", "oneOf"):
        if key in schema:
            return " \\| ".join(_type_of(s) for s in schema[key])
    kind = schema.get("type", "any")
    if kind == "array":
        items = _type_of(schema.get("items", {}))
        return f"({items})[]" if "|" in items else f"{items}[]"
    if kind == "object" and isinstance(schema.get("additionalProperties"), dict):
        return f"{{string: {_type_of(schema['additionalProperties'])}}}"
    return str(kind)


def _message_tables(schema: dict) -> list[str]:
    out = []
    for name, model in sorted(schema.get("$defs", {}).items()):
        props = model.get("properties")
        if not props:
            out += [f"**{name}**: {_type_of(model)}", ""]
            continue
        required = set(model.get("required", ()))
        out += [f"**{name}**" + (f": {model['description']}" if model.get("description") else ""),
                "", "| field | type | required | what |", "|---|---|---|---|"]
        for field, spec in props.items():
            what = " ".join(spec.get("description", "").split()).replace("|", "\\|")
            out.append(f"| `{field}` | {_type_of(spec)} | {'yes' if field in required else 'no'}"
                       f" | {what} |")
        out.append("")
    return out


def protocol_messages() -> str:
    from app.wire.teleop import json_schema

    schema = json_schema()
    out = ["### Client to server", "", *_message_tables(schema["client_to_server"]),
           "### Server to client", "", *_message_tables(schema["server_to_client"])]
    return "\n".join(out).rstrip()


def status_table() -> str:
    from app.wire.statuses import MOVING, PLAIN, STATUSES

    out = ["| status (precedence order) | level | label | the arm follows the operator | "
           "what the dashboard tells visitors |", "|---|---|---|---|---|"]
    out += [f"| `{name}` | {level} | {label} | {'yes' if name in MOVING else 'no'} | "
            f"{PLAIN[name]} |" for name, (level, label) in STATUSES.items()]
    return "\n".join(out)


def error_codes() -> str:
    from app.wire.teleop import ErrorCode

    return ", ".join(f"`{code.value}`" for code in ErrorCode)


# ----- pages -------------------------------------------------------------------------------------
BLOCKS: dict[str, dict[str, Callable[[], str]]] = {
    "settings.md": {"settings": settings_table},
    "protocol.md": {"statuses": status_table, "error-codes": error_codes,
                    "messages": protocol_messages},
}


def _render(text: str, page: Path, blocks: dict[str, Callable[[], str]]) -> str:
    for name, make in blocks.items():
        pattern = re.compile(rf"(<!-- generated: {name} -->\n)(?:.*?\n)?(<!-- end generated: {name} -->)",
                             re.DOTALL)
        if not pattern.search(text):
            raise DocsError(f"{page} has no block '{name}': it needs the lines "
                            f"<!-- generated: {name} --> and <!-- end generated: {name} -->")
        body = make()
        text = pattern.sub(lambda m, b=body: m.group(1) + b + "\n" + m.group(2), text, count=1)
    return text


def _pages(docs: Path) -> dict[Path, tuple[str, str]]:
    """Each generated page -> (its text now, its text generated)."""
    out = {}
    for page, blocks in BLOCKS.items():
        path = docs / page
        if not path.is_file():
            raise DocsError(f"{path} is missing: the reference pages live in the repository's docs/")
        now = path.read_text()
        out[path] = (now, _render(now, path, blocks))
    return out


def write(docs: Path = DOCS_DIR) -> list[Path]:
    """Regenerate every block; returns the files that changed."""
    changed = []
    for path, (now, generated) in _pages(docs).items():
        if generated != now:
            path.write_text(generated)
            changed.append(path)
    return changed


def stale(docs: Path = DOCS_DIR) -> list[Path]:
    """The pages whose generated blocks differ from what the code generates now."""
    return [path for path, (now, generated) in _pages(docs).items() if generated != now]
