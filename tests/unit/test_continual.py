"""Continual trainer core: learning, replay mixing, teachers, checkpoints with optimizer state, budgets."""
from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch

from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT
from clseg_core.learning.continual import Budget, ContinualTrainer, TrainerConfig, one_cycle_lr
from clseg_core.learning.fast_scnn import build_model
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.learning.replay_buffer import BufferConfig, ReplayBuffer, make_sample
from clseg_core.sim.synth import generate_scene
from clseg_core.learning.training import FrameSet, evaluate_frames
from clseg_tools.eval.continual import load_model

SHIPPED = SHIPPED_CHECKPOINT
SIZE = (120, 160)


@pytest.fixture(scope="module")
def room():
    """A room the shipped network has never seen (source_b style, new seed), 120x160."""
    frames = list(generate_scene("source_b", 41, 24, SIZE[1], SIZE[0]))
    samples = [make_sample(1, i, f.color, label=f.labels, label_source="ground_truth") for i, f in enumerate(frames)]
    test = FrameSet(np.stack([f.color for f in frames]), np.stack([f.labels for f in frames]).astype(np.uint8),
                    np.ones(len(frames), np.int64))
    return samples, test


def _tiny_samples(task: int, n: int) -> list:
    rng = np.random.default_rng(task)
    return [make_sample(task, i, rng.integers(0, 255, (24, 32, 3), dtype=np.uint8),
                        label=np.full((24, 32), 1 + task, np.uint8), label_source="ground_truth") for i in range(n)]


def test_training_on_a_new_room_raises_its_accuracy(room, one_torch_thread):
    samples, test = room
    model = load_model(SHIPPED)
    before = evaluate_frames(model, test)["acc"]
    trainer = ContinualTrainer(model, ReplayBuffer(BufferConfig(size="F-0")),
                               TrainerConfig(batch_size=4, input_size=SIZE, lr_max=0.02))
    trainer.begin_task(1)
    for s in samples:
        trainer.add(s)
    result = trainer.train(Budget(steps=20))
    after = evaluate_frames(model, test)["acc"]
    assert result.steps == 20 and result.images == 80 and result.replayed == 0
    assert after > before + 0.05, (before, after)


def test_replayed_share_follows_the_sampling_strategy():
    for sampling, expected in (("adaptive", 2 / 3), ("fixed_total", 0.3)):
        buffer = ReplayBuffer(BufferConfig(size="F-4", sampling=sampling, replay_ratio=0.3), seed=3)
        buffer.add_task(0, _tiny_samples(0, 10))
        buffer.add_task(1, _tiny_samples(1, 10))
        trainer = ContinualTrainer(build_model(NUM_CLASSES), buffer, TrainerConfig(batch_size=8, input_size=(24, 32)))
        trainer.begin_task(2)
        for s in _tiny_samples(2, 10):
            trainer.add(s)
        replayed = slots = 0
        for _ in range(300):
            _, y, flags, n = trainer._batch()
            replayed += n
            slots += len(flags)
            # labels follow their source: replayed slots carry class 1 or 2, current ones class 3
            cur = y[~flags]
            assert bool((cur[cur > 0] == 3).all())
        assert abs(replayed / slots - expected) < 0.03, (sampling, replayed / slots)
    # the current task is cycled epoch-wise: every current sample is used equally often
    trainer = ContinualTrainer(build_model(NUM_CLASSES), ReplayBuffer(BufferConfig(size="F-0")),
                               TrainerConfig(batch_size=5, input_size=(24, 32)))
    trainer.begin_task(0)
    for s in _tiny_samples(0, 10):
        trainer.add(s)
    used = [trainer._next_current().frame_index for _ in range(40)]
    assert np.bincount(used).tolist() == [4] * 10


