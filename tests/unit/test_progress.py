"""Progress of long work: plain lines with an estimate of the time left where there is no terminal."""
from __future__ import annotations

import io

from clseg_core.common.progress import Progress, progress


def test_plain_lines_count_and_estimate_where_there_is_no_terminal():
    out = io.StringIO()                       # not a TTY, as in CI or a log file
    items = list(progress(range(5), 5, "scene a", stream=out, period_s=0.0))
    assert items == [0, 1, 2, 3, 4]
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("scene a: 1/5 frames, ") and "s left" in lines[0], lines
    assert lines[-1].startswith("scene a: 5/5 frames, ") and "left" not in lines[-1], lines


def test_lines_come_at_most_once_a_period_and_never_backwards():
    out = io.StringIO()
    p = Progress(100, "[eval] run: bag played", unit="%", stream=out, period_s=3600.0)
    for done in (5, 10, 10, 7, 50):
        p.update(done)
    p.close()
    assert out.getvalue() == ""               # within the first hour: no line yet
    assert p.done == 50
    assert p.line().startswith("[eval] run: bag played: 50/100 %, ")
