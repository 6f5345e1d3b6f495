"""Keep glibc malloc from giving freed memory back to the kernel after every frame.

Every frame allocates and frees the same few large buffers (network activations, logits, images;
1 to 30 MB). With glibc's defaults those are either mmap'ed and unmapped per allocation, or freed
to the top of a thread's heap and trimmed back to the kernel; either way the next frame page-faults
the memory in again. Measured in the segmentation node at 320x240 (one thread): about 2,500 minor
page faults and 4 to 8 ms of kernel time per frame, a third of the forward pass; with the settings
below, none (see docs/benchmarks.md, "Segmentation node speed").

`retain_freed_memory()` sets a fixed mmap threshold (blocks below it come from the heap and are
reused) and a large trim threshold (freed heap memory stays mapped), and one malloc arena for the
whole process. glibc gives threads arenas of their own (up to 8 per core); memory freed in one
thread's arena is not reused by another, and with the trim threshold above each arena stays at its
own peak. A checkpoint hot swap re-exports the network in one thread while frames are segmented in
another: measured with `./clseg bench swap_memory` (8 swaps of the onnxruntime segmenter, swap and
predict in their own threads), RSS grew 784 -> 1064 MB (+36 %, still rising at swap 5) with glibc's
arenas, 773 -> 880 MB with one (+14 %, all of it at the first swap, when two networks coexist; flat
from swap 2). That first step is a high-water mark the trim threshold keeps: the segmentation node
gives it back after each swap (`release_freed_memory`; 773 -> 753 MB over 8 swaps). Every node process calls it
(`clseg_nodes.runtime.node.run`), so do `./clseg` and the benchmarks. A process's resident memory
then stays at its peak instead of shrinking between frames. It is a no-op where the C library is
not glibc.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging
from typing import Any

log = logging.getLogger(__name__)

# mallopt(3) parameter numbers from glibc's malloc.h.
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
M_ARENA_MAX = -8

MMAP_THRESHOLD = 64 * 1024 * 1024
TRIM_THRESHOLD = 512 * 1024 * 1024
ARENAS = 1


def _glibc(name: str) -> Any | None:
    """glibc's function `name` (None where the C library has no such function)."""
    try:
        return getattr(ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6"), name)
    except (OSError, AttributeError):
        return None


def retain_freed_memory(mmap_threshold: int = MMAP_THRESHOLD, trim_threshold: int = TRIM_THRESHOLD,
                        arenas: int = ARENAS) -> bool:
    """Apply the malloc settings above to this process (call it before threads start: arenas are
    made when a thread first allocates); True when glibc accepted them. arenas 0: glibc's default."""
    mallopt = _glibc("mallopt")
    if mallopt is None:
        log.debug("no glibc mallopt; allocator settings left as they are")
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    ok = bool(mallopt(M_MMAP_THRESHOLD, mmap_threshold)) and bool(mallopt(M_TRIM_THRESHOLD, trim_threshold))
    if arenas > 0:
        ok = bool(mallopt(M_ARENA_MAX, arenas)) and ok
    if not ok:
        log.warning("mallopt refused the allocator settings; frames may page-fault their buffers in again")
    return ok


def release_freed_memory() -> bool:
    """Give the heap's free memory back to the kernel now (glibc's malloc_trim(0)); True when some was.

    For a one-off peak, not for every frame: a checkpoint hot swap holds two networks (and the
    export's scratch) for a moment, and with the trim threshold above that high-water mark would stay
    resident for the process's life. The next frame page-faults its buffers in once. A no-op where the
    C library is not glibc."""
    trim = _glibc("malloc_trim")
    if trim is None:
        return False
    trim.argtypes = (ctypes.c_size_t,)
    trim.restype = ctypes.c_int
    return bool(trim(0))
