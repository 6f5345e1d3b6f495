"""Which torch device a node runs on: the one asked for, or the CPU (with the reason) where it is absent."""
from __future__ import annotations

import torch


def resolve_device(requested: str) -> tuple[str, str | None]:
    """(device to use, warning or None). 'cpu', 'cuda', 'cuda:N'; a missing GPU falls back to the CPU
    (a robot keeps running, slower) and says so; anything else is an error naming the choices."""
    name = requested.strip() or "cpu"
    if name == "cpu":
        return "cpu", None
    if name == "cuda" or (name.startswith("cuda:") and name[5:].isdigit()):
        if not torch.cuda.is_available():
            return "cpu", f"device '{name}' requested but CUDA is not available here; running on the CPU"
        index = int(name[5:]) if ":" in name else 0
        if index >= torch.cuda.device_count():
            return "cpu", (f"device '{name}' requested but this machine has {torch.cuda.device_count()} GPU(s); "
                           "running on the CPU")
        return name, None
    raise ValueError(f"device must be 'cpu', 'cuda' or 'cuda:N', not '{requested}'")
