"""The options' JSON schemas, as the service documents them, packaged with the SDK.

``options.schema.json`` holds the ``FractureOptions`` schema of ``openapi/openapi.json`` and every
schema it refers to (and ``SavedPattern``'s, where the document has it): the descriptions,
defaults and bounds of the engine's one options model, which the command line turns into its
``submit`` flags and help without a round trip to a service. It is generated, never edited:

    python -m fracture_client._schema openapi/openapi.json

(``tests/client/test_client_cli_flags.py`` fails when it is stale.)
"""

from __future__ import annotations

import json
import sys
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = ["ROOTS", "extract", "load"]

FILENAME = "options.schema.json"
#: the schemas the file is built from; everything they refer to comes along
ROOTS = ("FractureOptions", "SavedPattern")
_REF = "#/components/schemas/"


def extract(openapi: dict[str, Any]) -> dict[str, Any]:
    """The ``ROOTS`` schemas of an OpenAPI document and those they refer to, by name (names sorted,
    each schema as the document has it: its properties in the model's order)."""
    components: dict[str, Any] = openapi["components"]["schemas"]
    found: dict[str, Any] = {}
    todo = [name for name in ROOTS if name in components]
    while todo:
        name = todo.pop()
        if name in found:
            continue
        found[name] = components[name]
        todo += [ref[len(_REF) :] for ref in _refs(components[name]) if ref.startswith(_REF)]
    return {name: found[name] for name in sorted(found)}


def _refs(node: Any) -> list[str]:
    if isinstance(node, dict):
        own = [node["$ref"]] if isinstance(node.get("$ref"), str) else []
        return own + [r for value in node.values() for r in _refs(value)]
    if isinstance(node, list):
        return [r for value in node for r in _refs(value)]
    return []


def render(openapi: dict[str, Any]) -> str:
    return json.dumps(extract(openapi), indent=1, ensure_ascii=False) + "\n"


@cache
def load() -> dict[str, Any]:
    """The packaged schemas, by name."""
    text = resources.files(__package__).joinpath(FILENAME).read_text(encoding="utf-8")
    return dict(json.loads(text))


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m fracture_client._schema OPENAPI.json", file=sys.stderr)
        return 2
    target = Path(__file__).with_name(FILENAME)
    target.write_text(render(json.loads(Path(args[0]).read_text(encoding="utf-8"))), encoding="utf-8")
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
