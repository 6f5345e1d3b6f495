"""Checkpoints are data: integrity, signatures, pickles refused, metadata and shapes checked."""
from __future__ import annotations

import io
import pickle
from pathlib import Path

import pytest
import torch

from clseg_core.learning.checkpoint import (CheckpointError, CheckpointMeta, checkpoint_bytes, load_checkpoint,
                                   load_checkpoint_bytes, load_hmac_key, load_optimizer_state, model_shapes,
                                   optimizer_state_path, save_checkpoint, save_optimizer_state, sha256_hex, sign)
from clseg_core.learning.fast_scnn import ARCHITECTURE, build_model

META = CheckpointMeta(ARCHITECTURE, 41, version=7, task_id=2, training_step=1234, metrics={"val_acc": 0.61})


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model(41)


@pytest.fixture(scope="module")
def data(model):
    return checkpoint_bytes(model.state_dict(), META)


def _load(data, **kw):
    return load_checkpoint_bytes(data, ARCHITECTURE, 41, **kw)


def test_round_trip(tmp_path, model):
    path = save_checkpoint(tmp_path / "w.safetensors", model.state_dict(), META)
    state, meta = load_checkpoint(path, ARCHITECTURE, 41, expected_shapes=model_shapes(model))
    assert meta == META
    ref = model.state_dict()
    assert state.keys() == ref.keys() and all(torch.equal(state[k], ref[k]) for k in ref)
    fresh = build_model(41)
    fresh.load_state_dict(state)


def test_fp16_and_dict_meta(model):
    data16 = checkpoint_bytes(model.state_dict(), {"architecture": ARCHITECTURE, "num_classes": 41}, fp16=True)
    state, meta = _load(data16, expected_shapes=model_shapes(model))
    assert meta.version == 0 and meta.metrics == {}
    assert state["classifier.3.weight"].dtype == torch.float16
    assert state["downsample.0.1.num_batches_tracked"].dtype == torch.int64
    fresh = build_model(41)
    fresh.load_state_dict(state)  # cast back to float32 on load
    assert fresh.classifier[3].weight.dtype == torch.float32


def test_sha256_checked_before_parsing(data):
    state, _ = _load(data, sha256=sha256_hex(data))
    assert state
    flipped = bytearray(data)
    flipped[len(flipped) // 2] ^= 0x01
    with pytest.raises(CheckpointError, match="SHA-256"):
        _load(bytes(flipped), sha256=sha256_hex(data))
    with pytest.raises(CheckpointError, match="SHA-256"):
        _load(data[:-10], sha256=sha256_hex(data))


def test_wrong_architecture_classes_or_shapes(model):
    data = checkpoint_bytes(model.state_dict(), META)
    with pytest.raises(CheckpointError, match="architecture"):
        load_checkpoint_bytes(data, "deeplab", 41)
    with pytest.raises(CheckpointError, match="classes"):
        load_checkpoint_bytes(data, ARCHITECTURE, 20)
    other = build_model(20)
    data20 = checkpoint_bytes(other.state_dict(), {"architecture": ARCHITECTURE, "num_classes": 41})  # lies
    with pytest.raises(CheckpointError, match="shape mismatch"):
        _load(data20, expected_shapes=model_shapes(model))
    partial = dict(model.state_dict())
    del partial["classifier.3.bias"]
    with pytest.raises(CheckpointError, match="missing"):
        _load(checkpoint_bytes(partial, META), expected_shapes=model_shapes(model))


class _Trap:
    """Unpickling this creates a marker file: proof that a pickle was executed."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_pickles_refused_without_unpickling(tmp_path):
    marker = tmp_path / "unpickled"
    buf = io.BytesIO()
    torch.save({"w": torch.zeros(2), "trap": _Trap(marker)}, buf)  # zip archive with a pickle inside
    raw_pickle = pickle.dumps({"trap": _Trap(marker)}, protocol=2)
    for blob in (buf.getvalue(), raw_pickle):
        with pytest.raises(CheckpointError, match="pickle"):
            _load(blob)
    path = tmp_path / "evil.safetensors"
    path.write_bytes(buf.getvalue())
    with pytest.raises(CheckpointError, match="pickle"):
        load_checkpoint(path, ARCHITECTURE, 41)
    assert not marker.exists()


@pytest.mark.parametrize("blob", [b"", b"1234", b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}      ",
                                  (8).to_bytes(8, "little") + b"[1, 2]  "])
def test_garbage_refused(blob):
    with pytest.raises(CheckpointError):
        _load(blob)


def test_hmac(tmp_path, monkeypatch, data):
    key = b"correct horse battery staple"
    sig = sign(data, key)
    state, _ = _load(data, hmac_key=key, signature=sig)
    assert state
    with pytest.raises(CheckpointError, match="unsigned"):
        _load(data, hmac_key=key)
    with pytest.raises(CheckpointError, match="signature mismatch"):
        _load(data, hmac_key=b"another key", signature=sig)
    tampered = bytearray(data)
    tampered[-1] ^= 0xFF
    with pytest.raises(CheckpointError, match="signature mismatch"):
        _load(bytes(tampered), hmac_key=key, signature=sig)
    # key sources
    monkeypatch.setenv("CLSEG_TEST_HMAC_KEY", key.decode())
    assert load_hmac_key("CLSEG_TEST_HMAC_KEY") == key
    key_file = tmp_path / "hmac.key"
    key_file.write_bytes(key + b"\n")
    assert load_hmac_key(str(key_file)) == key
    with pytest.raises(CheckpointError):
        load_hmac_key("CLSEG_TEST_NO_SUCH_VARIABLE")


def test_optimizer_state_round_trip(tmp_path, model):
    opt = torch.optim.SGD(model.parameters(), lr=0.01, momentum=0.9, weight_decay=4e-5)
    model(torch.randn(2, 3, 32, 32)).mean().backward()
    opt.step()
    weights = tmp_path / "epoch_001.safetensors"
    path = save_optimizer_state(optimizer_state_path(weights), opt.state_dict(), {"epoch": 1})
    assert path.name == "epoch_001.optim.safetensors"
    state, extra = load_optimizer_state(path)
    assert extra == {"epoch": 1}
    opt2 = torch.optim.SGD(model.parameters(), lr=0.5, momentum=0.9)
    opt2.load_state_dict(state)
    a, b = opt.state_dict(), opt2.state_dict()
    assert a["param_groups"] == b["param_groups"]
    assert all(torch.equal(a["state"][i]["momentum_buffer"], b["state"][i]["momentum_buffer"]) for i in a["state"])
    model.zero_grad(set_to_none=True)
