"""Weight checkpoints as data, never code: safetensors files with the metadata in their header.

A checkpoint that arrives over a topic or a file is untrusted until checked, in this order:
SHA-256 of the raw bytes (when the sender's digest is known), HMAC-SHA256 signature (required when
a key is configured), safetensors header sanity (anything else, pickles included, is refused
before any parsing beyond the 8-byte length prefix), metadata (format, architecture, class count)
and finally tensor names and shapes against the model. `torch.load` is never used.

Header metadata keys (all strings, as safetensors requires): format, architecture, num_classes,
version, task_id, training_step, metrics (a JSON object).

Optimizer state for resuming training lives in a second safetensors file beside the weights
(`<name>.optim.safetensors`): its tensors flattened as `state.<param index>.<key>`, the rest
(param groups, scalars, caller extras such as the LR scheduler state) as JSON in the header.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

#: The pre-trained network the project ships (README, "The shipped checkpoint"): every node, tool
#: and test that needs "the default weights" takes them from here (defined in clseg_core.common.paths).
from clseg_core.common.files import atomic_write
from clseg_core.common.paths import SHIPPED_CHECKPOINT  # noqa: F401  (re-exported)

FORMAT = "clseg-weights/1"
OPTIM_FORMAT = "clseg-optimizer/1"
MAX_HEADER_BYTES = 16 * 1024 * 1024  # a Fast-SCNN header is ~30 kB; anything huge is not ours
_DTYPE_BYTES = {"F64": 8, "F32": 4, "F16": 2, "BF16": 2, "I64": 8, "I32": 4, "I16": 2, "I8": 1, "U8": 1,
                "BOOL": 1, "U16": 2, "U32": 4, "U64": 8, "F8_E4M3": 1, "F8_E5M2": 1}


class CheckpointError(ValueError):
    """A checkpoint is refused; the message says what is wrong and what to do."""


@dataclass
class CheckpointMeta:
    """What a checkpoint says about itself. `version` is the weights version (increases with every
    checkpoint a trainer publishes); `task_id` the last task trained on; `training_step` the
    optimizer steps so far; `metrics` e.g. {"val_acc": 0.61}."""

    architecture: str
    num_classes: int
    version: int = 0
    task_id: int = 0
    training_step: int = 0
    metrics: dict[str, Any] = field(default_factory=dict)

    def to_header(self) -> dict[str, str]:
        return {"format": FORMAT, "architecture": self.architecture, "num_classes": str(self.num_classes),
                "version": str(self.version), "task_id": str(self.task_id),
                "training_step": str(self.training_step), "metrics": json.dumps(self.metrics, sort_keys=True)}

    @classmethod
    def from_header(cls, header: Mapping[str, str]) -> "CheckpointMeta":
        if header.get("format") != FORMAT:
            raise CheckpointError(f"checkpoint metadata format is {header.get('format')!r}, expected {FORMAT!r}: "
                                  "not a clseg weights checkpoint; write it with clseg_core.learning.checkpoint.save_checkpoint")
        try:
            return cls(architecture=header["architecture"], num_classes=int(header["num_classes"]),
                       version=int(header["version"]), task_id=int(header["task_id"]),
                       training_step=int(header["training_step"]), metrics=json.loads(header["metrics"]))
        except (KeyError, ValueError, TypeError) as exc:
            raise CheckpointError(f"checkpoint metadata is incomplete or malformed ({exc!r}); "
                                  "re-export the checkpoint with save_checkpoint") from exc


def _as_meta(meta: CheckpointMeta | Mapping[str, Any]) -> CheckpointMeta:
    return meta if isinstance(meta, CheckpointMeta) else CheckpointMeta(**dict(meta))


def _tensors_for_saving(state_dict: Mapping[str, torch.Tensor], fp16: bool) -> dict[str, torch.Tensor]:
    out = {}
    for name, t in state_dict.items():
        if not isinstance(t, torch.Tensor):
            raise CheckpointError(f"state_dict entry {name!r} is a {type(t).__name__}, not a tensor")
        t = t.detach().cpu()
        if fp16 and t.is_floating_point():
            t = t.to(torch.float16)
        out[name] = t.contiguous().clone()  # clone: safetensors refuses shared storage
    return out


def checkpoint_bytes(state_dict: Mapping[str, torch.Tensor], meta: CheckpointMeta | Mapping[str, Any],
                     fp16: bool = False) -> bytes:
    """The safetensors bytes of a weights checkpoint; fp16=True halves floating tensors (the shipped
    checkpoint; integer buffers such as BN counters stay as they are)."""
    return st_save(_tensors_for_saving(state_dict, fp16), metadata=_as_meta(meta).to_header())


def save_checkpoint(path: Path, state_dict: Mapping[str, torch.Tensor], meta: CheckpointMeta | Mapping[str, Any],
                    fp16: bool = False) -> Path:
    """Write a weights checkpoint atomically (temporary file + rename); returns the path."""
    path = Path(path)
    atomic_write(path, checkpoint_bytes(state_dict, meta, fp16))
    return path


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sign(data: bytes, key: bytes) -> str:
    """HMAC-SHA256 of data as hex (the signature a publisher sends with a checkpoint)."""
    if not key:
        raise CheckpointError("the HMAC key is empty; configure a non-empty key")
    return hmac.new(key, data, hashlib.sha256).hexdigest()


def load_hmac_key(path_or_env: str) -> bytes:
    """The HMAC key from an environment variable (when `path_or_env` names a set variable) or else
    from a file (its bytes, without a trailing newline)."""
    if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", path_or_env) and path_or_env in os.environ:
        key = os.environ[path_or_env].encode()
        where = f"environment variable {path_or_env}"
    elif Path(path_or_env).is_file():
        key = Path(path_or_env).read_bytes().rstrip(b"\r\n")
        where = f"file {path_or_env}"
    else:
        raise CheckpointError(f"HMAC key source {path_or_env!r} is neither a set environment variable nor a "
                              "readable file; export the variable or point to the key file")
    if not key:
        raise CheckpointError(f"the HMAC key in {where} is empty")
    return key


def _check_safetensors_header(data: bytes) -> dict:
    """Validate the framing of a safetensors file without handing it to any parser; returns the header."""
    try:
        return _parse_header(data)
    except CheckpointError:
        # Checked only after the framing failed: a valid header length can start with these bytes.
        if data[:4] == b"PK\x03\x04" or data[:1] == b"\x80":
            raise CheckpointError("the data is a Python pickle / PyTorch torch.save archive, which can run code "
                                  "when loaded; clseg only loads safetensors checkpoints. Convert it once, in a "
                                  "trusted environment, with save_checkpoint(path, torch.load(...), meta)") from None
        raise


def _parse_header(data: bytes) -> dict:
    if len(data) < 8:
        raise CheckpointError(f"the data is {len(data)} bytes, too short for a safetensors file (truncated?)")
    n = int.from_bytes(data[:8], "little")
    if n < 2 or n > MAX_HEADER_BYTES or 8 + n > len(data):
        raise CheckpointError(f"not a safetensors file: header length {n} does not fit the {len(data)} bytes "
                              "(truncated or another format); send a file written by save_checkpoint")
    raw = data[8:8 + n]
    if raw[:1] != b"{":
        raise CheckpointError("not a safetensors file: the header is not a JSON object")
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"not a safetensors file: the header is not valid JSON ({exc})") from exc
    if not isinstance(header, dict):
        raise CheckpointError("not a safetensors file: the header is not a JSON object")
    body = len(data) - 8 - n
    meta = header.get("__metadata__", {})
    if not isinstance(meta, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items()):
        raise CheckpointError("safetensors metadata must map strings to strings")
    for name, info in header.items():
        if name == "__metadata__":
            continue
        try:
            dtype, shape, (start, end) = info["dtype"], info["shape"], info["data_offsets"]
            count = 1
            for d in shape:
                count *= int(d)
            ok = (dtype in _DTYPE_BYTES and 0 <= start <= end <= body and all(int(d) >= 0 for d in shape)
                  and end - start == count * _DTYPE_BYTES[dtype])
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok:
            raise CheckpointError(f"safetensors header entry {name!r} is malformed or points outside the data")
    return header


def _verify_integrity(data: bytes, sha256: str | None, hmac_key: bytes | None, signature: str | None) -> None:
    if sha256 is not None:
        actual = sha256_hex(data)
        if not hmac.compare_digest(actual, sha256.strip().lower()):
            raise CheckpointError(f"SHA-256 mismatch: expected {sha256}, the data has {actual}; the checkpoint "
                                  "was corrupted or truncated on the way; send or copy it again")
    if hmac_key is not None:
        if not signature:
            raise CheckpointError("the checkpoint is unsigned but an HMAC key is configured; sign it with "
                                  "clseg_core.learning.checkpoint.sign(data, key) and send the signature with it")
        if not hmac.compare_digest(sign(data, hmac_key), signature.strip().lower()):
            raise CheckpointError("HMAC signature mismatch: the checkpoint was not signed with the configured "
                                  "key (or was altered); check that publisher and receiver use the same key")


def load_checkpoint_bytes(data: bytes, expected_architecture: str, expected_num_classes: int,
                          sha256: str | None = None, hmac_key: bytes | None = None, signature: str | None = None,
                          expected_shapes: Mapping[str, Sequence[int]] | None = None
                          ) -> tuple[dict[str, torch.Tensor], CheckpointMeta]:
    """Verify and parse checkpoint bytes; returns (state_dict, meta) or raises CheckpointError.

    sha256: expected hex digest, checked before anything is parsed. hmac_key: when given, a valid
    hex `signature` is required. expected_shapes: {name: shape} of the receiving model (see
    `model_shapes`); when given, missing, unexpected or differently shaped tensors are refused.
    Tensors keep their stored dtype (fp16 for the shipped checkpoint); `load_state_dict` casts.
    """
    data = bytes(data)
    _verify_integrity(data, sha256, hmac_key, signature)
    header = _check_safetensors_header(data)
    meta = CheckpointMeta.from_header(header.get("__metadata__", {}))
    if meta.architecture != expected_architecture:
        raise CheckpointError(f"checkpoint is for architecture {meta.architecture!r}, this model is "
                              f"{expected_architecture!r}; send a checkpoint trained for {expected_architecture!r}")
    if meta.num_classes != expected_num_classes:
        raise CheckpointError(f"checkpoint has {meta.num_classes} classes, this model {expected_num_classes}; "
                              "use a checkpoint of the same label set (NYU40: 41 with unlabeled)")
    try:
        state = st_load(data)
    except Exception as exc:  # safetensors raises its own error types
        raise CheckpointError(f"the safetensors data cannot be read: {exc}") from exc
    if expected_shapes is not None:
        check_shapes(state, expected_shapes)
    return state, meta


def check_shapes(state: Mapping[str, torch.Tensor], expected_shapes: Mapping[str, Sequence[int]]) -> None:
    """Raise CheckpointError unless `state` has exactly the expected tensor names and shapes."""
    missing = sorted(set(expected_shapes) - set(state))
    unexpected = sorted(set(state) - set(expected_shapes))
    wrong = [f"{n}: {tuple(state[n].shape)} vs {tuple(expected_shapes[n])}" for n in sorted(expected_shapes)
             if n in state and tuple(state[n].shape) != tuple(expected_shapes[n])]
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"missing {missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}")
        if wrong:
            parts.append(f"shape mismatch {wrong[:5]}{' ...' if len(wrong) > 5 else ''}")
        raise CheckpointError("checkpoint tensors do not match the model (" + "; ".join(parts) + "); it was "
                              "made for another network configuration")


def model_shapes(model: torch.nn.Module) -> dict[str, tuple[int, ...]]:
    """{name: shape} of a model's state dict, for `expected_shapes`."""
    return {k: tuple(v.shape) for k, v in model.state_dict().items()}


