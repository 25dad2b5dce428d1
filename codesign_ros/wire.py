"""What crosses the wire, without ROS: JSON payloads, weight blobs and tensor messages.

JSON payloads are checked against msg_schemas/; safetensors weight blobs carry a sha256 of their
tensor data in the header metadata; tensor messages are safetensors whose header carries a JSON
document checked against a schema.

Every decoder raises WireError with a specific message; the nodes log it and drop the message.
"""
from __future__ import annotations

import json
import numbers
import re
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


# ---- a fast path for the valid messages ---------------------------------------------------------
# jsonschema takes 50-150 us for a heartbeat and tens of ms for a population of 600 robots; every
# message the manager takes or sends is checked. So each schema is also compiled into a plain
# function that says True only for payloads it can see are valid: plain JSON types, the keywords
# below. Whatever it does not say True for (a violation, or anything unusual: a float where an
# integer is wanted, a keyword it does not know) is decided by jsonschema as before, with its
# error message; so every payload is accepted or refused exactly as jsonschema decides.
_ANNOTATIONS = {"$schema", "$id", "title", "description"}
_STRICT_TYPES = {"string": (str,), "integer": (int,), "number": (int, float),
                 "boolean": (bool,), "null": (type(None),), "object": (dict,), "array": (list,)}


def _is_number(x) -> bool:
    return type(x) in (int, float)


def _compile(schema):
    """Return f(payload) -> bool, True only if ``payload`` is valid; None: no fast path."""
    if not isinstance(schema, dict) or schema.get("additionalProperties", False) not in \
            (True, False) and not isinstance(schema.get("additionalProperties"), dict):
        return None
    checks = []
    for key, value in schema.items():
        if key in _ANNOTATIONS:
            continue
        if key == "type":
            names = [value] if isinstance(value, str) else value
            if not isinstance(names, list) or not all(n in _STRICT_TYPES for n in names):
                return None
            types = tuple({t for n in names for t in _STRICT_TYPES[n]})
            checks.append(lambda x, types=types: type(x) in types)  # no bool for integers
        elif key == "const":
            if type(value) is not str:
                return None
            checks.append(lambda x, c=value: type(x) is str and x == c)
        elif key == "enum":
            if not all(type(v) is str for v in value):
                return None
            checks.append(lambda x, e=frozenset(value): type(x) is str and x in e)
        elif key in ("minLength", "maxLength"):
            lo, hi = (value, float("inf")) if key == "minLength" else (0, value)
            checks.append(lambda x, lo=lo, hi=hi: not isinstance(x, str) or lo <= len(x) <= hi)
        elif key == "pattern":
            rx = re.compile(value)  # jsonschema: re.search(pattern, instance)
            checks.append(lambda x, rx=rx: not isinstance(x, str) or rx.search(x) is not None)
        elif key in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"):
            if not _is_number(value):
                return None
            test = {"minimum": lambda x, v: x >= v, "maximum": lambda x, v: x <= v,
                    "exclusiveMinimum": lambda x, v: x > v,
                    "exclusiveMaximum": lambda x, v: x < v}[key]
            # a bool is no number to jsonschema; any other number type: the slow path
            checks.append(lambda x, v=value, test=test: type(x) is bool or
                          (test(x, v) if _is_number(x) else
                           not isinstance(x, numbers.Number)))
        elif key in ("minItems", "maxItems"):
            lo, hi = (value, float("inf")) if key == "minItems" else (0, value)
            checks.append(lambda x, lo=lo, hi=hi: not isinstance(x, list) or lo <= len(x) <= hi)
        elif key == "items":
            item = _compile(value)
            if item is None:
                return None
            checks.append(lambda x, item=item: not isinstance(x, list) or all(map(item, x)))
        elif key == "required":
            checks.append(lambda x, r=tuple(value): not isinstance(x, dict) or
                          all(k in x for k in r))
        elif key == "properties":
            props = {}
            for name, sub in value.items():
                props[name] = _compile(sub)
                if props[name] is None:
                    return None
            extra = schema.get("additionalProperties", True)
            other = _compile(extra) if isinstance(extra, dict) else None
            if isinstance(extra, dict) and other is None:
                return None

            def check_props(x, props=props, extra=extra, other=other):
                if not isinstance(x, dict):
                    return True
                for k, v in x.items():
                    f = props.get(k)
                    if f is not None:
                        if not f(v):
                            return False
                    elif extra is False or (other is not None and not other(v)):
                        return False
                return True
            checks.append(check_props)
        elif key == "additionalProperties":
            if "properties" not in schema and value is not True:
                return None  # only with properties (checked there)
        else:
            return None  # a keyword this fast path does not know: jsonschema alone
    return lambda x: all(check(x) for check in checks)


@lru_cache(maxsize=None)
def _fast(schema: str):
    return _compile(load_schema(schema))


def _check(schema: str, payload) -> None:
    fast = _fast(schema)
    if fast is not None and fast(payload):
        return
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
