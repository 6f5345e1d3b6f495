"""Run events (clseg_core.common.run_events): the file the evaluation reads instead of log wording."""
from __future__ import annotations

import multiprocessing as mp

from clseg_core.common.run_events import ENV, RunEvents, read_events


def _writer(path: str, node: str, n: int) -> None:
    ev = RunEvents(node, path)
    for i in range(n):
        ev.emit("tick", i=i, pad="x" * 2000)     # long lines: appends must still not interleave
    ev.close()


def test_events_of_several_processes_are_whole_lines_in_one_file(tmp_path):
    path = tmp_path / "events.jsonl"
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(str(path), f"n{k}", 200)) for k in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    events = read_events(path)
    assert len(events) == 600
    for k in range(3):
        mine = [e["i"] for e in events if e["node"] == f"n{k}"]
        assert mine == list(range(200))                # each writer's events in its order
    assert all(e["event"] == "tick" and e["t"] > 0 for e in events)


def test_unset_path_writes_nothing_and_nan_becomes_null(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    RunEvents.from_env("trainer").emit("task_trained", task=1)     # no file anywhere, no error
    monkeypatch.setenv(ENV, str(tmp_path / "e.jsonl"))
    ev = RunEvents.from_env("trainer")
    ev.emit("task_trained", task=1, after_last_label_s=float("nan"))
    ev.emit("checkpoint_published", version=2)
    (trained,) = read_events(tmp_path / "e.jsonl", "task_trained")
    assert trained["after_last_label_s"] is None and trained["task"] == 1 and trained["node"] == "trainer"
    assert [e["event"] for e in read_events(tmp_path / "e.jsonl")] == ["task_trained", "checkpoint_published"]


def test_a_cut_off_last_line_and_a_missing_file_are_tolerated(tmp_path):
    assert read_events(tmp_path / "none.jsonl") == []
    path = tmp_path / "e.jsonl"
    RunEvents("player", path).emit("done", frames=3)
    with open(path, "a") as f:
        f.write('{"t": 1, "node": "trainer", "ev')           # a crash mid-write
    assert [e["event"] for e in read_events(path)] == ["done"]


def test_an_unwritable_file_is_reported_not_raised(tmp_path):
    ev = RunEvents("mapper", tmp_path / "no_such_dir" / "e.jsonl")
    ev.emit("x")
    assert ev.error and "no_such_dir" in ev.error
