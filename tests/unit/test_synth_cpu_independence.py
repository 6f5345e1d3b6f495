"""The room generator renders the same rooms on every CPU: numpy picks its SIMD kernels (AVX-512, AVX2,
none) at run time, and `NPY_DISABLE_CPU_FEATURES` makes this machine run the kernels another CPU would.
Before GENERATOR_VERSION 2 the trajectory's start sorted the clearance grid's ties by the kernel, so the
held-out office (and a source room of the sample) walked another path on a machine without AVX-512."""
from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

# rooms whose start the dispatched sort used to change (bags/adapt holdout office, sample source_b_4,
# bags/adapt tune/1): one trajectory digest per room
CHILD = """
import hashlib
import numpy as np
from clseg_core.sim.room_builder import make_room
from clseg_core.sim.styles import get_style
from clseg_core.sim.trajectory import trajectory
for style, seed, n in (("holdout_office", 7101, 200), ("source_b", 4, 150), ("random_100100", 9101, 200)):
    poses = trajectory(make_room(get_style(style), seed), n, seed)
    print(style, hashlib.sha256(np.stack(poses).tobytes()).hexdigest())
"""


def _dispatched() -> list[str]:
    """numpy's SIMD targets above its baseline that this CPU runs, lowest first."""
    umath = importlib.import_module("numpy._core._multiarray_umath")   # numpy's own record of them
    return [f for f in umath.__cpu_dispatch__ if umath.__cpu_features__.get(f)]


def _digests(disable: list[str]) -> str:
    import clseg_core
    sources = str(Path(clseg_core.__file__).resolve().parents[1])     # however this process found them
    env = dict(os.environ, NPY_DISABLE_CPU_FEATURES=" ".join(disable),
               PYTHONPATH=os.pathsep.join([sources, os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_trajectories_are_the_same_whichever_simd_kernels_numpy_runs():
    found = _dispatched()
    if not found:
        pytest.skip("numpy runs only its baseline kernels on this CPU: there is no other kernel to compare")
    # all of them (this CPU), only the lowest (AVX2 on x86), none (the baseline: an older or another CPU)
    levels = [[], found[1:], found] if len(found) > 1 else [[], found]
    digests = [_digests(disable) for disable in levels]
    assert len(digests[0].split("\n")) == 4, digests[0]
    for disable, d in zip(levels[1:], digests[1:]):
        assert d == digests[0], f"with NPY_DISABLE_CPU_FEATURES='{' '.join(disable)}':\n{d}\nagainst\n{digests[0]}"
