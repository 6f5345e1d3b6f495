"""Parameters of clseg_nodes/trainer, and the core configurations they make (`core_configs`), which the
node and the ROS-free tools (`./clseg eval`'s supervised track, `bench adapt`) share.

The defaults are the thesis's (25 epochs per task at the full training size: about an hour per task
on 2 cores); `params/trainer.yaml` is what `./clseg eval` and `./clseg demo` run."""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

from clseg_core.common.paths import ROOT, SHIPPED_CHECKPOINT
from clseg_nodes.params import Param, ParamTable

if TYPE_CHECKING:
    from clseg_core.learning.continual import Budget, TrainerConfig
    from clseg_core.learning.replay_buffer import BufferConfig

PARAMS = ParamTable("trainer", [
    Param("checkpoint", str(SHIPPED_CHECKPOINT), "Initial weights (default: the shipped checkpoint)", read_only=True,
          shown_default=str(SHIPPED_CHECKPOINT.relative_to(ROOT))),
    Param("output_dir", "runs/trainer", "Checkpoints, buffer and logs", read_only=True),
    Param("resume", True, "Continue from output_dir/latest.safetensors and its buffer", read_only=True),
    Param("label_source", "pseudo_label", "What a task is trained on", choices=("pseudo_label", "ground_truth"), read_only=True,
          doc="`ground_truth`: the frames' own labels (the supervised track)."),
    Param("pseudo_label_mode", "hindsight", "Which pseudo labels", choices=("hindsight", "online", "any"), read_only=True,
          doc="`hindsight` reads `pseudo_labels/hindsight`; `online` / `any` read `pseudo_labels`."),
    Param("min_confidence", 0.0, "Ignore pseudo-label pixels below this confidence",
          range=(0.0, 1.0), read_only=True),
    Param("budget_epochs", 25.0, "Epochs per task", range=(0.0, 1e4), read_only=True,
          doc="The first positive of `budget_steps`, `budget_seconds`, `budget_epochs` counts."),
    Param("budget_steps", 0, "Optimizer steps per task", range=(0, 10**9), read_only=True),
    Param("budget_seconds", 0.0, "Seconds per task", range=(0.0, 1e7), read_only=True),
    Param("batch_size", 8, "Batch size", range=(2, 1024), read_only=True),
    Param("lr_max", 0.05, "Peak learning rate (OneCycle)", range=(0.0, 10.0), read_only=True),
    Param("lr_start", 1e-5, "Initial learning rate", range=(0.0, 10.0), read_only=True),
    Param("pct_start", 0.3, "Warm-up fraction", range=(0.01, 0.99), read_only=True),
    Param("momentum", 0.9, "SGD momentum", range=(0.0, 1.0), read_only=True),
    Param("weight_decay", 4e-5, "SGD weight decay", range=(0.0, 1.0), read_only=True),
    Param("input_height", 240, "Training height", range=(16, 4096), read_only=True),
    Param("input_width", 320, "Training width", range=(16, 4096), read_only=True),
    Param("crop_height", 0, "Random crop height (0 = none)", range=(0, 4096), read_only=True,
          doc="`params/trainer.yaml` uses 160x224 crops: twice the images/s of full 240x320 frames."),
    Param("crop_width", 0, "Random crop width (0 = none)", range=(0, 4096), read_only=True),
    Param("freeze_bn", False, "Keep BatchNorm statistics while training", read_only=True,
          doc="One room's statistics would replace those of the whole pre-training set."),
    Param("distill_lambda", 0.0, "Weight of distillation from the task's initial network",
          range=(0.0, 1e3), read_only=True,
          doc="KL(network at the task's start ‖ network) on every pixel of every trained image (LwF; the thesis's "
              "soft-teacher term, here on current and replayed images)."),
    Param("distill_pixels", "all", "Where distillation applies on the current task's images",
          choices=("all", "unlabelled"), read_only=True,
          doc="`all`: every pixel; `unlabelled`: only the pixels the task's labels leave out (below `min_confidence`, "
              "or no label), so that where a label is the label alone is learned. Replayed images: every pixel."),
    Param("merge", 1.0, "Share of a task's trained weight change that its final weights keep", range=(0.0, 1.0),
          read_only=True,
          doc="At the end of a task's training every weight becomes start + merge * (trained - start), the start "
              "being the weights the task began with (weight-space ensembling, WiSE-FT). 1 keeps the trained "
              "weights. Checkpoints written during training (`checkpoint_interval`) hold the unmerged weights."),
    Param("anchor", "task_start", "What distillation and merge pull a task towards", choices=("task_start", "initial"),
          read_only=True,
          doc="`task_start`: the weights the task began with, so each room's change is bounded but the changes add "
              "up over rooms; `initial`: the trainer's initial weights (`checkpoint`, also after a resume), so with "
              "merge < 1 the distance from the pre-trained network stays bounded however many rooms come. The teacher of "
              "`distill_lambda` and of the teacher replay labels is then the initial network too."),
    Param("buffer_task_dependent", True, "One memory per task", read_only=True),
    Param("buffer_size", "P-10", "Replay buffer size: 'P-<percent>' or 'F-<count>'", read_only=True,
          doc="`F-<n>` a fixed count, `F-0` no replay."),
    Param("buffer_fill", "random", "Filling strategy", read_only=True,
          choices=("random", "highest_loss", "lowest_loss", "highest_uncertainty", "lowest_uncertainty", "coverage",
                   "label_stats")),
    Param("buffer_sampling", "adaptive", "Sampling strategy", choices=("adaptive", "fixed_task", "fixed_total"),
          read_only=True,
          doc="Decides for every batch slot whether it is replayed and from which task (adaptive: the current and "
              "every stored task equally likely)."),
    Param("replay_ratio", 0.2, "Replayed share for the fixed strategies", range=(0.0, 1.0), read_only=True,
          doc="fixed_task: per stored task; fixed_total: all stored tasks together."),
    Param("replay_augment", True, "Augment replayed samples", read_only=True),
    Param("replay_label_type", "stored", "Labels of replayed samples", choices=("stored", "hard_teacher", "soft_teacher"), read_only=True),
    Param("teacher_lambda", 1.0, "Soft-teacher loss weight", range=(0.0, 1e3), read_only=True),
    Param("pretrain_bag", "", "Bag of the pre-training task (ground truth; '' = none)", read_only=True,
          doc="Its labelled training frames fill the buffer as task 0."),
    Param("checkpoint_interval", 0, "Steps between checkpoints (0 = task end only)", range=(0, 10**9), read_only=True),
    Param("settle_time", 10.0, "Quiet seconds after a task end before training, unless every hindsight label is in",
          range=(0.0, 3600.0), read_only=True,
          doc="A fallback: a task is trained as soon as all of its hindsight labels have arrived (each carries the "
              "pass's total, PseudoLabel.task_label_count). Only when some never come (online labels, a lost "
              "message) does the trainer wait for this much quiet; longer than the largest gap between two "
              "hindsight labels (with the dense CRF 0.4-1 s, up to 3 s on a loaded 2-core machine)."),
    Param("label_timeout", 120.0, "Seconds to wait for a task's first label", range=(0.0, 36000.0), read_only=True,
          doc="After the task's end: the hindsight pass refines the map and ray-casts first."),
    Param("min_samples", 4, "Fewest samples to train a task", range=(2, 10**6), read_only=True),
    Param("accept_max_drop", 0.02, "Largest accuracy drop on earlier tasks' guard frames at which a task's new "
          "weights are still swapped in (1 = always)", range=(0.0, 1.0), read_only=True,
          doc="The acceptance check, see below."),
    Param("accept_min_gain", 0.0, "Least rise of agreement with the task's own set-aside pseudo labels at which "
          "its weights are swapped in (< 0 = off)", range=(-1.0, 1.0), read_only=True),
    Param("guard_size", 16, "Per task, labelled frames set aside (never trained on) to judge later tasks' weights; "
          "0 = judge on the replay buffer", range=(0, 10**5), read_only=True),
    Param("guard_split", "spread", "Which of the task's own frames are set aside to judge its weights: every k-th "
          "('spread'), the last ('tail') or the first ('head') guard_size", read_only=True,
          choices=("spread", "tail", "head"),
          doc="A spread guard frame has a near twin one frame away in training, so agreement with it rises with any "
              "fitting; a contiguous block (tail, head) holds views the training has no twin of."),
    Param("device", "cpu", "Torch device of the training: 'cpu', 'cuda' or 'cuda:N'", read_only=True,
          doc="E.g. a trainer host with a GPU, see [two_hosts.md](../two_hosts.md); without one it falls back to "
              "the CPU with a warning."),
    Param("threads", 2, "Torch threads of the training thread", range=(1, 64), read_only=True),
    Param("seed", 0, "Random seed (buffer, crops, augmentation, batch order)", range=(0, 2**31 - 1), read_only=True),
    Param("status_period", 2.0, "Seconds between status messages", range=(0.1, 3600.0), read_only=True),
    Param("hmac_key", "", "Key file or environment variable: sign checkpoints ('' = unsigned)", read_only=True),
    Param("ack_frames", False, "Acknowledge frames on frame_acks"),
], summary="All read-only but `ack_frames`. The defaults are the thesis's; `params/trainer.yaml` is what "
           "`./clseg eval` and `./clseg demo` use on 2 cores (300 steps of 160x224 crops, lr_max 0.003, "
           "freeze_bn, distill_lambda 1 where no confident pseudo label is (distill_pixels unlabelled), merge 0.7 "
           "towards the initial weights (anchor), min_confidence 0.7).")


