"""Where the repository is: ``CLSEG_ROOT`` if set (an installed copy, a test's checkout), else the
checkout this file is in. Every module that needs params/, models/, bags/ or runs/ takes it from here."""
from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(os.environ.get("CLSEG_ROOT", Path(__file__).resolve().parents[2]))
PARAMS = ROOT / "params"
