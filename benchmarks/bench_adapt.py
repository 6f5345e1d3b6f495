"""The adaptation step on its own, ROS-free: which forgetting controls make one room better without
making anything else worse. This is where the trainer's parameters are chosen (on the `tune` rooms of
`./clseg synth --adapt-sets`), before the closed loop (`./clseg eval`) confirms them over DDS.

Per room (task) of the bags, once: the pre-trained network segments the room's training frames, the
frames are fused into a SemanticMap (params/mapper.yaml's map, `--map-variant` over it), refined with geometric
segments and the gravity prior (clseg_core.mapping.segments) and every training frame is ray-cast into a
hindsight pseudo label (top-3) and refined in 2D (`--refine-2d`, by default the pseudo-label node's
`refine_2d`: the dense CRF), as the pseudo-label node publishes them. Then per
variant (trainer parameters over params/trainer.yaml) and seed: from the pre-trained weights, task 0's
ground truth (the replay bag's training frames) fills the replay buffer, the room is trained as task 1
for the budget, and the acceptance check (accept_max_drop) judges the result.

Prints per variant and room: test-frame accuracy pre-trained -> adapted, the other rooms' test frames
(does adapting to one room hurt the next?) and task 0's test frames; then per variant the mean gain,
the worst room, the spread over seeds and how often the acceptance check refused.

`--sequence`: the rooms one after the other, as the closed loop meets them (tasks 1, 2, ... of one
trainer, each judged by the acceptance check against task 0's and the earlier rooms' guard frames and
rolled back when refused, as the trainer node does), every room's test frames measured after every
task. That shows what one room's adaptation does to rooms still to come, which the one-room runs
cannot. The pseudo labels are still the pre-trained network's (in the loop a room's labels come from
the network adapted so far), so this ranks recipes; `./clseg eval` gives the loop's own figures.

    ./clseg bench adapt --bag bags/adapt/tune [--bag ...] [--variant NAME:key=value,key=value ...]
        [--seeds 0,1,2] [--rooms tune/1,tune/3] [--replay-bag bags/sample/source] [--checkpoint C]
        [--sequence] [--labels ground_truth] [--rounds N] [--json F [--resume]]

`--rounds N` (one-room runs): after a round, the room's hindsight labels are made again from the
adapted network's predictions (fused into a new map, refined, ray-cast, as in the first round), and
the next round trains on them, again from the pre-trained weights (what a second pass through the
room with the adapted network would give); the rounds after the first are printed as the variant
`NAME@round<k>`.

`--json F` is rewritten after every row, so a run that is stopped keeps what it measured; `--resume`
reads F's rows, runs only the (variant, seed, room) it lacks and prints the summary over all of them
(with nothing left to run, at once, without building any pseudo labels).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from clseg_core.common.allocator import retain_freed_memory
from clseg_core.common.files import atomic_write
from clseg_core.io.bag_io import SPLIT_TEST, SPLIT_TRAIN, read_frames
from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT
from clseg_core.mapping.segments import RefineConfig, refine
from clseg_core.common.metrics import ConfusionMatrix
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.learning.replay_buffer import Sample, make_sample
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.mapping.view_label import view_label
from clseg_core.learning.training import FrameSet, evaluate_frames, load_splits
from clseg_core.common.paths import ROOT

INPUT = (240, 320)
CONF_BINS = (0.5, 0.7, 0.9)


def parse_variant(text: str) -> tuple[str, dict[str, str]]:
    """'name:key=value,key=value' (or 'name' alone: the parameter file as it is)."""
    name, _, rest = text.partition(":")
    kv = dict(item.split("=", 1) for item in rest.split(",") if item)
    return name, kv


def room_data(bags: list[Path]) -> dict[str, dict]:
    """Per room: decoded training frames (SensorFrames) and test frames (FrameSet)."""
    rooms: dict[str, dict] = {}
    for bag in bags:
        per: dict[int, dict] = defaultdict(lambda: {"train": [], "test": []})
        for bf in read_frames(bag):
            if bf.frame.labels is None:
                continue
            per[bf.task_id]["train" if bf.split == SPLIT_TRAIN else "test"].append(bf.frame)
        for task, d in sorted(per.items()):
            test = d["test"]
            rooms[f"{bag.name}/{task}"] = {
                "train": d["train"],
                "test": FrameSet(np.stack([f.color for f in test]), np.stack([f.labels for f in test]),
                                 np.zeros(len(test), np.int64))}
    return rooms


def pseudo_labels(seg, frames: list, refine_config: RefineConfig, refine_2d_spec: str = "",
                  map_options: dict[str, Any] | None = None, at_measured_depth: bool = True
                  ) -> tuple[list[Sample], dict[str, Any]]:
    """Hindsight pseudo-label samples of a room's training frames and their accuracy against the
    ground truth (sparse: labelled pixels; dense: unlabelled pixels count as wrong). `map_options`:
    SemanticMap's keyword arguments (default: its own defaults); at_measured_depth: the pseudo-label
    node's label_at_measured_depth."""
    smap = SemanticMap(**(map_options or {}))
    net_cm = ConfusionMatrix(NUM_CLASSES)
    for f in frames:
        labels, ids, probs = seg.predict(f.color)
        net_cm.update(labels, f.labels)
        smap.integrate(f, labels=labels, top_k_ids=ids, top_k_probs=probs)
    refined = refine(smap, refine_config)
    samples, correct, labelled, pixels = [], 0, 0, 0
    bins = np.zeros((len(CONF_BINS), 2))          # per confidence threshold: labelled, correct
    previous: dict = {}                           # refine_2d.apply's memory (flow's partner frame)
    for i, f in enumerate(frames):
        _res, ids, probs = view_label(smap, f.K, f.T_map_camera, f.width, f.height,
                                      table=None if refined is None else refined.table, color=f.color,
                                      refine_2d_spec=refine_2d_spec, memory=previous,
                                      depth=f.depth_m() if at_measured_depth else None)
        ids, probs = ids[:3], probs[:3].astype(np.float32)
        keep = ids[0] > 0
        ids = np.where(keep[None], ids, 0)
        probs = np.where(keep[None], probs, 0)
        labels, confidence = ids[0], probs[0]
        samples.append(make_sample(1, i, f.color, top_ids=ids, top_probs=probs, label_source="pseudo_label"))
        gt = f.labels > 0
        right = (labels == f.labels) & keep & gt
        correct += int(right.sum())
        labelled += int((keep & gt).sum())
        pixels += int(gt.sum())
        for b, th in enumerate(CONF_BINS):
            sel = keep & gt & (confidence >= th)
            bins[b] += (int(sel.sum()), int((right & sel).sum()))
    out: dict[str, Any] = {"network": 100 * net_cm.pixel_accuracy(), "sparse": 100 * correct / max(labelled, 1),
           "dense": 100 * correct / max(pixels, 1)}
    for th, (n, c) in zip(CONF_BINS, bins):   # how far min_confidence selects what is right
        out[f"conf>={th:g}"] = (100 * n / max(pixels, 1), 100 * c / max(n, 1))
    return samples, out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", type=Path, action="append", required=True)
    ap.add_argument("--replay-bag", type=Path, default=ROOT / "bags" / "sample" / "source",
                    help="task 0: its training frames fill the buffer, its test frames measure forgetting")
    ap.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    ap.add_argument("--params", type=Path, default=ROOT / "params" / "trainer.yaml")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME:key=value,...",
                    help="trainer parameters over --params (repeatable); default: the file as it is")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--accept-max-drop", type=float, default=None, help="default: the params file's (0.02)")
    ap.add_argument("--refine-2d", default=None, metavar="SPEC",
                    help="2D refinement of the hindsight labels ('' = none); default: the pseudo-label node's refine_2d")
    ap.add_argument("--label-at-measured-depth", type=int, choices=(0, 1), default=None,
                    help="read the hindsight labels at the frames' measured points (1) or the ray's hit (0); "
                         "default: the pseudo-label node's label_at_measured_depth")
    ap.add_argument("--map-params", type=Path, default=ROOT / "params" / "mapper.yaml",
                    help="the map's parameters (the mapper's file)")
    ap.add_argument("--map-variant", default="", metavar="key=value,...",
                    help="map parameters over --map-params, e.g. measurement_model=confidence")
    ap.add_argument("--labels", choices=("pseudo", "ground_truth"), default="pseudo",
                    help="train each room on its hindsight pseudo labels (default) or on its ground truth: "
                         "the recipe's ceiling with perfect labels (the supervised track)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sequence", action="store_true",
                    help="the rooms one after the other as tasks 1, 2, ... of one trainer (see above)")
    ap.add_argument("--rooms", default="", metavar="BAG/TASK,...",
                    help="adapt to these rooms only (names as printed, e.g. tune_night/1); every room's test "
                         "frames are still measured (with --sequence: these rooms only, in this order)")
    ap.add_argument("--rounds", type=int, default=1,
                    help="label the room again with the adapted network and train again, this many rounds in all "
                         "(one-room runs, pseudo labels; see above)")
    ap.add_argument("--json", type=Path, help="also write every figure to this file (after every row)")
    ap.add_argument("--resume", action="store_true",
                    help="with --json: keep the file's rows and run only what it lacks (one-room runs)")
    args = ap.parse_args(argv)
    if args.resume and (args.json is None or args.sequence):
        ap.error("--resume needs --json and works for one-room runs (not --sequence)")
    if args.rounds < 1:
        ap.error(f"--rounds must be at least 1, got {args.rounds}")
    if args.rounds > 1 and (args.sequence or args.resume or args.labels == "ground_truth"):
        ap.error("--rounds > 1 works for one-room runs on pseudo labels, without --sequence and --resume")
    if args.json:   # now, not after the hindsight pass: a folder that cannot be made fails at once
        try:
            args.json.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            ap.error(f"--json {args.json}: cannot make its folder: {e}")
    retain_freed_memory()
    import torch
    torch.set_num_threads(args.threads)
    from clseg_core.learning.continual import ground_truth_samples
    from clseg_core.learning.segmenter import Segmenter
    from clseg_nodes.params.pseudo_labels import PARAMS as PSEUDO_LABEL_PARAMS
    from clseg_nodes.params.mapper import PARAMS as MAPPER_PARAMS
    from clseg_nodes.params.semantic_map import map_kwargs
    from clseg_tools.eval.continual import configs_from_settings, load_model, node_settings

    node_defaults = PSEUDO_LABEL_PARAMS.resolve({})
    spec = node_defaults["refine_2d"] if args.refine_2d is None else args.refine_2d
    at_depth = (node_defaults["label_at_measured_depth"] if args.label_at_measured_depth is None
                else bool(args.label_at_measured_depth))
    map_settings = node_settings(args.map_params, "mapper")
    map_settings.update({k: yaml.safe_load(v) for k, v in parse_variant("map:" + args.map_variant)[1].items()})
    map_options = map_kwargs(MAPPER_PARAMS.resolve(map_settings))
    base = node_settings(args.params, "trainer")
    variants = [parse_variant(v) for v in args.variant] or [("params", {})]
    seeds = [int(s) for s in args.seeds.split(",")]
    seg = Segmenter(load_model(args.checkpoint), INPUT, threads=args.threads)
    rooms = room_data([Path(b) for b in args.bag])
    chosen = [r for r in args.rooms.split(",") if r] or list(rooms)
    unknown = [r for r in chosen if r not in rooms]
    if unknown:
        ap.error(f"--rooms: no room {', '.join(unknown)} in the bags; they have {', '.join(rooms)}")
    results: dict[str, list[dict]] = defaultdict(list)
    if args.resume and args.json.exists():
        for vname, rows in json.loads(args.json.read_text()).items():
            results[vname].extend(rows)
    done = {(r["variant"], r["seed"], r["room"]) for rows in results.values() for r in rows}
    todo = [(vname, kv, seed, name) for vname, kv in variants for seed in seeds for name in chosen
            if (vname, seed, name) not in done]
    # with --resume only the rooms still to train need labels (--sequence trains every chosen room)
    need_labels = chosen if args.sequence else list(dict.fromkeys(name for *_, name in todo))
    task0_train = ground_truth_samples(args.replay_bag, INPUT, task_id=0)
    t0s = load_splits([args.replay_bag], INPUT, (SPLIT_TEST,))[SPLIT_TEST]
    pre_model = load_model(args.checkpoint)
    pre = {name: 100 * evaluate_frames(pre_model, r["test"])["acc"] for name, r in rooms.items()}
    pre0 = 100 * evaluate_frames(pre_model, t0s)["acc"]
    stale = sorted({r["room"] for rows in results.values() for r in rows
                    if r["room"] not in pre or abs(r["pre"] - pre[r["room"]]) > 1e-6
                    or r.get("labels", "pseudo") != args.labels})
    if stale:
        raise SystemExit(f"{args.json}: its rows for {', '.join(stale)} were trained on other labels or start from "
                         "another pre-trained accuracy than this run's (another checkpoint or bag?); --resume needs "
                         "the same set-up, or write a new file")
    print(f"checkpoint {args.checkpoint.name}; map {map_options['voxel_size'] * 100:g} cm "
          f"{map_options['measurement_model']}, labels read at the {'measured points' if at_depth else 'ray hits'}; "
          f"task 0 test {pre0:.1f}; rooms: "
          + ", ".join(f"{n} {v:.1f}" for n, v in pre.items()), flush=True)
    labels: dict[str, list[Sample]] = {}
    for name in need_labels:
        r = rooms[name]
        t = time.perf_counter()
        if args.labels == "ground_truth":   # no map: the pseudo labels would only be printed
            labels[name] = [make_sample(1, i, f.color, label=f.labels, label_source="ground_truth")
                            for i, f in enumerate(r["train"])]
            print(f"  {name}: {len(r['train'])} training frames, their ground truth", flush=True)
            continue
        labels[name], q = pseudo_labels(seg, r["train"], RefineConfig(), spec, map_options, at_depth)
        print_label_quality(name, len(r["train"]), q, time.perf_counter() - t)

    if args.sequence:
        sequence = run_sequence(args, variants, seeds, base, {n: rooms[n] for n in chosen}, labels, task0_train,
                                t0s, pre, pre0)
        if args.json:
            write_json(args.json, sequence)
        return 0
    print("| variant | seed | room | pre-trained | adapted | gain | other rooms (mean change) | task 0 | check | s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for rows in results.values():   # what --resume kept
        for row in rows:
            print_row(row)
    for vname, kv, seed, name in todo:
        p, max_drop = variant_params(base, kv, args.accept_max_drop)
        p["seed"] = seed
        tcfg, bcfg, budget = configs_from_settings(p)
        room_labels, model = labels[name], None
        for rnd in range(1, args.rounds + 1):
            t = time.perf_counter()
            if model is not None:   # the room labelled again by the last round's network (checked or not)
                relabel = Segmenter(model, INPUT, threads=args.threads)
                room_labels, q = pseudo_labels(relabel, rooms[name]["train"], RefineConfig(), spec, map_options,
                                               at_depth)
                print_label_quality(f"{name} round {rnd} ({vname}, seed {seed})", len(room_labels), q,
                                    time.perf_counter() - t)
            model, trainer, guard = task0_trainer(args.checkpoint, tcfg, bcfg, seed, task0_train,
                                                  int(p["guard_size"]))
            _check, verdict, _held = train_task(trainer, 1, room_labels, guard, p, max_drop, budget)
            # the trained weights' figures, also when the check refuses them (they would be rolled back)
            acc = {n: 100 * evaluate_frames(model, r["test"])["acc"] for n, r in rooms.items()}
            acc0 = 100 * evaluate_frames(model, t0s)["acc"]
            others = [acc[n] - pre[n] for n in rooms if n != name]
            rname = vname if rnd == 1 else f"{vname}@round{rnd}"
            row = {"variant": rname, "seed": seed, "room": name, "pre": pre[name], "adapted": acc[name],
                   "gain": acc[name] - pre[name], "others": float(np.mean(others)) if others else math.nan,
                   "task0": acc0 - pre0, "accepted": verdict is None or verdict.accepted,
                   "verdict": str(verdict), "labels": args.labels, "seconds": time.perf_counter() - t}
            results[rname].append(row)
            print_row(row)
            if args.json:   # after every row: a stopped run keeps what it measured (--resume goes on from it)
                write_json(args.json, results)
    print("\nTrained weights (before the acceptance check), and with the check (a refused task keeps the "
          "pre-trained weights: gain 0):")
    print("| variant | mean gain | worst room | other rooms | task 0 | sd over seeds (mean per room) | refused | "
          "with the check: mean gain / worst / task 0 |")
    print("|---|---|---|---|---|---|---|---|")
    for vname, rows in results.items():
        per_room = defaultdict(list)
        for r in rows:
            per_room[r["room"]].append(r["gain"])
        sd = np.mean([np.std(v, ddof=1) for v in per_room.values()]) if len(seeds) > 1 else math.nan
        kept = [(r["gain"], r["task0"]) if r["accepted"] else (0.0, 0.0) for r in rows]
        print(f"| {vname} | {np.mean([r['gain'] for r in rows]):+.1f} | {min(r['gain'] for r in rows):+.1f} | "
              f"{np.mean([r['others'] for r in rows]):+.1f} | {np.mean([r['task0'] for r in rows]):+.1f} | "
              f"{sd:.1f} | {sum(not r['accepted'] for r in rows)} / {len(rows)} | "
              f"{np.mean([g for g, _ in kept]):+.1f} / {min(g for g, _ in kept):+.1f} / "
              f"{np.mean([t for _, t in kept]):+.1f} |")
    return 0


def print_label_quality(name: str, frames: int, q: dict[str, Any], seconds: float) -> None:
    print(f"  {name}: {frames} training frames, network {q['network']:.1f}, hindsight pseudo label "
          f"sparse {q['sparse']:.1f} / dense {q['dense']:.1f}; labelled share / accuracy of pixels with "
          "confidence >= " + ", ".join(f"{th:g}: {q[f'conf>={th:g}'][0]:.0f} % / {q[f'conf>={th:g}'][1]:.1f}"
                                       for th in CONF_BINS) + f" ({seconds:.0f} s)", flush=True)


def print_row(row: dict[str, Any]) -> None:
    verdict = "-" if row["verdict"] == "None" else row["verdict"]   # "None": the variant runs no check
    print(f"| {row['variant']} | {row['seed']} | {row['room']} | {row['pre']:.1f} | {row['adapted']:.1f} | "
          f"{row['gain']:+.1f} | {row['others']:+.1f} | {row['task0']:+.1f} | {verdict} | "
          f"{row['seconds']:.0f} |", flush=True)


def write_json(path: Path, data: Any) -> None:
    """`data` to `path` whole or not at all (a run stopped while writing leaves the previous file)."""
    atomic_write(path, json.dumps(data, indent=1))


def variant_params(base: dict[str, Any], kv: dict[str, str], accept_max_drop: float | None
                   ) -> tuple[dict[str, Any], float]:
    """A variant's trainer parameters (typed as the parameter file would type them, the node's defaults
    where absent) and its acceptance check's largest drop (`--accept-max-drop` over the parameter)."""
    from clseg_nodes.params.trainer import PARAMS as TRAINER_PARAMS
    p = TRAINER_PARAMS.resolve(dict(base, **{k: yaml.safe_load(v) for k, v in kv.items()}))
    return p, float(accept_max_drop if accept_max_drop is not None else p["accept_max_drop"])


def task0_trainer(checkpoint: Path, tcfg: Any, bcfg: Any, seed: int, task0_train: list[Sample],
                  guard_size: int) -> tuple[Any, Any, list[Sample]]:
    """(model, trainer, guard): the pre-trained network with task 0's ground truth in its buffer, and, as
    the trainer node does, task 0's guard frames: ones the buffer did not keep (never trained on)."""
    from clseg_core.learning.continual import ContinualTrainer, split_guard
    from clseg_core.learning.replay_buffer import ReplayBuffer
    from clseg_tools.eval.continual import load_model
    model = load_model(checkpoint)
    trainer = ContinualTrainer(model, ReplayBuffer(bcfg, seed), tcfg)
    trainer.begin_task(0)
    for s in task0_train:
        trainer.add(s)
    stored = {id(s) for s in trainer.end_task()}
    return model, trainer, split_guard([s for s in task0_train if id(s) not in stored], guard_size)[1]


def train_task(trainer: Any, task: int, samples: list[Sample], guard: list[Sample], p: dict[str, Any],
               max_drop: float, budget: Any) -> tuple[Any, Any, list[Sample]]:
    """Train `task` on `samples` as the trainer node does: its own guard frames set aside, the acceptance
    check against `guard` and them; returns (check, verdict, the set-aside frames). Rolling back is the
    caller's."""
    from clseg_core.learning.continual import AcceptanceCheck, split_guard
    guard_size, min_gain = int(p["guard_size"]), float(p["accept_min_gain"])
    trainer.begin_task(task)
    train_part, held = split_guard(samples, guard_size, p["guard_split"])
    for s in train_part:
        trainer.add(s)
    check = AcceptanceCheck(trainer, max_drop, guard=guard if guard_size > 0 else None, current=held,
                            min_gain=min_gain if min_gain >= 0 else None)
    trainer.train(budget)
    return check, check.judge(), held


def run_sequence(args: argparse.Namespace, variants: list[tuple[str, dict[str, str]]], seeds: list[int],
                 base: dict[str, Any], rooms: dict[str, dict], labels: dict[str, list[Sample]],
                 task0_train: list[Sample], t0s: FrameSet, pre: dict[str, float], pre0: float) -> dict[str, list[dict]]:
    """--sequence: per variant and seed one trainer through task 0 and every room of `rooms` in order;
    prints per room pre-trained / before its task / adapted / final, and per variant the worst of each."""
    import dataclasses

    from clseg_tools.eval.continual import configs_from_settings

    names = list(rooms)
    results: dict[str, list[dict]] = defaultdict(list)
    print("| variant | seed | task | room | verdict | " + " | ".join(names) + " | task 0 | s |")
    print("|---|---|---|---|---|" + "---|" * (len(names) + 2))
    print("| | | pre-trained | | | " + " | ".join(f"{pre[n]:.1f}" for n in names) + f" | {pre0:.1f} | |")
    for vname, kv in variants:
        p, max_drop = variant_params(base, kv, args.accept_max_drop)
        for seed in seeds:
            p["seed"] = seed
            tcfg, bcfg, budget = configs_from_settings(p)
            model, trainer, guard = task0_trainer(args.checkpoint, tcfg, bcfg, seed, task0_train, int(p["guard_size"]))
            matrix: list[dict[str, float]] = []        # after task k: every room's test accuracy, and task 0's
            verdicts: list[bool] = []
            for task, name in enumerate(names, start=1):
                t = time.perf_counter()
                own = [dataclasses.replace(s, task_id=task) for s in labels[name]]
                check, verdict, held = train_task(trainer, task, own, guard, p, max_drop, budget)
                accepted = verdict is None or verdict.accepted
                if not accepted:
                    check.rollback()
                trainer.end_task()
                guard = guard + held
                verdicts.append(accepted)
                acc = {n: 100 * evaluate_frames(model, r["test"])["acc"] for n, r in rooms.items()}
                acc["task 0"] = 100 * evaluate_frames(model, t0s)["acc"]
                matrix.append(acc)
                print(f"| {vname} | {seed} | {task} | {name} | {'accepted' if accepted else 'REFUSED'} | "
                      + " | ".join(f"{acc[n]:.1f}" for n in names) + f" | {acc['task 0']:.1f} | "
                      f"{time.perf_counter() - t:.0f} |", flush=True)
            for k, name in enumerate(names):
                results[vname].append({
                    "seed": seed, "room": name, "pre": pre[name],
                    "before": matrix[k - 1][name] if k else pre[name], "adapted": matrix[k][name],
                    "final": matrix[-1][name], "task0_final": matrix[-1]["task 0"] - pre0,
                    "accepted": verdicts[k]})
    print("\nPer room, test frames: pre-trained / before its own task (what the rooms before did to it) / "
          "adapted / final; then per variant the mean gain (adapted - pre-trained), the worst 'before' and the "
          "worst final against the pre-trained network (the goal: no room more than 1 point below), task 0:")
    print("| variant | " + " | ".join(names) + " | mean gain | worst before | worst final | task 0 | refused |")
    print("|---|" + "---|" * (len(names) + 5))
    for vname, rows in results.items():
        cells = []
        for n in names:
            rs = [r for r in rows if r["room"] == n]
            cells.append(f"{rs[0]['pre']:.1f} / {np.mean([r['before'] for r in rs]):.1f} / "
                         f"{np.mean([r['adapted'] for r in rs]):.1f} / {np.mean([r['final'] for r in rs]):.1f}")
        print(f"| {vname} | " + " | ".join(cells)
              + f" | {np.mean([r['adapted'] - r['pre'] for r in rows]):+.1f}"
              f" | {min(r['before'] - r['pre'] for r in rows):+.1f}"
              f" | {min(r['final'] - r['pre'] for r in rows):+.1f}"
              f" | {np.mean([r['task0_final'] for r in rows]):+.1f}"
              f" | {sum(not r['accepted'] for r in rows)} / {len(rows)} |")
    return results


if __name__ == "__main__":
    raise SystemExit(main())
