"""trainer: the background replay trainer (thesis chapters 3 and 5) that closes the loop.

It collects (colour image, label) pairs of the current task — pseudo labels from `/pseudo_labels`
on the self-supervised track, or the frames' ground truth on the supervised track — and, when a
task has ended (TaskEvent end, or the StartTask service) and it holds every hindsight label of the
task (PseudoLabel.task_label_count), or its labels have stopped arriving for `settle_time`, trains
Fast-SCNN on them mixed with the replay buffer (clseg_core.learning.continual) in a background thread,
so the executor never blocks. Test-split frames (FrameMeta.split) are never trained on. After the task
it fills the buffer, writes the weights, the optimizer state and the buffer to `output_dir` (a restart
continues from there) and publishes the checkpoint, which the segmentation node swaps in: its next
predictions feed the map.

Subscribed topics
  frames/colour (clseg_msgs/RGBDFrame)          colour images (and ground truth) of every frame (pose intake's
                                                frames without depth and prediction).
  frame_meta (clseg_msgs/FrameMeta)             train/test split of each frame (test frames are skipped).
  pseudo_labels/hindsight (clseg_msgs/PseudoLabel)  labels of the self-supervised track (pseudo_label_mode
                                                hindsight, the default); `pseudo_labels` for online / any.
  task_events (clseg_msgs/TaskEvent, latched)   task boundaries.
Published topics
  checkpoints (clseg_msgs/Checkpoint, reliable, transient local)  weights, every
                                                `checkpoint_interval` steps and at each task end.
  trainer/status (clseg_msgs/TrainerStatus)     task, step, loss, samples, buffer, images/s, every
                                                status_period (latched: the last one reaches late joiners).
  /diagnostics (diagnostic_msgs/DiagnosticArray) the same, for rqt_robot_monitor.
  frame_acks (clseg_msgs/FrameAck)              with ack_frames: every frame once it is stored or skipped.
Services
  ~/start_task (clseg_msgs/StartTask)           end the current task (it is trained) and begin a new one.
  ~/save_checkpoint (clseg_msgs/SaveCheckpoint) write the current weights and publish them.
Parameters: the table in clseg_nodes/params/trainer.py (the node declares from it; reference page:
docs/nodes/trainer.md)."""
from __future__ import annotations

import array
import shutil
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import Header

from clseg_core.common.run_events import RunEvents
from clseg_core.io.bag_io import SPLIT_TEST, SPLIT_TRAIN
from clseg_core.learning.checkpoint import load_hmac_key, load_weights, sha256_hex, sign
from clseg_core.learning.continual import (AcceptanceCheck, ContinualTrainer, ground_truth_samples,
                                  split_guard)
from clseg_core.learning.fast_scnn import ARCHITECTURE, build_model
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.learning.replay_buffer import BufferConfig, EncodedImage, ReplayBuffer, Sample, make_sample, summary
from clseg_core.learning.segmenter import resize_image, resize_labels, resize_topk
from clseg_core.common.torch_device import resolve_device
from clseg_msgs.msg import Checkpoint, FrameAck, FrameMeta, PseudoLabel, RGBDFrame, TaskEvent, TrainerStatus
from clseg_msgs.srv import SaveCheckpoint, StartTask
from clseg_nodes.conversions.core import ConversionError, image_to_array, msg_to_probabilities, stamp_ns
from clseg_nodes.params.trainer import PARAMS, core_configs
from clseg_nodes.runtime.node import PipelinePublisher, declare_table, run, steady_clock
from clseg_nodes.qos import LATCHED, pipeline

MAX_PENDING_IMAGES = 2000  # colour images waiting for their pseudo label (oldest dropped beyond)


@dataclass
class TaskState:
    samples: dict[int, tuple[int | None, Sample]] = field(default_factory=dict)  # frame_index -> (stamp, Sample)
    ended_at: float | None = None      # monotonic time of the end event
    last_label_at: float = 0.0
    first_label_wall: float | None = None
    last_label_wall: float | None = None
    hindsight_received: int = 0        # hindsight labels of the task that arrived, usable or not
    hindsight_expected: int = 0        # PseudoLabel.task_label_count: the pass's total (0 = not known)

    def all_labels_in(self) -> bool:
        return 0 < self.hindsight_expected <= self.hindsight_received


