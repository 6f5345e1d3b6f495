"""Where the repository is: ``CLSEG_ROOT`` if set (an installed copy, a test's checkout), else the
checkout this file is in. Every module that needs params/, models/, bags/ or runs/ takes it from here."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

ROOT = Path(os.environ.get("CLSEG_ROOT", Path(__file__).resolve().parents[3]))
PARAMS = ROOT / "params"
# The shipped pre-trained Fast-SCNN (clseg_core.learning.checkpoint re-exports it): here, so that what only needs
# its path (the nodes' parameter tables) does not import torch.
SHIPPED_CHECKPOINT = ROOT / "models" / "fast_scnn_synth_dr.safetensors"


def source_revision(root: Path = ROOT) -> str | None:
    """The commit of the checkout at `root` ("4fcf11d", "4fcf11d+changes" with uncommitted edits to
    tracked files), for reports to say what code made their figures; None outside a git checkout or
    without git."""
    try:
        def git(*args: str) -> str:
            return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10,
                                  check=True).stdout.strip()
        commit = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+changes" if dirty else "")


def run_revision(at_start: str | None, root: Path = ROOT) -> str | None:
    """What a report says made a run that began at `at_start` (a `source_revision()` value): that commit,
    and where the checkout moved to if it moved while the run went on (its nodes started from the code of
    the start; a commit made meanwhile is not what made the figures)."""
    now = source_revision(root)
    return at_start if now == at_start else f"{at_start} (checkout at {now} when the run ended)"


def revision_label(source: str | None) -> str:
    """How a report names the code that made it, from a `source_revision()` value."""
    return f"clseg {source or 'of unknown revision'}"
