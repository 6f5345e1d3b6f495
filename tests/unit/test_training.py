"""Supervised training from bags: a tiny run, overfitting, exact resume, augmentations, the CLI."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from bag_fixtures import write_random_bag
from clseg_core.learning.augment import AugmentConfig, Augmenter, geometric_transform, warp_pair
from clseg_core.io.bag_io import SPLIT_TEST, SPLIT_TRAIN, FrameBagWriter
from clseg_core.learning.checkpoint import CheckpointError, load_checkpoint, optimizer_state_path
from clseg_core.learning.fast_scnn import ARCHITECTURE, build_model
from clseg_core.common.frames import SensorFrame
from clseg_core.learning.training import evaluate, load_frames, train

SIZE = (48, 64)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def random_bag(tmp_path_factory) -> Path:
    return write_random_bag(tmp_path_factory.mktemp("bags") / "random", n=10, h=48, w=64, seed=1)


def _two_region_bag(path: Path) -> Path:
    """Two training frames (and one test frame), each two flat colours with one class per region."""
    h, w = SIZE
    K = np.array([[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]])
    with FrameBagWriter(path) as writer:
        for i in range(3):
            img, lab = np.zeros((h, w, 3), np.uint8), np.zeros((h, w), np.uint8)
            if i == 0:
                img[:, : w // 2], lab[:, : w // 2] = (200, 30, 30), 1
                img[:, w // 2:], lab[:, w // 2:] = (30, 30, 200), 5
            else:
                img[: h // 2], lab[: h // 2] = (30, 200, 30), 2
                img[h // 2:], lab[h // 2:] = (220, 220, 220), 22
            writer.write_frame(SensorFrame(stamp_ns=10**9 + i * 10**8, color=img, depth=np.ones((h, w), np.uint16),
                                           K=K, T_map_camera=np.eye(4), labels=lab),
                               task_id=1, split=SPLIT_TRAIN if i < 2 else SPLIT_TEST)
    return path


def test_tiny_training_run(tmp_path, random_bag):
    result = train([random_bag], tmp_path / "run", epochs=1, batch_size=4, lr_max=0.05, input_size=SIZE, seed=0,
                   resume=None, threads=1, progress=False)
    assert result["epoch"] == 1 and result["training_step"] == 2  # 8 training frames / 4
    assert np.isfinite(result["loss"]) and 0.0 <= result["val_acc"] <= 1.0
    assert result["train_images_per_s"] > 0
    ckpt = Path(result["checkpoint"])
    assert ckpt.name == "epoch_001.safetensors" and optimizer_state_path(ckpt).is_file()
    state, meta = load_checkpoint(ckpt, ARCHITECTURE, 41)
    assert meta.training_step == 2 and meta.task_id == 1 and set(meta.metrics) == {"loss", "val_acc", "val_miou"}
    model = build_model(41)
    model.load_state_dict(state)
    metrics = evaluate(model, [random_bag], SIZE)
    assert metrics["frames"] == 2 and metrics["acc"] == pytest.approx(result["val_acc"])


def test_loss_decreases_when_overfitting(tmp_path):
    bag = _two_region_bag(tmp_path / "regions")
    result = train([bag], tmp_path / "run", epochs=20, batch_size=2, lr_max=0.05, input_size=SIZE, seed=0,
                   resume=None, threads=1, progress=False, augment=False, keep_checkpoints=1)
    losses = [h["loss"] for h in result["history"]]
    assert len(losses) == 20 and result["training_step"] == 20
    assert losses[-1] < 0.2 * losses[0], losses
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["epoch_020.optim.safetensors",
                                                                    "epoch_020.safetensors"]


def test_resume_matches_uninterrupted_run(tmp_path, random_bag):
    kw = dict(epochs=2, batch_size=3, lr_max=0.05, input_size=SIZE, seed=3, threads=1, progress=False)
    full = train([random_bag], tmp_path / "full", resume=None, **kw)
    resumed = train([random_bag], tmp_path / "resumed", resume=tmp_path / "full" / "epoch_001.safetensors", **kw)
    assert full["training_step"] == resumed["training_step"] == 6  # 8 frames, batches 3+3+2, 2 epochs
    assert [h["step"] for h in resumed["history"]] == [3, 6]
    assert resumed["loss"] == full["loss"]
    a = load_file(tmp_path / "full" / "epoch_002.safetensors")
    b = load_file(tmp_path / "resumed" / "epoch_002.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(CheckpointError, match="settings differ"):
        train([random_bag], tmp_path / "other", resume=tmp_path / "full" / "epoch_001.safetensors",
              **{**kw, "lr_max": 0.01})


def test_load_frames_resizes_and_splits(random_bag):
    train_set = load_frames([random_bag], (24, 40), SPLIT_TRAIN)
    test_set = load_frames([random_bag], (24, 40), SPLIT_TEST)
    assert train_set.images.shape == (8, 24, 40, 3) and train_set.labels.shape == (8, 24, 40)
    assert len(test_set) == 2 and train_set.labels.max() <= 40


def test_augmentation_is_joint_seeded_and_ignores_rotated_in_pixels():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    label = rng.integers(1, 41, (30, 40), dtype=np.uint8)
    # flip only: exactly a mirror of image and label
    M = geometric_transform(30, 40, rng, crop_scale=(1.0, 1.0), max_rotation_deg=0.0, flip_p=1.0)
    img, lab = warp_pair(image, label, M)
    np.testing.assert_array_equal(img, image[:, ::-1])
    np.testing.assert_array_equal(lab, label[:, ::-1])
    # a large rotation brings in pixels from outside: they are ignored (0) in the label
    aug = Augmenter(AugmentConfig(max_rotation_deg=30.0, crop_scale=(1.0, 1.0)), seed=5)
    outs = [aug(image, label) for _ in range(4)]
    assert all(o[0].shape == image.shape and o[1].shape == label.shape for o in outs)
    assert all((o[1] == 0).any() for o in outs if not np.array_equal(o[1], label))
    assert set(np.unique(np.concatenate([o[1].ravel() for o in outs]))) <= set(np.unique(label)) | {0}
    again = Augmenter(AugmentConfig(max_rotation_deg=30.0, crop_scale=(1.0, 1.0)), seed=5)
    for o in outs:
        i2, l2 = again(image, label)
        np.testing.assert_array_equal(i2, o[0])
        np.testing.assert_array_equal(l2, o[1])


def test_cli_trains_and_exports_fp16(tmp_path, random_bag, capsys):
    from clseg_tools.train_cli import main

    out16 = tmp_path / "ship" / "fast_scnn_fp16.safetensors"
    code = main(["--bag", str(random_bag), "--out", str(tmp_path / "run"), "--epochs", "1", "--batch-size", "4",
                 "--size", "48x64", "--seed", "1", "--threads", "1", "--quiet", "--fp16-export", str(out16)])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["training_step"] == 2 and summary["fp16_export"] == str(out16)
    state, meta = load_checkpoint(out16, ARCHITECTURE, 41)
    assert state["classifier.3.weight"].dtype == torch.float16 and meta.training_step == 2
    assert main(["--bag", str(tmp_path / "missing"), "--out", str(tmp_path / "x"), "--quiet"]) == 1
