"""The driver gives the memory malloc holds free back to the system, rate-limited."""
import sys

import pytest

from enginesim.execution import devices


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")
def test_free_memory_is_given_back_at_most_once_per_interval(monkeypatch):
    monkeypatch.setattr(devices, "_last_trim", [0.0])
    assert devices.return_free_memory(min_interval_s=60.0) is True
    assert devices.return_free_memory(min_interval_s=60.0) is False
    assert devices.return_free_memory(min_interval_s=0.0) is True
