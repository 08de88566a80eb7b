"""The helpers benchmarks/server_load.py computes its figures with (the benchmark itself is a
command whose results are committed, not a test)."""
from __future__ import annotations

import importlib.util
import os
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def server_load():
    spec = importlib.util.spec_from_file_location("server_load", ROOT / "benchmarks" / "server_load.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads Linux's /proc")
def test_cpu_seconds_counts_this_process_working_and_not_sleeping(server_load):
    before = server_load.cpu_seconds(os.getpid())
    t0 = time.process_time()
    while time.process_time() - t0 < 0.3:  # work
        sum(range(1000))
    worked = server_load.cpu_seconds(os.getpid()) - before
    time.sleep(0.3)  # no work
    slept = server_load.cpu_seconds(os.getpid()) - before - worked
    assert 0.25 <= worked <= 1.0  # clock ticks are 10 ms; other threads of this process may add a little
    assert slept < 0.1


def test_cpu_seconds_of_no_process_is_none(server_load):
    assert server_load.cpu_seconds(None) is None
    assert server_load.cpu_seconds(2**22 + 12345) is None  # above Linux's largest pid


def test_server_timing_reads_each_metric_and_the_batch_size(server_load):
    header = 'app;dur=12.5, vote-queue;dur=3.0, vote-batch;desc="7"'
    assert server_load.server_timing(header) == {"app": 12.5, "vote-queue": 3.0, "vote-batch": 7.0}
