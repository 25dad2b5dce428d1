"""What crosses the wire, without ROS: JSON payloads checked against msg_schemas/, and
safetensors weight blobs with a sha256 of their tensor data in the header metadata.

Every decoder raises WireError with a specific message; the nodes log it and drop the message.
"""
from __future__ import annotations

import json

import jsonschema

from .schemas import load_schema
from .weights import WeightsError, data_sha256, read_metadata

DEFAULT_MAX_BLOB = 16 * 1024 * 1024


class WireError(ValueError):
    """A message that is malformed, violates its schema, or fails its checksum."""


def encode_json(schema: str, payload: dict) -> str:
    try:
        jsonschema.validate(payload, load_schema(schema))
    except jsonschema.ValidationError as exc:  # our own bug: say so loudly
        raise WireError(f"refusing to send an invalid {schema}: {exc.message}") from exc
    return json.dumps(payload, sort_keys=True)


def decode_json(schema: str, text: str) -> dict:
    try:
        payload = json.loads(text)
    except (json.JSONDecodeError, TypeError) as exc:
        raise WireError(f"{schema}: not JSON ({exc})") from exc
    try:
        jsonschema.validate(payload, load_schema(schema))
    except jsonschema.ValidationError as exc:
        where = "/".join(str(p) for p in exc.absolute_path) or "(top)"
        raise WireError(f"{schema}: schema violation at {where}: {exc.message}") from exc
    return payload


def check_blob(blob: bytes, max_bytes: int = DEFAULT_MAX_BLOB,
               meta_schema: str | None = None) -> dict:
    """Size, header and checksum of a weight blob; returns its metadata."""
    if len(blob) > max_bytes:
        raise WireError(f"weight blob of {len(blob)} bytes exceeds the limit of {max_bytes}")
    try:
        meta = read_metadata(blob)
    except WeightsError as exc:
        raise WireError(str(exc)) from exc
    if meta_schema is not None:
        try:
            jsonschema.validate(meta, load_schema(meta_schema))
        except jsonschema.ValidationError as exc:
            raise WireError(f"{meta_schema}: {exc.message}") from exc
    want = meta.get("sha256")
    if want is None:
        raise WireError("weight blob carries no sha256")
    got = data_sha256(blob)
    if got != want:
        raise WireError(f"weight blob sha256 mismatch (header {want[:12]}..., data {got[:12]}...)")
    return meta
