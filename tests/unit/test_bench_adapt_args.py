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
