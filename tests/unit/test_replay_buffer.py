"""Replay buffer: packing, sizes, filling and sampling strategies (statistics over many draws), persistence."""
from __future__ import annotations

import numpy as np
import pytest

from clseg_core.learning.replay_buffer import (BufferConfig, BufferError, ReplayBuffer, capacity, label_stats_error,
                                      make_sample, pack_top3, select, unpack_top3)


def _image(seed: int, h: int = 24, w: int = 32) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = np.full((h, w, 3), rng.integers(0, 255, 3), np.uint8)
    return np.clip(base + rng.integers(-10, 10, (h, w, 3)), 0, 255).astype(np.uint8)


def _samples(task: int, n: int, classes=(1, 2, 3)) -> list:
    out = []
    for i in range(n):
        lab = np.full((24, 32), classes[i % len(classes)], np.uint8)
        lab[:4] = 0
        out.append(make_sample(task, i, _image(task * 1000 + i), label=lab, label_source="ground_truth"))
    return out


def test_top3_packing_round_trip():
    rng = np.random.default_rng(0)
    ids = rng.integers(0, 41, (3, 10, 12))
    probs = rng.random((3, 10, 12)).astype(np.float32)
    got_ids, got_probs = unpack_top3(pack_top3(ids, probs))
    assert (got_ids == ids).all()
    assert np.abs(got_probs - probs).max() <= 0.5 / 1023 + 1e-6
    with pytest.raises(ValueError, match="below 64"):
        pack_top3(np.full((1, 2, 2), 64), np.ones((1, 2, 2)))


def test_sample_round_trip_and_min_confidence():
    img = _image(1)
    ids = np.stack([np.full((24, 32), 5), np.full((24, 32), 7), np.zeros((24, 32))]).astype(np.uint8)
    probs = np.stack([np.full((24, 32), 0.4), np.full((24, 32), 0.3), np.zeros((24, 32))]).astype(np.float32)
    probs[0, :, :10] = 0.9
    s = make_sample(3, 9, img, top_ids=ids, top_probs=probs)
    dec_img, lab = s.decode()
    assert dec_img.shape == img.shape and np.abs(dec_img.astype(int) - img).mean() < 8  # JPEG q95 of noise
    assert (lab == 5).all()
    _, lab_conf = s.decode(min_confidence=0.5)
    assert (lab_conf[:, :10] == 5).all() and (lab_conf[:, 10:] == 0).all()
    assert s.nbytes < img.nbytes  # compact
    with pytest.raises(ValueError, match="differs"):
        make_sample(0, 0, img, label=np.zeros((10, 10), np.uint8))


def test_sizes():
    assert capacity("P-10", 160) == 16
    assert capacity("P-10", 3) == 1
    assert capacity("F-50", 20) == 20 and capacity("F-50", 500) == 50
    assert capacity("F-0", 100) == 0
    for bad in ("10", "P-", "X-5", "P-200"):
        with pytest.raises(BufferError):
            BufferConfig(size=bad)
    with pytest.raises(BufferError, match="fill"):
        BufferConfig(fill="best")


def test_random_fill_is_uniform_over_many_draws():
    counts = np.zeros(100)
    rng = np.random.default_rng(0)
    for _ in range(2000):
        counts[select("random", 10, rng, list(range(100)))] += 1
    # each candidate kept with probability 0.1: 200 expected, binomial sd ~13.4
    assert abs(counts.mean() - 200) < 1e-9 and counts.min() > 140 and counts.max() < 260


def test_metric_fills_coverage_and_label_stats():
    rng = np.random.default_rng(0)
    loss = np.arange(20, dtype=float)[::-1]
    assert set(select("highest_loss", 3, rng, list(range(20)), {"loss": loss})) == {0, 1, 2}
    assert set(select("lowest_loss", 3, rng, list(range(20)), {"loss": loss})) == {17, 18, 19}
    ent = np.arange(20, dtype=float)
    assert set(select("highest_uncertainty", 2, rng, list(range(20)), {"entropy": ent})) == {18, 19}
    with pytest.raises(BufferError, match="loss"):
        select("highest_loss", 3, rng, list(range(20)))
    # coverage: evenly spread along the trajectory, whatever the candidate order
    frames = list(rng.permutation(100))
    kept = sorted(frames[i] for i in select("coverage", 10, rng, frames))
    assert np.all(np.diff(kept) == 10)
    # label_stats: a rare class must end up in the buffer in proportion; random often misses it
    hist = np.zeros((200, 41))
    hist[:, 1] = 100
    hist[:10, 2] = 400  # 10 of 200 frames carry class 2
    chosen = select("label_stats", 20, rng, list(range(200)), histograms=hist)
    random_err = np.mean([label_stats_error(hist, select("random", 20, np.random.default_rng(s), list(range(200))))
                          for s in range(50)])
    assert label_stats_error(hist, chosen) < 0.2 * random_err
    assert 1 <= int((chosen < 10).sum()) <= 2