def core_configs(values: dict[str, Any], no_replay: bool = False) -> tuple[TrainerConfig, BufferConfig, Budget]:
    """TrainerConfig, BufferConfig and Budget from resolved trainer parameters (`PARAMS.resolve`)."""
    from clseg_core.learning.continual import Budget, TrainerConfig   # torch: only where configs are made
    from clseg_core.learning.replay_buffer import BufferConfig
    v = values
    crop = (int(v["crop_height"]), int(v["crop_width"])) if v["crop_height"] and v["crop_width"] else None
    trainer = TrainerConfig(batch_size=int(v["batch_size"]), lr_max=float(v["lr_max"]), lr_start=float(v["lr_start"]),
                            pct_start=float(v["pct_start"]), momentum=float(v["momentum"]),
                            weight_decay=float(v["weight_decay"]),
                            input_size=(int(v["input_height"]), int(v["input_width"])), crop_size=crop,
                            min_confidence=float(v["min_confidence"]), freeze_bn=bool(v["freeze_bn"]),
                            distill_lambda=float(v["distill_lambda"]), merge=float(v["merge"]),
                            anchor=str(v["anchor"]), distill_pixels=str(v["distill_pixels"]),
                            seed=int(v["seed"]))
    buffer = BufferConfig(task_dependent=bool(v["buffer_task_dependent"]),
                          size="F-0" if no_replay else str(v["buffer_size"]), fill=str(v["buffer_fill"]),
                          sampling=str(v["buffer_sampling"]), replay_ratio=float(v["replay_ratio"]),
                          augment=bool(v["replay_augment"]), label_type=str(v["replay_label_type"]),
                          teacher_lambda=float(v["teacher_lambda"]))
    steps, seconds = int(v["budget_steps"]), float(v["budget_seconds"])
    budget = Budget(steps=steps) if steps else Budget(seconds=seconds) if seconds else \
        Budget(epochs=float(v["budget_epochs"]))
    return trainer, buffer, budget
