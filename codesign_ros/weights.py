"""Actor-critic weights as safetensors: bytes for the wire, files for the run folder.

The safetensors header carries what is needed to rebuild the model (method, task, body, policy
config) plus any caller metadata; loading never unpickles anything.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json

from safetensors import SafetensorError
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from .fsutil import atomic_write_bytes
from .morphology import Body
from .policies import ActorCritic, PolicyConfig, make_actor_critic

FORMAT = "codesign_ros.actor_critic/1"


class WeightsError(ValueError):
    """A weight blob that is not a valid codesign_ros actor-critic."""


def to_bytes(model: ActorCritic, metadata: dict[str, str] | None = None) -> bytes:
    meta = {
        "format": FORMAT,
        "method": model.method,
        "task": model.task,
        "body": model.body.key,
        "policy_config": json.dumps(dataclasses.asdict(model.config)),
    }
    meta.update({k: str(v) for k, v in (metadata or {}).items()})
    tensors = {k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    # the data section does not depend on the header, so its checksum can go into the header
    meta["sha256"] = data_sha256(st_save(tensors, metadata=meta))
    return st_save(tensors, metadata=meta)


def data_section(blob: bytes) -> bytes:
    """Return a safetensors blob's data section: the tensors' bytes, all after the header."""
    n = int.from_bytes(blob[:8], "little")
    return blob[8 + n:]


def data_sha256(blob: bytes) -> str:
    """sha256 of a safetensors blob's data section (all after the header)."""
    return hashlib.sha256(data_section(blob)).hexdigest()


def read_metadata(data: bytes, what: str = "weight blob") -> dict[str, str]:
    """Return the safetensors header's metadata, without loading the tensors."""
    if len(data) < 8:
        raise WeightsError(f"{what} too short for a safetensors header")
    n = int.from_bytes(data[:8], "little")
    if n <= 0 or 8 + n > len(data):
        raise WeightsError(f"{what} has a corrupt safetensors header length")
    try:
        header = json.loads(data[8:8 + n])
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise WeightsError(f"{what} header is not JSON: {exc}") from exc
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict):
        raise WeightsError(f"{what} carries no metadata")
    return meta


def from_bytes(data: bytes) -> ActorCritic:
    """Rebuild the actor-critic a blob of ``to_bytes`` describes (checksum verified)."""
    meta = read_metadata(data)
    if "sha256" in meta and meta["sha256"] != data_sha256(data):
        raise WeightsError("weight blob sha256 does not match its tensor data")
    if meta.get("format") != FORMAT:
        raise WeightsError(f"unknown weight format {meta.get('format')!r}, expected {FORMAT}")
    try:
        cfg = json.loads(meta["policy_config"])
        cfg["hidden"] = tuple(cfg["hidden"])
        config = PolicyConfig(**cfg)
        model = make_actor_critic(meta["method"], Body.from_key(meta["body"]), meta["task"],
                                  config)
        tensors = st_load(data)
        model.load_state_dict(tensors, strict=True)
    except (KeyError, TypeError, RuntimeError, ValueError, SafetensorError) as exc:
        raise WeightsError(f"weight blob does not describe a valid actor-critic: {exc}") from exc
    return model


def save(model: ActorCritic, path, metadata: dict[str, str] | None = None) -> None:
    atomic_write_bytes(path, to_bytes(model, metadata))


def load(path) -> ActorCritic:
    with open(path, "rb") as fh:
        return from_bytes(fh.read())
