"""The stall bench's clocks: another thread's CPU time, the UI thread's run and wait times, call sites."""

from __future__ import annotations

import sys
import threading
import time

import pytest

pytest.importorskip("PySide6")

from evsort.app.gui import stall_bench  # noqa: E402


def _spin(seconds: float) -> None:
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


def test_another_threads_cpu_time_is_read():
    done, release = threading.Event(), threading.Event()

    def work():
        _spin(0.05)
        done.set()
        release.wait()

    t = threading.Thread(target=work)
    t.start()
    done.wait()
    clocks = stall_bench._thread_clocks()
    release.set()
    t.join()
    assert threading.get_ident() not in clocks  # the caller's own clock is left out
    assert clocks[t.ident] >= 50.0


@pytest.mark.skipif(stall_bench._schedstat() is None, reason="no /proc/thread-self/schedstat")
def test_the_ui_threads_run_time_counts_its_own_work_not_its_sleep():
    run0, _ = stall_bench._schedstat()
    _spin(0.03)
    time.sleep(0.05)
    run1, _ = stall_bench._schedstat()
    assert 30.0 <= run1 - run0 < 75.0


def test_a_call_site_names_file_line_and_function():
    line = sys._getframe().f_lineno + 1
    site = stall_bench._site(sys._getframe(), depth=1)
    assert site == f"test_stall_bench.py:{line} test_a_call_site_names_file_line_and_function"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread niceness is Linux's")
def test_a_worker_lowers_its_own_threads_priority_only():
    import os

    from evsort.app.gui.worker import lower_thread_priority

    main_before = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    seen = {}

    def work():
        tid = threading.get_native_id()
        before = os.getpriority(os.PRIO_PROCESS, tid)
        lower_thread_priority(3)
        seen["step"] = os.getpriority(os.PRIO_PROCESS, tid) - before
        lower_thread_priority(0)  # nothing
        seen["again"] = os.getpriority(os.PRIO_PROCESS, tid) - before

    t = threading.Thread(target=work)
    t.start()
    t.join()
    expected = min(3, 19 - main_before)
    assert seen == {"step": expected, "again": expected}
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == main_before  # the UI thread keeps its own
