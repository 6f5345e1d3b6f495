"""Writing a file whole or not at all."""
from __future__ import annotations

import os
from pathlib import Path


def atomic_write(path: Path, data: bytes | str) -> None:
    """`data` to `path` through `path.tmp` and a rename: a process stopped while writing (a crash, a
    full disk) leaves the previous file, never half a new one."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    if isinstance(data, str):
        tmp.write_text(data)
    else:
        tmp.write_bytes(data)
    os.replace(tmp, path)