def test_task_dependent_p10_and_adaptive_sampling_statistics():
    buf = ReplayBuffer(BufferConfig(size="P-10"), seed=1)
    buf.add_task(0, _samples(0, 100))
    buf.add_task(1, _samples(1, 40))
    assert buf.task_sizes() == {0: 10, 1: 4}
    assert buf.task_probabilities(2) == pytest.approx({2: 1 / 3, 0: 1 / 3, 1: 1 / 3})
    draws = buf.draw_sources(2, 30000)
    freq = {k: draws.count(k) / len(draws) for k in (0, 1, 2)}
    assert all(abs(f - 1 / 3) < 0.015 for f in freq.values())
    # within a task, uniform over its stored samples
    picks = [buf.draw(0).frame_index for _ in range(5000)]
    _, c = np.unique(picks, return_counts=True)
    assert len(c) == 10 and c.min() > 400 and c.max() < 600
    with pytest.raises(BufferError, match="already"):
        buf.add_task(1, _samples(1, 5))


def test_fixed_task_and_fixed_total_sampling():
    for sampling, expect in (("fixed_task", {3: 0.6, 0: 0.2, 1: 0.2}), ("fixed_total", {3: 0.8, 0: 0.1, 1: 0.1})):
        buf = ReplayBuffer(BufferConfig(size="F-5", sampling=sampling, replay_ratio=0.2), seed=2)
        buf.add_task(0, _samples(0, 20))
        buf.add_task(1, _samples(1, 20))
        assert buf.task_probabilities(3) == pytest.approx(expect)
        draws = buf.draw_sources(3, 20000)
        for k, p in expect.items():
            assert abs(draws.count(k) / len(draws) - p) < 0.015
    empty = ReplayBuffer(BufferConfig(), seed=0)
    assert empty.task_probabilities(1) == {1: 1.0}


def test_no_replay_f0():
    buf = ReplayBuffer(BufferConfig(size="F-0"))
    buf.add_task(0, _samples(0, 10))
    assert len(buf) == 0 and buf.task_probabilities(1) == {1: 1.0}


def test_task_independent_reservoir_keeps_every_sample_equally_likely():
    kept = np.zeros(2)
    for seed in range(300):
        buf = ReplayBuffer(BufferConfig(task_dependent=False, size="F-20"), seed=seed)
        buf.add_task(0, _samples(0, 60))
        buf.add_task(1, _samples(1, 20))
        sizes = buf.task_sizes()
        assert len(buf) == 20
        kept += [sizes.get(0, 0), sizes.get(1, 0)]
    # 60 of 80 seen samples are task 0: it should hold 3/4 of the pool on average
    assert abs(kept[0] / kept.sum() - 0.75) < 0.03
    buf = ReplayBuffer(BufferConfig(task_dependent=False, size="F-20"), seed=0)
    buf.add_task(0, _samples(0, 60))
    assert buf.task_probabilities(1) == pytest.approx({1: 0.5, -1: 0.5})


def test_persistence_round_trip_and_errors(tmp_path):
    buf = ReplayBuffer(BufferConfig(size="P-20"), seed=0)
    buf.add_task(0, _samples(0, 30))
    buf.add_task(2, _samples(2, 10))
    folder = buf.save(tmp_path / "buf")
    loaded = ReplayBuffer.load(folder)
    assert loaded.task_sizes() == buf.task_sizes() and loaded.tasks == [0, 2]
    assert [s.image for s in loaded.samples] == [s.image for s in buf.samples]
    assert loaded.memory_bytes == buf.memory_bytes
    with pytest.raises(BufferError, match="task dependent P-20"):
        ReplayBuffer.load(folder, BufferConfig(size="P-10"))
    # sampling options may change on restart
    assert ReplayBuffer.load(folder, BufferConfig(size="P-20", sampling="fixed_total")).config.sampling == "fixed_total"
    (folder / "index.json").write_text("{broken")
    with pytest.raises(BufferError, match="corrupt"):
        ReplayBuffer.load(folder)
    with pytest.raises(BufferError, match="no replay buffer"):
        ReplayBuffer.load(tmp_path / "nothing")


def test_save_failure_keeps_previous_index(tmp_path, monkeypatch):
    buf = ReplayBuffer(BufferConfig(size="F-3"), seed=0)
    buf.add_task(0, _samples(0, 10))
    folder = buf.save(tmp_path / "buf")
    buf.add_task(1, _samples(1, 10))
    real_write = type(folder).write_bytes

    def full_disk(self, data):
        if self.name.startswith("t001"):
            raise OSError(28, "No space left on device")
        return real_write(self, data)

    monkeypatch.setattr(type(folder), "write_bytes", full_disk)
    with pytest.raises(OSError, match="No space"):
        buf.save(folder)
    monkeypatch.undo()
    assert ReplayBuffer.load(folder).task_sizes() == {0: 3}  # the earlier buffer is intact
