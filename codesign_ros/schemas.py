"""The JSON Schemas in msg_schemas/, found in the source tree or the installed share folder."""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import jsonschema


def _schema_dirs():
    here = Path(__file__).resolve().parent
    yield here.parent / "msg_schemas"               # source tree / editable install
    try:
        from ament_index_python.packages import get_package_share_directory
        yield Path(get_package_share_directory("codesign_ros")) / "msg_schemas"
    except Exception:  # noqa: BLE001 - not installed in an ament prefix
        return


@lru_cache(maxsize=None)
def load_schema(name: str) -> dict:
    for d in _schema_dirs():
        path = d / f"{name}.schema.json"
        if path.is_file():
            return json.loads(path.read_text())
    raise FileNotFoundError(f"no schema {name!r} in msg_schemas/")


def validate(name: str, payload) -> None:
    """Raise jsonschema.ValidationError when ``payload`` does not match schema ``name``."""
    jsonschema.validate(payload, load_schema(name))