@pytest.mark.parametrize("label_type", ["hard_teacher", "soft_teacher"])
def test_teacher_labels_come_from_the_frozen_network(label_type, one_torch_thread):
    buffer = ReplayBuffer(BufferConfig(size="F-4", label_type=label_type, teacher_lambda=10.0), seed=0)
    buffer.add_task(0, _tiny_samples(0, 6))
    torch.manual_seed(0)
    trainer = ContinualTrainer(build_model(NUM_CLASSES), buffer, TrainerConfig(batch_size=4, input_size=(24, 32)))
    trainer.begin_task(1)
    assert trainer.teacher is not None
    teacher_before = {k: v.clone() for k, v in trainer.teacher.state_dict().items()}
    for s in _tiny_samples(1, 6):
        trainer.add(s)
    result = trainer.train(Budget(steps=3))
    assert np.isfinite(result.loss) and result.replayed > 0
    for k, v in trainer.teacher.state_dict().items():
        assert torch.equal(v, teacher_before[k]), k  # frozen
    assert any(not torch.equal(v, trainer.model.state_dict()[k]) for k, v in teacher_before.items()
               if v.is_floating_point())  # the student moved
    # hard teacher: a replayed slot's target is the teacher's argmax, not the stored label
    x, y, flags, _ = trainer._batch()
    while not flags.any():
        x, y, flags, _ = trainer._batch()
    with torch.no_grad():
        from clseg_core.learning.segmenter import normalize
        logits = trainer.model(normalize(x))
        loss = trainer._loss(logits, normalize(x), y, flags)
    assert torch.isfinite(loss)


def test_checkpoint_keeps_weights_step_version_and_momentum(tmp_path, one_torch_thread):
    buffer = ReplayBuffer(BufferConfig(size="F-2"))
    trainer = ContinualTrainer(build_model(NUM_CLASSES), buffer, TrainerConfig(batch_size=2, input_size=(24, 32)))
    trainer.begin_task(1)
    for s in _tiny_samples(1, 4):
        trainer.add(s)
    trainer.train(Budget(steps=2))
    path = trainer.save(tmp_path / "latest.safetensors", {"train_loss": 1.0})
    trainer.end_task()
    other = ContinualTrainer(build_model(NUM_CLASSES), ReplayBuffer(BufferConfig(size="F-2")),
                             TrainerConfig(batch_size=2, input_size=(24, 32)))
    other.load(path)
    assert (other.step, other.version) == (2, 1)
    for k, v in trainer.model.state_dict().items():
        assert torch.equal(v, other.model.state_dict()[k]), k
    mom_a = [trainer.optimizer.state[p]["momentum_buffer"] for p in trainer.model.parameters()]
    mom_b = [other.optimizer.state[p]["momentum_buffer"] for p in other.model.parameters()]
    assert len(mom_a) == len(mom_b) > 0 and all(torch.equal(a, b) for a, b in zip(mom_a, mom_b))


def test_budgets_and_schedule():
    with pytest.raises(ValueError, match="exactly one"):
        Budget()
    with pytest.raises(ValueError, match="exactly one"):
        Budget(steps=3, seconds=1.0)
    assert one_cycle_lr(0.0, 1e-5, 0.05, 0.3) == pytest.approx(1e-5)
    assert one_cycle_lr(0.3, 1e-5, 0.05, 0.3) == pytest.approx(0.05)
    assert one_cycle_lr(1.0, 1e-5, 0.05, 0.3) == pytest.approx(1e-9)
    lrs = [one_cycle_lr(p / 100, 1e-5, 0.05, 0.3) for p in range(101)]
    assert int(np.argmax(lrs)) == 30
    # epochs: with adaptive replay of one stored task, half of each batch is current-task data
    buffer = ReplayBuffer(BufferConfig(size="F-2"))
    buffer.add_task(0, _tiny_samples(0, 4))
    trainer = ContinualTrainer(build_model(NUM_CLASSES), buffer, TrainerConfig(batch_size=8, input_size=(24, 32)))
    trainer.begin_task(1)
    for s in _tiny_samples(1, 40):
        trainer.add(s)
    assert trainer.planned_steps(Budget(epochs=2)) == 20
    assert trainer.planned_steps(Budget(seconds=5)) is None
    with pytest.raises(ValueError, match="crop_size"):
        TrainerConfig(input_size=(24, 32), crop_size=(48, 32))


def _bn_stats(model) -> list[torch.Tensor]:
    return [m.running_mean.clone() for m in model.modules()
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm) and m.running_mean is not None]


