"""``python -m service.openapi``: write ``openapi/openapi.json`` from the app."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any

OUTPUT = Path(__file__).resolve().parent.parent / "openapi" / "openapi.json"


def build() -> dict[str, Any]:
    from .config import Settings
    from .main import create_app

    with tempfile.TemporaryDirectory() as tmp:
        # the document depends on no setting; defaults only, nothing is started
        app = create_app(Settings(data_dir=Path(tmp), _env_file=None))  # type: ignore[call-arg]
        return app.openapi()


def render() -> str:
    return json.dumps(build(), indent=2, sort_keys=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    target = Path(args[0]) if args else OUTPUT
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(render())
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
