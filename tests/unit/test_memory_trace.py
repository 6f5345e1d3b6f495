"""clseg_core.common.memory_trace: the soak's Python-side memory diagnosis."""
from __future__ import annotations

import sys
import tracemalloc

import numpy as np
import pytest

from clseg_core.common import memory_trace


def test_the_trace_names_the_line_that_holds_new_memory():
    was_tracing = tracemalloc.is_tracing()
    trace = memory_trace.MemoryTrace(top=3)
    try:
        first = trace.sample()
        assert first["growth"] == [] and first["traced_mb"] >= 0
        line = sys._getframe().f_lineno + 1
        held = np.ones(4_000_000, np.uint8)   # 4 MB that numpy reports to tracemalloc
        later = trace.sample()
        top = later["growth"][0]
        assert top["by"].endswith(f"tests/unit/test_memory_trace.py:{line}"), later["growth"]
        assert "numpy" in top["where"], top     # np.ones allocates inside numpy's Python code
        assert top["diff_mb"] >= 4.0 and later["traced_mb"] >= first["traced_mb"] + 4.0
        assert later["rss_mb"] is not None and later["rss_mb"] > 0
        del held
    finally:
        if not was_tracing:
            tracemalloc.stop()


def test_the_period_comes_from_the_environment(monkeypatch):
    monkeypatch.delenv(memory_trace.ENV, raising=False)
    assert memory_trace.period_from_env() is None
    monkeypatch.setenv(memory_trace.ENV, "60")
    assert memory_trace.period_from_env() == 60.0
    monkeypatch.setenv(memory_trace.ENV, "0")
    assert memory_trace.period_from_env() is None
    monkeypatch.setenv(memory_trace.ENV, "often")
    with pytest.raises(ValueError, match="CLSEG_TRACE_MEMORY='often': expected a period in seconds"):
        memory_trace.period_from_env()