def load_checkpoint(path: Path, expected_architecture: str, expected_num_classes: int, **kwargs: Any
                    ) -> tuple[dict[str, torch.Tensor], CheckpointMeta]:
    """`load_checkpoint_bytes` on a file's contents (same keyword arguments)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        return load_checkpoint_bytes(path.read_bytes(), expected_architecture, expected_num_classes, **kwargs)
    except CheckpointError as exc:
        raise CheckpointError(f"{path}: {exc}") from exc


def load_weights(model: torch.nn.Module, path: Path, expected_architecture: str, expected_num_classes: int,
                 **kwargs: Any) -> CheckpointMeta:
    """Load a weights checkpoint file into `model` (shapes checked against the model; fp16 weights
    are loaded as fp32) and return its metadata. Keyword arguments as for `load_checkpoint_bytes`."""
    state, meta = load_checkpoint(path, expected_architecture, expected_num_classes,
                                  expected_shapes=model_shapes(model), **kwargs)
    model.load_state_dict({k: v.float() for k, v in state.items()})
    return meta


# --- optimizer state -------------------------------------------------------------------------------


def optimizer_state_path(weights_path: Path) -> Path:
    """Where the optimizer state of a weights checkpoint lives: `<stem>.optim.safetensors` beside it."""
    weights_path = Path(weights_path)
    return weights_path.with_name(weights_path.name.removesuffix(".safetensors") + ".optim.safetensors")


def save_optimizer_state(path: Path, optimizer_state: Mapping[str, Any],
                         extra: Mapping[str, Any] | None = None) -> Path:
    """Write `optimizer.state_dict()` (tensors flattened, the rest JSON) plus JSON-serialisable
    `extra` (e.g. scheduler state, epoch) atomically as safetensors."""
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, entries in optimizer_state["state"].items():
        for key, value in entries.items():
            if isinstance(value, torch.Tensor):
                tensors[f"state.{pid}.{key}"] = value.detach().cpu().contiguous().clone()
            else:
                scalars.setdefault(str(pid), {})[key] = value
    header = {"format": OPTIM_FORMAT, "param_groups": json.dumps(optimizer_state["param_groups"]),
              "scalars": json.dumps(scalars), "extra": json.dumps(dict(extra or {}))}
    atomic_write(Path(path), st_save(tensors, metadata=header))
    return Path(path)


def load_optimizer_state(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(optimizer state dict for `optimizer.load_state_dict`, extra) from `save_optimizer_state`."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"optimizer state {path} does not exist; resuming needs the .optim.safetensors "
                              "file written beside the weights")
    data = path.read_bytes()
    header = _check_safetensors_header(data).get("__metadata__", {})
    if header.get("format") != OPTIM_FORMAT:
        raise CheckpointError(f"{path} is not a clseg optimizer state (format {header.get('format')!r})")
    tensors = st_load(data)
    state: dict[int, dict[str, Any]] = {}
    for name, t in tensors.items():
        _, pid, key = name.split(".", 2)
        state.setdefault(int(pid), {})[key] = t
    for pid, entries in json.loads(header["scalars"]).items():
        state.setdefault(int(pid), {}).update(entries)
    return {"state": state, "param_groups": json.loads(header["param_groups"])}, json.loads(header["extra"])
