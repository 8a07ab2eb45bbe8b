"""Worker pools stop with their caller: an interrupt terminates running tasks and cancels
queued ones instead of waiting for them (grf_train.pool)."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest
from grf_train.pool import worker_pool

# Long enough that a pool drained on exit (the plain executor) would write the marker first.
SLEEP_S = 15.0
# How long a worker process may take to start its first task on a loaded machine (a deadline on
# the wait, not a timing target).
START_TIMEOUT_S = 120.0


def sleep_then_mark(marker: str) -> str:
    """A task that sleeps, then leaves a file behind."""
    time.sleep(SLEEP_S)
    Path(marker).write_text("ran to the end")
    return marker


def started(marker: str) -> str:
    """A task that says it has begun, then sleeps."""
    Path(marker).write_text("started")
    return sleep_then_mark(marker + ".end")


def sigint_handler_is_ignore() -> bool:
    return signal.getsignal(signal.SIGINT) == signal.SIG_IGN


def test_workers_leave_an_interrupt_to_the_caller() -> None:
    with worker_pool(1) as pool:
        assert pool.submit(sigint_handler_is_ignore).result() is True


def test_an_interrupt_terminates_running_tasks_and_cancels_queued_ones(tmp_path: Path) -> None:
    begun = tmp_path / "begun"
    queued = [str(tmp_path / f"queued-{k}") for k in range(3)]
    with pytest.raises(KeyboardInterrupt), worker_pool(1) as pool:
        running = pool.submit(started, str(begun))
        later = [pool.submit(sleep_then_mark, m) for m in queued]
        deadline = time.monotonic() + START_TIMEOUT_S
        while not begun.exists():  # the first task is running in the worker
            assert time.monotonic() < deadline, "the worker never started the first task"
            time.sleep(0.05)
        raise KeyboardInterrupt
    assert not (tmp_path / "begun.end").exists(), "the running task was waited for"
    assert not any(Path(m).exists() for m in queued), "a queued task ran"
    assert all(f.cancelled() or f.exception() is not None for f in later)
    assert running.done()


def test_a_clean_exit_waits_for_the_results(tmp_path: Path) -> None:
    with worker_pool(2) as pool:
        futures = [pool.submit(pow, k, 2) for k in range(5)]
    assert [f.result() for f in futures] == [0, 1, 4, 9, 16]
