"""`bench adapt`'s --json: a folder it cannot make fails before any minute of work; one it can is made."""
from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks import bench_adapt
from clseg_core.io.bag_source import BagError


def test_json_folder_that_cannot_be_made_fails_at_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(SystemExit) as exc:
        bench_adapt.main(["--bag", str(tmp_path / "no_bag"), "--json", str(blocker / "sub" / "rows.json")])
    assert exc.value.code == 2
    assert "cannot make its folder" in capsys.readouterr().err


def test_json_folder_is_made_before_the_bags_are_read(tmp_path: Path) -> None:
    target = tmp_path / "runs" / "measure" / "rows.json"
    with pytest.raises(BagError, match="does not exist"):   # the bag is read after the folder is made
        bench_adapt.main(["--bag", str(tmp_path / "no_bag"), "--json", str(target)])
    assert target.parent.is_dir()
    assert not target.exists()


def test_rounds_needs_one_room_runs_on_pseudo_labels(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for extra in (["--rounds", "0"], ["--rounds", "2", "--sequence"], ["--rounds", "2", "--labels", "ground_truth"]):
        with pytest.raises(SystemExit) as exc:
            bench_adapt.main(["--bag", str(tmp_path / "no_bag"), *extra])
        assert exc.value.code == 2
        assert "--rounds" in capsys.readouterr().err


@pytest.mark.slow
def test_a_second_round_labels_the_room_again_and_trains_on_it(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """Two rounds on a tiny room, a few steps each: both rounds' rows, and the room labelled again."""
    import json

    from clseg_core.sim.pretrain_bank import RoomSpec, write_rooms
    room = write_rooms(tmp_path / "room", [RoomSpec("target_night", 5, 8, stride=15)], train=0.75,
                       log=lambda m: None, first_task=1)
    replay = write_rooms(tmp_path / "replay", [RoomSpec("source_a", 1, 8, stride=15)], train=0.5, log=lambda m: None)
    out = tmp_path / "rows.json"
    assert bench_adapt.main(["--bag", str(room), "--replay-bag", str(replay), "--rounds", "2", "--json", str(out),
                             "--variant", "tiny:budget_steps=2,batch_size=2,guard_size=1,min_samples=2"]) == 0
    rows = json.loads(out.read_text())
    assert sorted(rows) == ["tiny", "tiny@round2"]
    assert [r["room"] for r in rows["tiny@round2"]] == ["room/1"]
    printed = capsys.readouterr().out
    assert "room/1 round 2 (tiny, seed 0): 6 training frames" in printed, printed
