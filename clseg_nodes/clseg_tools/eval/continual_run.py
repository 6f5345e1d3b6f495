"""`./clseg eval --tracks ...`: the whole continual run on a multi-task bag, and its report.

Tracks:
  self_supervised  the closed loop through the node graph: player (lockstep, waits for the trainer
                   after each task) -> segmentation -> pose_intake -> mapper -> pseudo_labels ->
                   trainer (hindsight pseudo labels + replay) -> checkpoints -> segmentation.
                   The trainer's per-task checkpoints give the accuracy matrix.
  supervised       the trainer core on the tasks' ground truth, in this process (no map needed).
Both start from the same pre-trained weights and use the same trainer parameters (budget, batch,
crops, buffer); --replay both runs each with and without (F-0) the buffer; --joint trains the
reference of Omega_F. Outputs: report.md / report.json, R_<run>.png heatmaps, curves_<run>.png.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from clseg_core.io.bag_io import read_frames
from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT
from clseg_core.common.metrics import continual_metrics
from clseg_core.common.paths import revision_label, run_revision, source_revision
from clseg_core.common.run_events import read_events
from clseg_nodes.params.trainer import PARAMS as TRAINER_PARAMS
from clseg_tools.eval.continual import (configs_from_settings, curve_from_checkpoints, curves_png, heatmap_png,
                                        load_tasks, matrix_from_checkpoints, matrix_result, run_joint, run_supervised,
                                        node_settings, trajectory_accuracy)
from clseg_tools.eval.evaluate import EVENTS_FILE, graph_run, link_md

DEFAULT_CHECKPOINT = SHIPPED_CHECKPOINT
def _event_times(events: Path) -> dict:
    """Training figures from the run's events (clseg_core.common.run_events): images/s per task, checkpoint
    latencies."""
    out: dict = {"images_per_s": {}, "latency_last_label_s": {}, "latency_first_label_s": {}, "swap_after_publish_s": {},
                 "first_checkpoint_after_last_label_s": {}}
    published: dict[int, float] = {}
    for e in read_events(events):
        kind = e.get("event")
        if kind == "task_trained":
            task = int(e["task"])
            for key, field in (("images_per_s", "images_per_s"), ("latency_last_label_s", "after_last_label_s"),
                               ("latency_first_label_s", "after_first_label_s")):
                if e.get(field) is not None:
                    out[key][task] = float(e[field])
        elif kind == "checkpoint_published":
            published[int(e["version"])] = float(e["t"])
            if e.get("after_last_label_s") is not None:
                out["first_checkpoint_after_last_label_s"].setdefault(int(e["task"]), float(e["after_last_label_s"]))
        elif kind == "checkpoint_swapped" and int(e["version"]) in published:
            out["swap_after_publish_s"][int(e["version"])] = float(e["t"]) - published[int(e["version"])]
    return out


def _self_supervised(args: argparse.Namespace, tasks: dict, bag_tasks: list[int], no_replay: bool, log) -> list[dict]:
    """One closed-loop run per round; returns one result per round."""
    results = []
    ckpt = Path(args.checkpoint or DEFAULT_CHECKPOINT).resolve()
    for r in range(1, args.rounds + 1):
        name = f"self_supervised_{'no_replay' if no_replay else 'replay'}" + (f"_round{r}" if args.rounds > 1 else "")
        d = args.out / name
        trainer = {"params_file": str(args.trainer_params), "output_dir": str((d / "trainer").resolve()), "resume": False,
                   "pretrain_bag": str(args.pretrain_bag.resolve()), "checkpoint": str(ckpt),
                   **({"buffer_size": "F-0"} if no_replay else {}),
                   **({"seed": int(args.seed)} if getattr(args, "seed", None) is not None else {})}
        log(f"[eval] {name}: closed loop on {args.bag} from {ckpt.name} (log {d / 'graph.log'})")
        t0 = time.monotonic()
        graph, _ = graph_run(args.bag, d, ckpt, args.params, args.map_params, True, bag_tasks, trainer,
                             hosts=getattr(args, "hosts", None))
        per_task = {t: d / "trainer" / f"task_{t:02d}.safetensors" for t in bag_tasks}
        missing = [t for t, p in per_task.items() if not p.exists()]
        if missing:
            raise RuntimeError(f"{name}: the trainer wrote no checkpoint for tasks {missing}; see {d / 'graph.log'}")
        rows = matrix_from_checkpoints(ckpt, per_task, tasks)
        trajectory = {t: {"pretrained": trajectory_accuracy(ckpt, tasks[t]),
                          "adapted": trajectory_accuracy(per_task[t], tasks[t]),
                          "final": trajectory_accuracy(per_task[bag_tasks[-1]], tasks[t])} for t in bag_tasks}
        curves = curve_from_checkpoints([p for p in (d / "trainer" / "steps").glob("step_*.safetensors")
                                         if ".optim." not in p.name] + list(per_task.values()), tasks, initial=ckpt)
        results.append(matrix_result(rows, list(tasks), name=name, track="self_supervised", no_replay=no_replay,
                                     round=r, graph=graph, curves=curves, trajectory=trajectory, wall_s=time.monotonic() - t0,
                                     training=_event_times(d / EVENTS_FILE)))
        log(f"[eval] {name}: done in {time.monotonic() - t0:.0f} s")
        ckpt = per_task[bag_tasks[-1]]
    return results


def run(args: argparse.Namespace, tracks: list[str]) -> int:
    """One continual evaluation into args.out, or with args.seeds > 1 one per seed (trainer seed
    s0 .. s0 + N - 1, s0 the parameter file's) into args.out/seed_<s>/ and the mean +- sd over seeds
    into args.out/report.md."""
    n = int(getattr(args, "seeds", 1) or 1)
    if n <= 1:
        run_once(args, tracks)
        print((args.out / "report.md").read_text())
        return 0
    s0 = int(node_settings(args.trainer_params, "trainer").get("seed", 0))
    reports = []
    for s in range(s0, s0 + n):
        sub = argparse.Namespace(**vars(args))
        sub.out, sub.seed = args.out / f"seed_{s}", s
        sub.out.mkdir(parents=True)
        print(f"[eval] seed {s} ({s - s0 + 1} of {n}) into {sub.out}", flush=True)
        reports.append(run_once(sub, tracks))
    summary = seeds_summary(reports)
    (args.out / "report.json").write_text(json.dumps(summary, indent=2, default=float))
    md = seeds_md(summary)
    (args.out / "report.md").write_text(md)
    print(md)
    return 0


def run_once(args: argparse.Namespace, tracks: list[str]) -> dict:
    """One continual evaluation (args.seed, when set, overrides the trainer's seed); writes
    report.json, report.md and the figures into args.out and returns the report."""
    log = print
    t_start = time.monotonic()
    started_at = source_revision()   # the code the run's nodes start from
    settings = node_settings(args.trainer_params, "trainer")
    if getattr(args, "seed", None) is not None:
        settings["seed"] = int(args.seed)
    trainer_config, _, budget = configs_from_settings(settings)
    bag_tasks = sorted({bf.task_id for bf in read_frames(args.bag)})
    pre_tasks = sorted({bf.task_id for bf in read_frames(args.pretrain_bag)})
    if 0 not in pre_tasks or 0 in bag_tasks:
        raise ValueError(f"the pre-training bag must hold task 0 (it has {pre_tasks}) and the evaluated bag only later "
                         f"tasks (it has {bag_tasks})")
    log(f"[eval] loading the tasks' frames at {trainer_config.input_size[0]}x{trainer_config.input_size[1]}: task 0 from "
        f"{args.pretrain_bag}, tasks {bag_tasks} from {args.bag}")
    tasks = load_tasks([args.pretrain_bag, args.bag], trainer_config.input_size,
                       keep_trajectory="self_supervised" in tracks)
    modes = {"replay": [False], "none": [True], "both": [True, False]}[args.replay]
    checkpoint = Path(args.checkpoint or DEFAULT_CHECKPOINT)
    curve_every = int(TRAINER_PARAMS.resolve(settings)["checkpoint_interval"])
    results: list[dict] = []
    joint = None
    if "supervised" in tracks:
        for no_replay in modes:
            _, buffer_config, _ = configs_from_settings(settings, no_replay)
            name = f"supervised_{'no_replay' if no_replay else 'replay'}"
            log(f"[eval] {name}: ground truth, budget {budget} per task, buffer {buffer_config.size}")
            t0 = time.monotonic()
            res = run_supervised(checkpoint, tasks, trainer_config, buffer_config, budget, curve_every, log=log)
            results.append(matrix_result(res.pop("rows"), list(tasks), name=name, track="supervised",
                                         no_replay=no_replay, wall_s=time.monotonic() - t0, **res))
        if args.joint:
            steps = max(r["steps"] for r in results)
            log(f"[eval] joint reference: all tasks' ground truth at once, {steps} steps")
            joint = run_joint(checkpoint, tasks, trainer_config, steps, log=log)
    if "self_supervised" in tracks:
        for no_replay in modes:
            results += _self_supervised(args, tasks, bag_tasks, no_replay, log)
    if joint is not None:
        joint_acc = [c["acc"] * 100 for c in joint]
        for res in results:
            res["metrics"] = continual_metrics(res["R"], joint_acc)
            res["joint"] = joint_acc
    for res in results:
        heatmap_png(res["R"], list(tasks), f"{res['name']}: accuracy %", args.out / f"R_{res['name']}.png")
        curves_png(res.get("curves", []), list(tasks), res["name"], args.out / f"curves_{res['name']}.png")
    report = {"bag": str(args.bag), "pretrain_bag": str(args.pretrain_bag), "checkpoint": str(checkpoint),
              "budget": str(budget), "trainer_params": settings, "tasks": list(tasks), "runs": results,
              "joint": [c["acc"] * 100 for c in joint] if joint else None, "wall_s": time.monotonic() - t_start,
              "source": run_revision(started_at)}
    (args.out / "report.json").write_text(json.dumps(report, indent=2, default=float))
    (args.out / "report.md").write_text(report_md(report))
    return report


def _cells(rep: dict) -> dict[tuple[str, str], float]:
    """The figures of one report by (run, key): per target task on trajectory and test frames the
    pre-trained / pseudo label / adapted / final accuracy, task 0's forgetting, ACC / BWT / FWT."""
    tasks, out = rep["tasks"], {}
    for r in rep["runs"]:
        R = r["R"]
        for k in ("ACC", "BWT", "FWT"):
            out[(r["name"], k)] = r.get("metrics", {}).get(k, math.nan)
        out[(r["name"], "task 0 final (test)")] = R[-1][0]
        out[(r["name"], "task 0 forgetting (test)")] = R[-1][0] - R[0][0]
        for i, t in enumerate(tasks[1:], start=1):
            if i < len(R):
                out[(r["name"], f"task {t} pre-trained (test)")] = R[0][i]
                out[(r["name"], f"task {t} adapted (test)")] = R[i][i]
                out[(r["name"], f"task {t} final (test)")] = R[-1][i]
                out[(r["name"], f"task {t} gain (test)")] = R[i][i] - R[0][i]
            tr = (r.get("trajectory") or {})
            tr = tr.get(t) or tr.get(str(t))
            if tr:
                out[(r["name"], f"task {t} pre-trained (trajectory)")] = 100 * tr["pretrained"]["acc"]
                out[(r["name"], f"task {t} adapted (trajectory)")] = 100 * tr["adapted"]["acc"]
                out[(r["name"], f"task {t} final (trajectory)")] = 100 * tr["final"]["acc"]
            g = (r.get("graph") or {}).get("tasks", {}).get(str(t), {})
            if g.get("pseudo_hindsight"):
                out[(r["name"], f"task {t} pseudo label (trajectory, dense)")] = 100 * g["pseudo_hindsight"]["dense_acc"]
    return out


def seeds_summary(reports: list[dict]) -> dict:
    """Mean, sd (n - 1) and the values over seeds of every figure of _cells."""
    cells = [_cells(r) for r in reports]
    keys = list(dict.fromkeys(k for c in cells for k in c))
    rows = []
    for run, key in keys:
        vals = [c.get((run, key), math.nan) for c in cells]
        arr = np.asarray(vals, dtype=float)
        ok = arr[~np.isnan(arr)]
        rows.append({"run": run, "figure": key, "values": vals, "mean": float(ok.mean()) if len(ok) else math.nan,
                     "sd": float(ok.std(ddof=1)) if len(ok) > 1 else math.nan})
    return {"seeds": [r["trainer_params"].get("seed") for r in reports], "bag": reports[0]["bag"],
            "checkpoint": reports[0]["checkpoint"], "budget": reports[0]["budget"], "rows": rows,
            "wall_s": sum(r["wall_s"] for r in reports), "source": reports[0].get("source")}


def seeds_md(summary: dict) -> str:
    L = [f"# clseg continual evaluation of {Path(summary['bag']).name} over seeds {summary['seeds']}", "",
         f"Start weights {Path(summary['checkpoint']).name}; budget {summary['budget']} per task; "
         f"{summary['wall_s'] / 60:.1f} min in all; {revision_label(summary.get('source'))}. Pixel accuracy %, mean +- sd over the seeds (sd with n - 1), "
         "then every seed's value; each seed's own report is in seed_<s>/report.md.", "",
         "| run | figure | mean +- sd | per seed |", "|---|---|---|---|"]
    for r in summary["rows"]:
        L.append(f"| {r['run']} | {r['figure']} | {_f(r['mean'])} +- {_f(r['sd'])} | "
                 + " / ".join(_f(v) for v in r["values"]) + " |")
    return "\n".join(L) + "\n"


def _f(v: float) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.1f}"


def report_md(rep: dict) -> str:
    tasks = rep["tasks"]
    L = [f"# clseg continual evaluation of {Path(rep['bag']).name}", "",
         f"Pre-training task 0: {rep['pretrain_bag']}; start weights {Path(rep['checkpoint']).name}; budget "
         f"{rep['budget']} per task; {rep['wall_s'] / 60:.1f} min in all; {revision_label(rep.get('source'))}.", "",
         "Accuracy matrices R (pixel accuracy %, row = after training task i, row 0 = pre-trained; column = test "
         "frames of task j); metrics over the whole matrix, task 0 included (thesis eqs. 2.1-2.3, 3.1).", "",
         "## Continual-learning metrics", "", "| run | ACC | FWT | BWT | Omega_F |", "|---|---|---|---|---|"]
    for r in rep["runs"]:
        m = r.get("metrics", {})
        omega = m.get("Omega_F")
        L.append(f"| {r['name']} | {_f(m.get('ACC'))} | {_f(m.get('FWT'))} | {_f(m.get('BWT'))} | "
                 f"{'-' if omega is None or math.isnan(omega) else f'{omega:.3f}'} |")
    if rep.get("joint"):
        L += ["", "Joint reference (all tasks' ground truth at once, same steps): " +
              ", ".join(f"task {t} {a:.1f}" for t, a in zip(tasks, rep["joint"]))]
    ss = [r for r in rep["runs"] if r["track"] == "self_supervised"]
    if ss:
        L += ["", "## Self-supervised: pre-trained vs pseudo label vs adapted network", "",
              "Per target task, on its whole trajectory (every labelled frame, the frames the pseudo labels are made "
              "for; thesis table 5.3's setting) and on its test frames (the last 20 %, never trained on; R): the "
              "network that segmented the task in the loop (pre-trained for the first task, adapted to the earlier "
              "tasks after that), the shipped pre-trained network, the hindsight pseudo labels (dense: unlabeled "
              "pixels count as wrong), the network adapted on the task (after its training) and at the end.", "",
              "| run | task | frames | in the loop | pre-trained | pseudo label | adapted | final | gain over pre-trained |",
              "|---|---|---|---|---|---|---|---|---|"]
        base = ss[0]["R"][0], ss[0]["R_miou"][0]
        shipped = ss[0]["trajectory"]
        for r in ss:
            for i, t in enumerate(tasks[1:], start=1):
                g = r["graph"]["tasks"].get(str(t), {})
                p = g.get("pseudo_hindsight", {})
                net = g.get("network", {})
                tr = r["trajectory"].get(t) or r["trajectory"].get(str(t))
                pre = shipped.get(t) or shipped.get(str(t))

                def am(d: dict) -> str:
                    return f"{_f(d.get('acc', math.nan) * 100)} / {_f(d.get('miou', math.nan) * 100)}"
                L.append(f"| {r['name']} | {t} | trajectory | {am(net)} | {am(pre['pretrained'])} | "
                         f"{_f(p.get('dense_acc', math.nan) * 100)} / {_f(p.get('dense_miou', math.nan) * 100)} | "
                         f"{am(tr['adapted'])} | {am(tr['final'])} | "
                         f"{(tr['adapted']['acc'] - pre['pretrained']['acc']) * 100:+.1f} |")
                R, M = r["R"], r["R_miou"]
                L.append(f"| {r['name']} | {t} | test | - | {_f(base[0][i])} / {_f(base[1][i])} | - | "
                         f"{_f(R[i][i])} / {_f(M[i][i])} | {_f(R[-1][i])} / {_f(M[-1][i])} | {R[i][i] - base[0][i]:+.1f} |")
            L.append(f"| {r['name']} | 0 (pre-training) | test | - | {_f(base[0][0])} / {_f(base[1][0])} | - | - | "
                     f"{_f(r['R'][-1][0])} / {_f(r['R_miou'][-1][0])} | {r['R'][-1][0] - base[0][0]:+.1f} (forgetting) |")
        L += ["", "## Trainer figures", "", "Latencies from the task's pseudo labels to checkpoints (training starts "
              "when the task's labels are complete): the first checkpoint containing them (an intermediate one, every "
              "checkpoint_interval steps) and the task's final checkpoint, counted from the last and from the first "
              "label of the task.", "",
              "| run | task | images/s | first checkpoint after last label [s] | final checkpoint after last label [s] "
              "| after first label [s] |", "|---|---|---|---|---|---|"]
        notes = []
        for r in ss:
            tr = r["training"]
            for t in tasks[1:]:
                L.append(f"| {r['name']} | {t} | {_f(tr['images_per_s'].get(t))} | "
                         f"{_f(tr['first_checkpoint_after_last_label_s'].get(t))} | "
                         f"{_f(tr['latency_last_label_s'].get(t))} | {_f(tr['latency_first_label_s'].get(t))} |")
            swaps = list(tr["swap_after_publish_s"].values())
            if swaps:
                notes.append(f"Checkpoint published -> swapped in by the segmentation node ({r['name']}): median "
                             f"{np.median(swaps) * 1e3:.0f} ms, max {max(swaps) * 1e3:.0f} ms over {len(swaps)} checkpoints.")
        L += [""] + notes
        for r in ss:
            if r["graph"].get("link"):
                swaps = list(r["training"]["swap_after_publish_s"].values())
                L += ["", f"## Two hosts ({r['name']})", "", link_md(r["graph"]["link"])]
                if swaps:
                    L.append(f"Checkpoints across the link (published on the trainer host -> swapped in on the robot): "
                             f"median {np.median(swaps) * 1e3:.0f} ms, max {max(swaps) * 1e3:.0f} ms over {len(swaps)}.")
    L += ["", "## Accuracy matrices", ""]
    for r in rep["runs"]:
        L += [f"### {r['name']}", "", "| after \\ test | " + " | ".join(f"task {t}" for t in tasks) + " |",
              "|---|" + "---|" * len(tasks)]
        for i, row in enumerate(r["R"]):
            L.append(f"| {'pre-trained' if i == 0 else f'task {tasks[i]}'} | " + " | ".join(_f(v) for v in row) + " |")
        L += ["", f"R_{r['name']}.png, curves_{r['name']}.png", ""]
    return "\n".join(L) + "\n"
