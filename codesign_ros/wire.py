"""What crosses the wire, without ROS: JSON payloads, weight blobs and tensor messages.

JSON payloads are checked against msg_schemas/; safetensors weight blobs carry a sha256 of their
tensor data in the header metadata; tensor messages are safetensors whose header carries a JSON
document checked against a schema.

Every decoder raises WireError with a specific message; the nodes log it and drop the message.
"""
from __future__ import annotations

import json
from functools import lru_cache

import jsonschema
import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

from .schemas import load_schema
from .weights import WeightsError, data_sha256, read_metadata

DEFAULT_MAX_BLOB = 16 * 1024 * 1024


class WireError(ValueError):
    """A message that is malformed, violates its schema, or fails its checksum."""


@lru_cache(maxsize=None)
def _validator(schema: str):
    cls = jsonschema.validators.validator_for(load_schema(schema))
    return cls(load_schema(schema))


def _check(schema: str, payload) -> None:
    error = jsonschema.exceptions.best_match(_validator(schema).iter_errors(payload))
    if error is not None:
        raise error


def encode_json(schema: str, payload: dict) -> str:
    try:
        _check(schema, payload)
    except jsonschema.ValidationError as exc:  # our own bug: say so loudly
        raise WireError(f"refusing to send an invalid {schema}: {exc.message}") from exc
    return json.dumps(payload, sort_keys=True)


def decode_json(schema: str, text: str) -> dict:
    try:
        payload = json.loads(text)
    except (json.JSONDecodeError, TypeError) as exc:
        raise WireError(f"{schema}: not JSON ({exc})") from exc
    try:
        _check(schema, payload)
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
            _check(meta_schema, meta)
        except jsonschema.ValidationError as exc:
            raise WireError(f"{meta_schema}: {exc.message}") from exc
    want = meta.get("sha256")
    if want is None:
        raise WireError("weight blob carries no sha256")
    got = data_sha256(blob)
    if got != want:
        raise WireError(f"weight blob sha256 mismatch (header {want[:12]}..., data {got[:12]}...)")
    return meta


def encode_tensors(schema: str, header: dict, tensors: dict[str, np.ndarray]) -> bytes:
    """Encode a tensor message of ``header`` and ``tensors``.

    The message is safetensors bytes whose metadata 'json' is ``header`` (validated).
    """
    return st_save({k: np.ascontiguousarray(v) for k, v in tensors.items()},
                   metadata={"json": encode_json(schema, header)})


def decode_tensors(schema: str, blob: bytes,
                   max_bytes: int = DEFAULT_MAX_BLOB) -> tuple[dict, dict[str, np.ndarray]]:
    """(header, tensors) of a tensor message; WireError when it is not one."""
    if len(blob) > max_bytes:
        raise WireError(f"{schema}: message of {len(blob)} bytes exceeds the limit of {max_bytes}")
    try:
        meta = read_metadata(blob, "message")
    except WeightsError as exc:
        raise WireError(f"{schema}: {exc}") from exc
    if "json" not in meta:
        raise WireError(f"{schema}: safetensors metadata has no 'json' header")
    header = decode_json(schema, meta["json"])
    try:
        tensors = st_load(blob)
    except (SafetensorError, ValueError) as exc:
        raise WireError(f"{schema}: corrupt tensor data ({exc})") from exc
    return header, tensors
