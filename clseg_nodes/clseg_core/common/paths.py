"""Where the repository is: ``CLSEG_ROOT`` if set (an installed copy, a test's checkout), else the
checkout this file is in. Every module that needs params/, models/, bags/ or runs/ takes it from here."""
from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(os.environ.get("CLSEG_ROOT", Path(__file__).resolve().parents[3]))
PARAMS = ROOT / "params"
# The shipped pre-trained Fast-SCNN (clseg_core.learning.checkpoint re-exports it): here, so that what only needs
# its path (the nodes' parameter tables) does not import torch.
SHIPPED_CHECKPOINT = ROOT / "models" / "fast_scnn_synth_dr.safetensors"