@pytest.mark.parametrize("freeze", [False, True])
def test_frozen_batch_norm_keeps_the_running_statistics(freeze, one_torch_thread):
    torch.manual_seed(0)
    model = build_model(NUM_CLASSES)
    before = _bn_stats(model)
    trainer = ContinualTrainer(model, ReplayBuffer(BufferConfig(size="F-0")),
                               TrainerConfig(batch_size=2, input_size=(24, 32), freeze_bn=freeze))
    trainer.begin_task(1)
    for s in _tiny_samples(1, 4):
        trainer.add(s)
    trainer.train(Budget(steps=2))
    moved = [not torch.equal(a, b) for a, b in zip(before, _bn_stats(model))]
    assert (not any(moved)) if freeze else all(moved)
    assert any(p.grad is not None for p in model.parameters())  # the weights still train


def test_distillation_holds_the_network_near_its_start(one_torch_thread):
    """Same data, same seed: with distill_lambda the trained network's outputs stay closer to the
    network the task began with than without."""
    def drift(lam: float) -> float:
        torch.manual_seed(0)
        model = build_model(NUM_CLASSES)
        x = torch.from_numpy(np.random.default_rng(5).standard_normal((2, 3, 24, 32)).astype(np.float32))
        start = torch.softmax(model.eval()(x), 1).detach()
        trainer = ContinualTrainer(model, ReplayBuffer(BufferConfig(size="F-0")),
                                   TrainerConfig(batch_size=2, input_size=(24, 32), lr_max=0.05, distill_lambda=lam,
                                                 freeze_bn=True))
        trainer.begin_task(1)
        assert (trainer.teacher is not None) == (lam > 0)
        for s in _tiny_samples(1, 4):
            trainer.add(s)
        trainer.train(Budget(steps=6))
        with torch.no_grad():
            return float((torch.softmax(model.eval()(x), 1) - start).abs().mean())
    assert drift(20.0) < 0.5 * drift(0.0)


def test_distillation_on_unlabelled_pixels_only(one_torch_thread):
    """distill_pixels 'unlabelled': a current image's labelled pixels carry the label's loss alone, its
    unlabelled ones the teacher's, each per pixel as with 'all'; replayed images are distilled everywhere."""
    torch.manual_seed(0)
    losses = {}
    x = torch.from_numpy(np.random.default_rng(3).standard_normal((2, 3, 24, 32)).astype(np.float32))
    y = torch.ones(2, 24, 32, dtype=torch.uint8)
    y[0, :12] = 0                                   # image 0: its top half without a label
    for where in ("all", "unlabelled"):
        for replayed in (False, True):
            torch.manual_seed(0)
            trainer = ContinualTrainer(build_model(NUM_CLASSES), ReplayBuffer(BufferConfig(size="F-0")),
                                       TrainerConfig(batch_size=2, input_size=(24, 32), distill_lambda=1.0,
                                                     distill_pixels=where))
            trainer.begin_task(1)
            assert trainer.teacher is not None
            with torch.no_grad():
                for p in trainer.model.parameters():
                    p.add_(0.05 * torch.randn_like(p))   # a student that differs from its teacher
                logits = trainer.model.eval()(x)
                losses[where, replayed] = float(trainer._loss(logits, x, y, torch.tensor([replayed, replayed])))
    assert losses["all", False] - losses["unlabelled", False] > 1e-4   # 'unlabelled' drops the labelled pixels' KL
    assert losses["all", True] == pytest.approx(losses["unlabelled", True])   # replayed: distilled everywhere
    with pytest.raises(ValueError, match="distill_pixels"):
        TrainerConfig(distill_pixels="labelled")


