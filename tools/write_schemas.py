"""Write the JSON Schemas of the file formats into ``schemas/`` (``make schemas``).

The committed files are generated from the pydantic models; ``tests/test_schemas.py``
fails when they drift from the models, so a change of a model comes with its schema.
"""

from __future__ import annotations

import json
from pathlib import Path

from flexinspect.cli import SCHEMAS, json_schema

ROOT = Path(__file__).resolve().parent.parent


def render(name: str) -> str:
    return json.dumps(json_schema(name), indent=2, sort_keys=True) + "\n"


def main() -> None:
    out = ROOT / "schemas"
    out.mkdir(exist_ok=True)
    for name in SCHEMAS:
        path = out / f"{name}.json"
        path.write_text(render(name))
        print(f"wrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
