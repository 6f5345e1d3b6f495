"""Progress of long work (synthetic rooms, conversions, evaluations): a tqdm bar with ETA on a
terminal, plain lines every `period_s` seconds elsewhere (CI, a log file), where a bar's carriage
returns would make one unreadable line. `CLSEG_PROGRESS=plain` asks for the lines on a terminal too.
No ROS imports."""
from __future__ import annotations

import os
import sys
import time
from typing import IO, Iterable, Iterator, TypeVar

T = TypeVar("T")


def _bar_wanted(stream: IO[str]) -> bool:
    return stream.isatty() and os.environ.get("CLSEG_PROGRESS", "") != "plain" and not os.environ.get("CI")


class Progress:
    """Counts done of `total` units (None: unknown); `update(done)` sets the count."""

    def __init__(self, total: int | None, desc: str, unit: str = "frames", stream: IO[str] | None = None,
                 period_s: float = 10.0) -> None:
        self.total, self.desc, self.unit, self.period_s = total, desc, unit, period_s
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0
        self.t0 = self._last = time.monotonic()
        self._bar = None
        if _bar_wanted(self.stream):
            from tqdm import tqdm
            self._bar = tqdm(total=total, desc=desc, unit=unit, file=self.stream, leave=False)

    def update(self, done: int) -> None:
        if done <= self.done:
            return
        if self._bar is not None:
            self._bar.update(done - self.done)
        self.done = done
        now = time.monotonic()
        if self._bar is None and now - self._last >= self.period_s:
            self._last = now
            print(self.line(now), file=self.stream, flush=True)

    def line(self, now: float | None = None) -> str:
        elapsed = (time.monotonic() if now is None else now) - self.t0
        of = f"/{self.total}" if self.total else ""
        text = f"{self.desc}: {self.done}{of} {self.unit}, {elapsed:.0f} s"
        if self.total and 0 < self.done < self.total:
            text += f", about {elapsed * (self.total - self.done) / self.done:.0f} s left"
        return text

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def progress(items: Iterable[T], total: int | None, desc: str, unit: str = "frames",
             stream: IO[str] | None = None, period_s: float = 10.0) -> Iterator[T]:
    """`items`, counted into a Progress as they are taken."""
    p = Progress(total, desc, unit, stream, period_s)
    try:
        for n, item in enumerate(items, 1):
            yield item
            p.update(n)
    finally:
        p.close()
