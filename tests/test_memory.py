"""Keeping freed heap memory for reuse: a planning cycle's temporaries stop page-faulting."""

from __future__ import annotations

import platform
import resource
import subprocess
import sys

import pytest

glibc = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="needs glibc's mallopt")

# A cycle as the planner allocates: several megabyte arrays alive together, then all freed.
_CYCLES = """
import resource, sys
import numpy as np
if sys.argv[1] == "retain":
    from panelnav.planners.memory import retain_freed_memory
    assert retain_freed_memory() and retain_freed_memory()
def cycles(count):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(count):
        alive = [np.ones(180_000) for _ in range(8)]  # 8 arrays of 1.4 MB, written
        del alive
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
cycles(2)
print(cycles(10))
"""


def _faults(mode: str) -> int:
    # A fresh interpreter each: the setting is process-wide and cannot be taken back.
    out = subprocess.run(
        [sys.executable, "-c", _CYCLES, mode], capture_output=True, text=True, check=True
    )
    return int(out.stdout.strip())


@glibc
def test_freed_memory_is_reused_without_page_faults() -> None:
    pages_per_cycle = 8 * 180_000 * 8 // resource.getpagesize()
    # glibc's defaults trim the heap after each cycle: every cycle faults its pages again.
    assert _faults("default") > 5 * pages_per_cycle
    assert _faults("retain") < pages_per_cycle