class TrainerNode(Node):
    def __init__(self) -> None:
        super().__init__("trainer")
        self.events = RunEvents.from_env(self.get_name())   # facts for tools (clseg_core.common.run_events)
        p = declare_table(self, PARAMS)
        config, buffer_config, self.budget = core_configs(p)
        ckpt, device, seed, key_spec = p["checkpoint"], p["device"], p["seed"], p["hmac_key"]
        resume, status_period = p["resume"], p["status_period"]
        self.out = Path(p["output_dir"])
        self.label_source, self.pl_mode, self.threads = p["label_source"], p["pseudo_label_mode"], p["threads"]
        self.pretrain_bag, self.interval, self.settle = p["pretrain_bag"], p["checkpoint_interval"], p["settle_time"]
        self.label_timeout, self.min_samples = p["label_timeout"], p["min_samples"]
        self.accept_max_drop, self.accept_min_gain = p["accept_max_drop"], p["accept_min_gain"]
        self.guard_size, self.guard_split, self.ack_frames = p["guard_size"], p["guard_split"], p["ack_frames"]
        self.hmac_key = load_hmac_key(key_spec) if key_spec else None
        self.input_size = config.input_size

        torch.set_num_threads(self.threads)
        device, why = resolve_device(device)
        if why:
            self.get_logger().warning(why)
        model = build_model(NUM_CLASSES)
        self.out.mkdir(parents=True, exist_ok=True)
        latest = self.out / "latest.safetensors"
        buffer_dir = self.out / "buffer"
        guard_config = BufferConfig(size=f"F-{max(self.guard_size, 1)}", fill="random")
        self.guard = ReplayBuffer(guard_config, seed)
        if resume and latest.exists() and (self.out / "guard" / "index.json").exists():
            self.guard = ReplayBuffer.load(self.out / "guard", guard_config, seed)
        if resume and latest.exists():
            buffer = ReplayBuffer.load(buffer_dir, buffer_config, seed) if (buffer_dir / "index.json").exists() \
                else ReplayBuffer(buffer_config, seed)
            self.trainer = ContinualTrainer(model, buffer, config, device=device)
            self.trainer.load(latest)
            if config.anchor == "initial":   # the anchor is the first weights, not the resumed ones
                initial = build_model(NUM_CLASSES)
                load_weights(initial, Path(ckpt), ARCHITECTURE, NUM_CLASSES)
                self.trainer.set_initial(initial.state_dict())
            self.get_logger().info(f"resumed from {latest}: step {self.trainer.step}, version {self.trainer.version}, "
                                   f"tasks done {self.trainer.tasks_done}, buffer {summary(buffer)}")
        else:
            load_weights(model, Path(ckpt), ARCHITECTURE, NUM_CLASSES)
            self.trainer = ContinualTrainer(model, ReplayBuffer(buffer_config, seed), config, device=device)
            self.get_logger().info(f"starting from {ckpt} (training on {device})")

        self.lock = threading.Lock()       # held during a weight update and while saving
        self.state_lock = threading.Lock()  # tasks, pending images
        self.tasks: dict[int, TaskState] = {}
        self.current_task: int | None = None
        # stamp -> (task, frame index, resized image, encoded as its sample will store it): a frame
        # waits for its pseudo label, in hindsight mode until its task ends; encoded, 2000 waiting
        # 320x240 frames take ~60 MB, not 460.
        self.images: dict[int, tuple[int, int, EncodedImage]] = {}
        self.splits: dict[int, int] = {}
        self.skipped_test = 0
        self.phase = "idle"
        self.last_task_done = max(self.trainer.tasks_done) if self.trainer.tasks_done else -1
        self.recent: list[dict] = []
        self.published_version = 0
        self.training_state: TaskState | None = None  # the task being trained (label times for latencies)
        self._stop = threading.Event()
        if resume:
            self._resume_pending()

        self.pub_ckpt = self.create_publisher(Checkpoint, "checkpoints", LATCHED)
        self.pub_status = self.create_publisher(TrainerStatus, "trainer/status", LATCHED)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", QoSProfile(depth=10))
        self.pub_ack = PipelinePublisher(self, FrameAck, "frame_acks", pipeline(100))
        # frames/colour: pose intake's frames without depth and prediction (never read here).
        self.create_subscription(RGBDFrame, "frames/colour", self._on_frame, pipeline(50))
        self.create_subscription(FrameMeta, "frame_meta", self._on_meta, QoSProfile(depth=200))
        # Hindsight labels only (the default) come on a topic of their own: the online ones, one per frame,
        # need not cross to a trainer on another machine.
        labels_topic = "pseudo_labels/hindsight" if self.pl_mode == "hindsight" else "pseudo_labels"
        self.create_subscription(PseudoLabel, labels_topic, self._on_pseudo, pipeline(500))
        self.create_subscription(TaskEvent, "task_events", self._on_task, LATCHED)
        self.create_service(StartTask, "~/start_task", self._srv_start_task)
        self.create_service(SaveCheckpoint, "~/save_checkpoint", self._srv_save)
        self.create_timer(status_period, self._publish_status, clock=steady_clock())
        if resume and latest.exists():
            self._publish_checkpoint(latest)
        self._worker = threading.Thread(target=self._work, daemon=True)
        self._worker.start()
        self.get_logger().info(
            f"replay trainer: {self.label_source} labels, budget {self.budget} per task, batch {config.batch_size}, "
            f"{self.input_size[0]}x{self.input_size[1]}{f' crops {config.crop_size[0]}x{config.crop_size[1]}' if config.crop_size else ''}, buffer {buffer_config.size} "
            f"{'task dependent' if buffer_config.task_dependent else 'task independent'}, fill {buffer_config.fill}, "
            f"sampling {buffer_config.sampling}, labels {buffer_config.label_type}, {self.threads} thread(s), "
            f"output {self.out}")

    # --- inputs ----------------------------------------------------------------------------
    def _task(self, task_id: int) -> TaskState:
        if task_id not in self.tasks:
            self.tasks[task_id] = TaskState()
            if self.current_task is None or task_id > self.current_task:
                self.current_task = task_id
        return self.tasks[task_id]

    def _on_meta(self, msg: FrameMeta) -> None:
        with self.state_lock:
            self.splits[stamp_ns(msg.header.stamp)] = int(msg.split)
            if len(self.splits) > 20000:
                self.splits.pop(next(iter(self.splits)))

    def _is_test(self, stamp: int | None) -> bool:
        return stamp is not None and self.splits.get(stamp, SPLIT_TRAIN) == SPLIT_TEST

    # --- a task's samples survive a crash during its training --------------------------------
    def _pending_dir(self, task: int) -> Path:
        return self.out / "pending" / f"task_{task:02d}"

    def _persist_pending(self, task: int, samples: list) -> None:
        """Before training, the task's samples go to disk: a trainer killed mid-training (kill -9,
        power) trains the task again on restart instead of losing its labels, which nobody resends."""
        try:
            pending = ReplayBuffer(BufferConfig(size=f"F-{len(samples)}", fill="random"), 0)
            pending.add_task(task, samples)
            pending.save(self._pending_dir(task))
        except (OSError, ValueError) as exc:
            self.get_logger().warning(f"task {task}: its samples could not be persisted ({exc}); a crash during "
                                      "training would lose them")

    def _resume_pending(self) -> None:
        root = self.out / "pending"
        for folder in sorted(root.glob("task_*")) if root.is_dir() else []:
            task = int(folder.name.split("_")[1])
            if task in self.trainer.tasks_done:
                shutil.rmtree(folder, ignore_errors=True)
                continue
            try:
                samples = sorted(ReplayBuffer.load(folder).samples, key=lambda smp: smp.frame_index)
            except (OSError, ValueError) as exc:
                self.get_logger().error(f"task {task}: persisted samples in {folder} cannot be read ({exc}); "
                                        "the task is not trained again")
                continue
            state = self._task(task)
            state.samples = {smp.frame_index: (None, smp) for smp in samples}
            state.ended_at = time.monotonic()
            self.get_logger().info(f"task {task}: {len(samples)} samples persisted before a restart; training it again "
                                   f"from {self.out / 'latest.safetensors'}")

    def _on_frame(self, msg: RGBDFrame) -> None:
        stamp = stamp_ns(msg.header.stamp)
        task = int(msg.task_id)
        stored = False
        try:
            if task in self.trainer.tasks_done:
                self.get_logger().warning(f"frames of task {task}, which is trained already (in {self.out}); they are "
                                          "not used. Use another output_dir or resume:=false to train it again",
                                          throttle_duration_sec=30.0)
                return
            with self.state_lock:
                state = self._task(task)
            color = resize_image(np.ascontiguousarray(image_to_array(msg.color)[..., :3]), self.input_size)
            if self.label_source == "ground_truth":
                if not msg.ground_truth.height:
                    self.get_logger().warning(f"frame {msg.frame_index} has no ground truth; label_source "
                                              "'ground_truth' needs it", throttle_duration_sec=10.0)
                    return
                gt = resize_labels(image_to_array(msg.ground_truth), self.input_size)
                sample = make_sample(task, msg.frame_index, color, label=gt, label_source="ground_truth")
                with self.state_lock:
                    self._store(state, stamp, sample)
                stored = True
            else:
                encoded = EncodedImage.of(color)
                with self.state_lock:
                    self.images[stamp] = (task, int(msg.frame_index), encoded)
                    while len(self.images) > MAX_PENDING_IMAGES:
                        self.images.pop(next(iter(self.images)))
        except (ConversionError, ValueError) as exc:
            self.get_logger().warning(f"frame {msg.frame_index} not used: {exc}")
        finally:
            if self.ack_frames:
                self.pub_ack.publish(FrameAck(header=msg.color.header, frame_index=msg.frame_index,
                                              node_name=self.get_fully_qualified_name(), dropped=False,
                                              reason="" if stored else "not stored"))

    def _on_pseudo(self, msg: PseudoLabel) -> None:
        if self.label_source != "pseudo_label":
            return
        if self.pl_mode != "any" and int(msg.mode) != (PseudoLabel.MODE_HINDSIGHT if self.pl_mode == "hindsight"
                                                       else PseudoLabel.MODE_ONLINE):
            return
        stamp = stamp_ns(msg.header.stamp)
        with self.state_lock:
            if int(msg.mode) == PseudoLabel.MODE_HINDSIGHT:
                # Counted before anything can reject it: the task is trained once the whole pass is in.
                counted = self._task(int(msg.task_id))
                counted.hindsight_received += 1
                counted.hindsight_expected = max(counted.hindsight_expected, int(msg.task_label_count))
                counted.last_label_at = time.monotonic()
            # A frame gets one hindsight label: its image is not needed afterwards.
            entry = self.images.pop(stamp, None) if self.pl_mode == "hindsight" else self.images.get(stamp)
            if int(msg.task_id) in self.trainer.tasks_done:
                return
        if entry is None:
            self.get_logger().warning(f"pseudo label of frame {msg.frame_index}: its colour image never arrived on "
                                      "'frames'; skipped", throttle_duration_sec=10.0)
            return
        task, index, color = entry
        try:
            ids, probs = msg_to_probabilities(msg.top_k)
            ids, probs = resize_topk(ids, self.input_size), resize_topk(probs, self.input_size)
            sample = make_sample(task, index, color, top_ids=ids[:3], top_probs=probs[:3], label_source="pseudo_label")
        except (ConversionError, ValueError) as exc:
            self.get_logger().warning(f"pseudo label of frame {msg.frame_index} not used: {exc}")
            return
        with self.state_lock:
            self._store(self._task(task), stamp, sample)

    def _store(self, state: TaskState, stamp: int, sample) -> None:
        state.samples[sample.frame_index] = (stamp, sample)
        state.last_label_at = time.monotonic()
        now = time.time()
        state.last_label_wall = now
        if state.first_label_wall is None:
            state.first_label_wall = now

    def _on_task(self, msg: TaskEvent) -> None:
        with self.state_lock:
            state = self._task(int(msg.task_id))
            if msg.event == TaskEvent.EVENT_END and state.ended_at is None:
                state.ended_at = time.monotonic()
                wait = (f"training after {self.settle:.1f} s without new labels" if state.samples else
                        f"waiting up to {self.label_timeout:.0f} s for its first label")
                self.get_logger().info(f"task {msg.task_id} ('{msg.task_name}') ended: {len(state.samples)} samples so "
                                       f"far; {wait}")
            elif msg.event == TaskEvent.EVENT_START:
                self.get_logger().info(f"task {msg.task_id} ('{msg.task_name}') started")

    # --- training thread -------------------------------------------------------------------
    def _ready_task(self) -> int | None:
        with self.state_lock:
            now = time.monotonic()
            for t in sorted(self.tasks):
                s = self.tasks[t]
                if t in self.trainer.tasks_done or s.ended_at is None:
                    continue
                if s.all_labels_in():       # the pass said how many: no timing decides what is trained on
                    return t
                if not s.samples:           # the hindsight labels come only after the map is refined
                    if now - s.ended_at >= self.label_timeout:
                        return t
                elif now - max(s.ended_at, s.last_label_at) >= self.settle:
                    if s.hindsight_expected:
                        self.get_logger().warning(
                            f"task {t}: {s.hindsight_received} of its {s.hindsight_expected} hindsight labels "
                            f"arrived, then none for {self.settle:.1f} s (settle_time); training on those")
                    return t
                return None  # tasks are trained in order
        return None

    def _work(self) -> None:
        torch.set_num_threads(self.threads)
        try:
            if self.pretrain_bag and 0 not in self.trainer.buffer.tasks:
                self._fill_pretrain(Path(self.pretrain_bag))
            while not self._stop.is_set():
                task = self._ready_task()
                if task is None:
                    self._stop.wait(0.2)
                    continue
                self._train_task(task)
        except Exception as exc:  # noqa: BLE001 - the node keeps serving; the log says what failed
            self.phase = "failed"
            self.get_logger().error(f"training stopped: {type(exc).__name__}: {exc}")

    def _fill_pretrain(self, bag: Path) -> None:
        self.phase = "loading"
        t0 = time.monotonic()
        samples = ground_truth_samples(bag, self.input_size, task_id=0)
        if not samples:
            self.get_logger().warning(f"pretrain_bag {bag} has no labelled training frames; task 0 is not replayed")
            return
        self.trainer.begin_task(0)
        for s in samples:
            self.trainer.add(s)
        kept = self.trainer.end_task()
        stored = {id(s) for s in kept}
        self._add_guard(0, split_guard([s for s in samples if id(s) not in stored], self.guard_size)[1])
        self._save_buffer()
        self.phase = "idle"
        self.get_logger().info(f"pre-training task 0: {len(kept)} of {len(samples)} ground-truth frames of {bag} in the "
                               f"buffer ({time.monotonic() - t0:.1f} s); buffer {summary(self.trainer.buffer)}")

    def _train_task(self, task: int) -> None:
        with self.state_lock:
            state = self.tasks[task]
            # the split is looked up only now: frame_meta may arrive after the frame itself
            entries = sorted(state.samples.values(), key=lambda e: e[1].frame_index)
            samples = [smp for stamp, smp in entries if not self._is_test(stamp)]
            self.skipped_test += len(entries) - len(samples)
            state.samples = {}
        if len(entries) != len(samples):
            self.get_logger().info(f"task {task}: {len(entries) - len(samples)} test-split frames left out of training")
        if len(samples) < self.min_samples:
            self.get_logger().warning(f"task {task}: only {len(samples)} samples (min_samples {self.min_samples}); "
                                      "not trained")
            self.trainer.tasks_done.append(task)
            self.last_task_done = task
            return
        self._persist_pending(task, samples)
        samples, held = split_guard(samples, self.guard_size, self.guard_split)
        self.phase = "training"
        self.training_state = state
        self.trainer.begin_task(task)
        for s in samples:
            self.trainer.add(s)
        aside = f"; {len(held)} set aside to judge later tasks' weights" if held else ""
        if self.trainer.config.merge < 1.0:
            towards = "the initial weights" if self.trainer.config.anchor == "initial" else "the task's start"
            aside += f"; keeps {self.trainer.config.merge:g} of the weight change from {towards} (merge)"
        self.get_logger().info(f"task {task}: training on {len(samples)} samples + replay ({summary(self.trainer.buffer)}),"
                               f" budget {self.budget}{aside}")

        planned = self.trainer.planned_steps(self.budget)
        check = AcceptanceCheck(self.trainer, self.accept_max_drop, lock=self.lock,
                                guard=self.guard.samples if self.guard_size > 0 else None, current=held,
                                min_gain=self.accept_min_gain if self.accept_min_gain >= 0 else None)

        def on_step(rec: dict) -> None:
            self.recent.append(rec)
            if self.interval and rec["step"] % self.interval == 0 and rec["task_step"] != planned:
                self._checkpoint(self.out / "steps" / f"step_{rec['step']:07d}.safetensors",
                                 {"train_loss": rec["loss"], "task_end": 0.0},
                                 with_optimizer=False)

        result = self.trainer.train(self.budget, should_stop=self._stop.is_set, on_step=on_step, lock=self.lock)
        if result.stopped:
            self.get_logger().warning(f"task {task}: training interrupted after {result.steps} steps")
            return
        self.phase = "publishing"
        # task_end: the segmentation node's swap_policy 'task_end' swaps in only these (and manual saves)
        metrics = {"train_loss": result.loss, "images_per_s": result.images_per_s, "task_end": 1.0}
        verdict = ""
        judged = check.judge()
        if judged is not None:
            metrics.update(guard_acc_before=judged.before, guard_acc_after=judged.after, accepted=float(judged.accepted),
                           own_agreement_before=judged.current_before, own_agreement_after=judged.current_after)
            if not judged.accepted:
                refused = self._checkpoint(self.out / f"task_{task:02d}.refused.safetensors", metrics, publish=False,
                                           bump=False, with_optimizer=False)
                check.rollback()
                self.get_logger().warning(
                    f"task {task}: new weights refused ({judged.reason}): {judged.figures()}; kept as "
                    f"{refused.name if refused else '-'}, the previous weights stay in use")
                verdict = "; REFUSED, previous weights republished"
            else:
                verdict = f"; {judged}"
        path = self._checkpoint(self.out / f"task_{task:02d}.safetensors", metrics)
        self.trainer.end_task()
        self._add_guard(task, held)
        self._save_buffer()
        self._checkpoint(self.out / "latest.safetensors", metrics, publish=False, bump=False)
        self.last_task_done = task
        shutil.rmtree(self._pending_dir(task), ignore_errors=True)
        self.phase = "idle"
        now = time.time()
        latency = now - state.last_label_wall if state.last_label_wall else float("nan")
        latency_first = now - state.first_label_wall if state.first_label_wall else float("nan")
        self.get_logger().info(
            f"task {task} trained: {result.steps} steps, {result.images} images ({result.replayed} replayed), loss "
            f"{result.loss:.4f}, {result.images_per_s:.2f} images/s; checkpoint version {self.trainer.version} "
            f"published ({path.name if path else 'not written'}) {latency:.1f} s after the task's last label ({latency_first:.1f} s after its first); "
            f"buffer {summary(self.trainer.buffer)}{verdict}")
        self.events.emit("task_trained", task=int(task), steps=int(result.steps), images=int(result.images),
                         images_per_s=round(float(result.images_per_s), 3), version=int(self.trainer.version),
                         after_last_label_s=round(latency, 3), after_first_label_s=round(latency_first, 3),
                         refused="REFUSED" in verdict)
        self._publish_status()

    def _add_guard(self, task: int, held: list) -> None:
        if held and task not in self.guard.tasks:
            self.guard.add_task(task, held)

    def _save_buffer(self) -> None:
        try:
            self.trainer.buffer.save(self.out / "buffer")
            self.guard.save(self.out / "guard")
        except OSError as exc:
            self.get_logger().error(f"could not write the replay buffer to {self.out / 'buffer'} ({exc}); it stays "
                                    "in memory, the previous copy on disk is intact. Free disk space to persist it")

    def _checkpoint(self, path: Path, metrics: dict, publish: bool = True, bump: bool = True,
                    with_optimizer: bool = True) -> Path | None:
        with self.lock:
            try:
                self.trainer.save(path, metrics, new_version=bump, with_optimizer=with_optimizer)
            except OSError as exc:
                self.get_logger().error(f"could not write checkpoint {path} ({exc}); weights kept in memory. "
                                        "Free disk space or change output_dir")
                return None
        if publish:
            self._publish_checkpoint(path, metrics)
        return path

    def _publish_checkpoint(self, path: Path, metrics: dict | None = None) -> None:
        """Publish the weights of `path` with `metrics` (default: a task's final weights, task_end 1,
        which the segmentation node's swap_policy task_end relies on)."""
        data = path.read_bytes()
        metrics = {"task_end": 1.0} if metrics is None else metrics
        meta = self.trainer.meta()
        msg = Checkpoint(architecture=meta.architecture, num_classes=meta.num_classes, version=self.trainer.version,
                         task_id=meta.task_id, training_step=self.trainer.step, format="safetensors",
                         sha256=sha256_hex(data), signature=sign(data, self.hmac_key) if self.hmac_key else "")
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.weights = array.array("B", data)
        msg.metric_names = [str(k) for k in metrics]
        msg.metric_values = [float(v) for v in metrics.values()]
        self.pub_ckpt.publish(msg)
        self.published_version = self.trainer.version
        st = self.training_state
        after = time.time() - st.last_label_wall if st is not None and st.last_label_wall else None
        age = "" if after is None else f"; {after:.1f} s after the task's last label"
        self.events.emit("checkpoint_published", version=int(self.trainer.version), task=int(meta.task_id),
                         step=int(self.trainer.step), after_last_label_s=None if after is None else round(after, 3))
        self.get_logger().info(f"published checkpoint version {self.trainer.version} (task {meta.task_id}, step "
                               f"{self.trainer.step}, {len(data) / 1e6:.1f} MB{age})")

    # --- services --------------------------------------------------------------------------
    def _srv_start_task(self, req: StartTask.Request, res: StartTask.Response) -> StartTask.Response:
        with self.state_lock:
            if self.current_task is not None and req.task_id <= self.current_task:
                res.success, res.message = False, (f"task {req.task_id} is not after the current task "
                                                   f"{self.current_task}; task ids must increase")
                return res
            ended = self.current_task
            if ended is not None and self.tasks[ended].ended_at is None:
                self.tasks[ended].ended_at = time.monotonic()
            self._task(int(req.task_id))
        res.success = True
        res.message = (f"task {req.task_id} ('{req.task_name}') started" +
                       (f"; task {ended} ended and will be trained" if ended is not None else ""))
        self.get_logger().info(res.message)
        return res

    def _srv_save(self, req: SaveCheckpoint.Request, res: SaveCheckpoint.Response) -> SaveCheckpoint.Response:
        path = Path(req.path) if req.path else self.out / f"manual_step_{self.trainer.step:07d}.safetensors"
        written = self._checkpoint(path, {"task_end": 1.0})  # asked for: every swap policy takes it
        res.success = written is not None
        res.path, res.version = (str(path), self.trainer.version) if written else ("", 0)
        res.message = f"saved version {self.trainer.version} to {path}" if written else f"could not write {path}"
        return res

    # --- status ----------------------------------------------------------------------------
    def _publish_status(self) -> None:
        recent, self.recent = self.recent, []
        with self.state_lock:
            task = self.current_task if self.current_task is not None else 0
            seen = len(self.tasks[task].samples) if task in self.tasks else 0
        buf = self.trainer.buffer
        ips = float(np.mean([r["images_per_s"] for r in recent[-5:]])) if recent else 0.0
        loss = float(np.mean([r["loss"] for r in recent])) if recent else float("nan")
        phase = self.phase if self.phase != "idle" or not seen else "collecting"
        status = TrainerStatus(header=Header(stamp=self.get_clock().now().to_msg()), task_id=task, state=phase,
                               step=self.trainer.step, loss=loss, samples_seen=seen, buffer_size=len(buf),
                               buffer_bytes=buf.memory_bytes, images_per_second=ips,
                               checkpoint_version=self.published_version, last_task_done=self.last_task_done)
        self.pub_status.publish(status)
        values = {"state": phase, "task": task, "step": self.trainer.step, "loss": round(loss, 4),
                  "samples": seen, "buffer samples": len(buf), "buffer MB": round(buf.memory_bytes / 1e6, 2),
                  "images/s": round(ips, 2), "checkpoint version": self.published_version,
                  "last task done": self.last_task_done, "test frames skipped": self.skipped_test}
        self.pub_diag.publish(DiagnosticArray(header=status.header, status=[DiagnosticStatus(
            level=DiagnosticStatus.ERROR if phase == "failed" else DiagnosticStatus.OK,
            name=self.get_fully_qualified_name(), message=phase,
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])]))
        if phase == "training" and recent:
            self.get_logger().info(f"task {task}: step {self.trainer.step}, loss {loss:.4f}, {ips:.2f} images/s",
                                   throttle_duration_sec=10.0)

    def destroy_node(self) -> None:
        self._stop.set()
        if self._worker.is_alive():
            self._worker.join(timeout=30)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run(TrainerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
