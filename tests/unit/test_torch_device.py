"""Which torch device a node runs on (clseg_core/common/torch_device.py), and the set-up's disk check."""
from __future__ import annotations

import pytest
import torch

from clseg_core.common.torch_device import resolve_device
from clseg_tools import bootstrap


def test_cpu_is_taken_as_is():
    assert resolve_device("cpu") == ("cpu", None)
    assert resolve_device("") == ("cpu", None)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_missing_gpu_falls_back_to_the_cpu_with_the_reason():
    device, why = resolve_device("cuda:0")
    assert device == "cpu" and "CUDA is not available" in why


def test_unknown_device_is_refused():
    with pytest.raises(ValueError, match="'cpu', 'cuda' or 'cuda:N'"):
        resolve_device("tpu")


def test_install_refuses_a_disk_without_room(tmp_path, capsys):
    with pytest.raises(SystemExit):
        bootstrap.check_free_space(tmp_path, need_gb=1e9)
    err = capsys.readouterr().err
    assert "GB free" in err and "CLSEG_VENV" in err
    bootstrap.check_free_space(tmp_path, need_gb=0.0)  # room enough: returns
