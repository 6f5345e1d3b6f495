"""The process-wide malloc settings (clseg_core/common/allocator.py): freed memory stays resident until
`release_freed_memory` gives it back (what the segmentation node does after a checkpoint hot swap).
Run in a child process: the settings hold for a process's whole life."""
from __future__ import annotations

import subprocess
import sys

import pytest

CHILD = """
from clseg_core.common.allocator import release_freed_memory, retain_freed_memory
def rss():
    return int(open('/proc/self/statm').read().split()[1]) * 4096 / 1e6
if not retain_freed_memory():
    print('no-glibc'); raise SystemExit
blocks = [bytearray(b'x' * (1 << 20)) for _ in range(200)]   # 200 MB of touched heap blocks
peak = rss()
del blocks
kept = rss()
released = release_freed_memory()
print(peak, kept, rss(), released)
"""


def test_freed_memory_stays_until_released():
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, check=True).stdout.split()
    if out == ["no-glibc"]:
        pytest.skip("not glibc: the allocator settings are a no-op")
    peak, kept, after = map(float, out[:3])
    assert kept > peak - 20, "freed heap memory was trimmed without being asked (the frames' buffers would page-fault)"
    assert after < kept - 150 and out[3] == "True", f"malloc_trim gave back {kept - after:.0f} of 200 MB"