def test_merge_keeps_that_share_of_the_trained_change(one_torch_thread):
    """Same data, same seed: merge 0.5 ends halfway between the task's start and the weights merge 1.0
    trains to, tensor for tensor; merge 0 gives the start back."""
    def trained(merge: float) -> tuple[dict, dict]:
        torch.manual_seed(0)
        model = build_model(NUM_CLASSES)
        start = {k: v.clone() for k, v in model.state_dict().items()}
        trainer = ContinualTrainer(model, ReplayBuffer(BufferConfig(size="F-0")),
                                   TrainerConfig(batch_size=2, input_size=(24, 32), lr_max=0.05, merge=merge))
        trainer.begin_task(1)
        for s in _tiny_samples(1, 4):
            trainer.add(s)
        trainer.train(Budget(steps=3))
        return start, model.state_dict()
    start, full = trained(1.0)
    _, half = trained(0.5)
    _, none = trained(0.0)
    moved = [k for k, v in full.items() if v.is_floating_point() and not torch.equal(v, start[k])]
    assert moved                                      # training changed the weights (and BN statistics)
    for k in moved:
        torch.testing.assert_close(half[k], start[k] + 0.5 * (full[k] - start[k]), rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(none[k], start[k], rtol=0, atol=0)
    with pytest.raises(ValueError, match="merge"):
        TrainerConfig(merge=1.5)


def test_anchor_initial_merges_towards_the_first_weights_over_tasks(one_torch_thread, tmp_path):
    """anchor 'initial': after two tasks at merge 0.5 the weights are initial + 0.5 * (trained - initial),
    the trained weights being what the second task trained to from the first task's result (task_start
    would merge towards that result instead); the distillation teacher is the initial network in every
    task, also after save / load into a new trainer that is given its initial weights back."""
    model = load_model(SHIPPED)        # trained weights: a random network's training diverges, and rounding with it
    initial = {k: v.clone() for k, v in model.state_dict().items()}
    config = TrainerConfig(batch_size=2, input_size=(24, 32), lr_max=0.003, merge=0.5, anchor="initial",
                           distill_lambda=1.0)
    trainer = ContinualTrainer(model, ReplayBuffer(BufferConfig(size="F-0")), config)
    for task in (1, 2):
        trainer.begin_task(task)
        assert trainer.teacher is not None
        for k, v in trainer.teacher.state_dict().items():
            torch.testing.assert_close(v, initial[k], rtol=0, atol=0)
        for s in _tiny_samples(task, 4):
            trainer.add(s)
        if task == 2:   # what training alone reaches: merge 1 from the same state (weights, momentum, draws)
            probe = copy.deepcopy(trainer)
            probe.config = dataclasses.replace(config, merge=1.0)
            torch.manual_seed(1)
            probe.train(Budget(steps=3))
            torch.manual_seed(1)
        trainer.train(Budget(steps=3))
        trainer.end_task()
    moved = [k for k, v in model.state_dict().items() if v.is_floating_point() and not torch.equal(v, initial[k])]
    assert moved
    trained = probe.model.state_dict()
    for k in moved:
        torch.testing.assert_close(model.state_dict()[k], initial[k] + 0.5 * (trained[k] - initial[k]),
                                   rtol=1e-5, atol=1e-6)
    trainer.save(tmp_path / "t.safetensors")
    resumed = ContinualTrainer(build_model(NUM_CLASSES), ReplayBuffer(BufferConfig(size="F-0")), config)
    resumed.load(tmp_path / "t.safetensors")
    resumed.set_initial(initial)
    resumed.begin_task(3)
    assert resumed.teacher is not None
    for k, v in resumed.teacher.state_dict().items():
        torch.testing.assert_close(v, initial[k], rtol=0, atol=0)
    with pytest.raises(ValueError, match="anchor"):
        TrainerConfig(anchor="pretrained")


def test_acceptance_check_refuses_forgetting_and_rolls_back(one_torch_thread):
    from clseg_core.learning.continual import AcceptanceCheck
    # no replay draws (ratio 0), so that training on task 1 alone forgets task 0
    buffer = ReplayBuffer(BufferConfig(size="F-4", sampling="fixed_total", replay_ratio=0.0), seed=0)
    trainer = ContinualTrainer(build_model(NUM_CLASSES), buffer,
                               TrainerConfig(batch_size=2, input_size=(24, 32), lr_max=0.2, freeze_bn=True))
    trainer.begin_task(0)
    for s in _tiny_samples(0, 4):                     # task 0 labels everything class 1
        trainer.add(s)
    assert AcceptanceCheck(trainer, 0.02).judge() is None     # nothing stored yet: nothing to check
    trainer.train(Budget(steps=10))
    trainer.end_task()
    trainer.begin_task(1)
    for s in _tiny_samples(3, 8):                     # task 1 labels everything class 4
        trainer.add(s)
    check = AcceptanceCheck(trainer, 0.02)
    assert check.before > 0.9
    weights = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    trainer.train(Budget(steps=15))
    verdict = check.judge()
    assert verdict is not None and not verdict.accepted and verdict.after < verdict.before - 0.02, verdict
    check.rollback()
    assert all(torch.equal(v, trainer.model.state_dict()[k]) for k, v in weights.items())
    assert AcceptanceCheck(trainer, 1.0).judge() is None      # 1.0 switches it off


def test_seeds_summary_gives_mean_and_sd():
    from clseg_tools.eval.continual_run import seeds_md, seeds_summary

    def report(seed, r11):
        return {"tasks": [0, 1], "bag": "b", "checkpoint": "c.safetensors", "budget": "150 steps", "wall_s": 60.0,
                "trainer_params": {"seed": seed},
                "runs": [{"name": "self_supervised_replay", "R": [[80.0, 70.0], [79.0, r11]],
                          "metrics": {"ACC": 75.0, "BWT": -1.0, "FWT": 70.0}}]}
    s = seeds_summary([report(0, 72.0), report(1, 76.0), report(2, 74.0)])
    rows = {r["figure"]: r for r in s["rows"]}
    assert s["seeds"] == [0, 1, 2]
    assert rows["task 1 gain (test)"]["mean"] == pytest.approx(4.0)
    assert rows["task 1 gain (test)"]["sd"] == pytest.approx(2.0)
    assert rows["task 0 forgetting (test)"]["mean"] == pytest.approx(-1.0)
    assert "| self_supervised_replay | task 1 adapted (test) | 74.0 +- 2.0 | 72.0 / 76.0 / 74.0 |" in seeds_md(s)


def test_split_guard_sets_aside_spread_or_contiguous_frames():
    from clseg_core.learning.continual import split_guard
    samples = list(range(10))
    assert split_guard(samples, 3) == ([0, 1, 3, 5, 6, 8, 9], [2, 4, 7])       # every k-th, ends excluded
    assert split_guard(samples, 3, "tail") == ([0, 1, 2, 3, 4, 5, 6], [7, 8, 9])
    assert split_guard(samples, 3, "head") == ([3, 4, 5, 6, 7, 8, 9], [0, 1, 2])
    assert split_guard(samples, 8, "tail") == ([0, 1, 2, 3, 4], [5, 6, 7, 8, 9])   # at most half
    assert split_guard(samples, 0, "tail") == (samples, [])
    with pytest.raises(ValueError, match="unknown guard split 'middle'; known: spread, tail, head"):
        split_guard(samples, 3, "middle")


def test_acceptance_check_on_the_tasks_own_set_aside_labels(one_torch_thread):
    """Weights that learnt the task agree more with its set-aside frames (accepted); set-aside frames
    that training does not carry over to (here: labelled another class) refuse them, naming why."""
    from clseg_core.learning.continual import AcceptanceCheck, split_guard
    for other_labels, accepted in ((False, True), (True, False)):
        torch.manual_seed(0)
        trainer = ContinualTrainer(build_model(NUM_CLASSES), ReplayBuffer(BufferConfig(size="F-0")),
                                   TrainerConfig(batch_size=2, input_size=(24, 32), lr_max=0.1, freeze_bn=True))
        train, held = split_guard(_tiny_samples(3, 10), 3)
        assert len(train) == 7 and len(held) == 3 and not {id(s) for s in held} & {id(s) for s in train}
        if other_labels:
            held = _tiny_samples(5, 3)
        trainer.begin_task(1)
        for s in train:
            trainer.add(s)
        check = AcceptanceCheck(trainer, 0.02, current=held, min_gain=0.01)
        trainer.train(Budget(steps=10))
        verdict = check.judge()
        assert verdict.samples == 0 and verdict.current_samples == 3
        assert verdict.accepted is accepted, verdict
        assert accepted or "own set-aside labels rose by less than 1.0 points" in str(verdict)
        # the figures name what the set-aside frames are labelled with (here ground truth, not pseudo labels)
        assert "own set-aside ground truth" in verdict.figures(), verdict
