"""The local executor's promises: results in task order, one retry, a dead pool process survived,
a task that failed twice reported with its label while the others' results come back, a task whose
input is bad (a malformed capture) reported after one attempt."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from firmware_bridge.cluster.executor import ATTEMPTS, ExecutorSpec, run_tasks
from firmware_bridge.errors import CaptureError


def square_slowly_reversed(task: tuple[int, int]) -> int:
    """Later tasks finish first (fewer iterations), so completion order is not task order."""
    i, n = task
    total = 0
    for _ in range((n - i) * 20000):
        total += 1
    return i * i


def flaky(task: tuple[str, int]) -> int:
    """Fails on its first attempt (leaves a marker), succeeds on the second."""
    folder, i = task
    marker = Path(folder) / f"tried-{i}"
    if not marker.exists():
        marker.write_text("1")
        raise RuntimeError(f"first attempt of {i}")
    return i


def dies_once(task: tuple[str, int]) -> int:
    """Its process dies (as a killed worker) on the first attempt of task 0."""
    folder, i = task
    marker = Path(folder) / f"died-{i}"
    if i == 0 and not marker.exists():
        marker.write_text("1")
        os._exit(1)
    return i + 100


def fails_for_odd(task: int) -> int:
    if task % 2:
        raise ValueError(f"odd task {task}\nsecond line")
    return task


def corrupt_capture_for_even(task: tuple[str, int]) -> int:
    """Even tasks read a "capture" that is malformed; every attempt leaves a marker."""
    folder, i = task
    with open(Path(folder) / f"attempts-{i}", "a") as f:
        f.write("x")
    if i % 2 == 0:
        raise CaptureError(f"c{i}.pcapng at offset 0: not a pcapng file")
    return i


class Count:
    def __init__(self) -> None:
        self.done = 0

    def advance(self, n: int = 1) -> None:
        self.done += n


@pytest.mark.parametrize("workers", [1, 2])
def test_results_come_back_in_task_order(workers):
    tasks = [(i, 6) for i in range(6)]
    count = Count()
    out = run_tasks(square_slowly_reversed, tasks, executor=ExecutorSpec(), workers=workers, progress=count)
    assert out.results == [i * i for i in range(6)] and not out.failures
    assert count.done == 6


@pytest.mark.parametrize("workers", [1, 2])
def test_a_task_that_fails_once_is_retried(tmp_path, workers):
    out = run_tasks(flaky, [(str(tmp_path), i) for i in range(4)], workers=workers)
    assert out.results == [0, 1, 2, 3] and not out.failures
    assert len(list(tmp_path.glob("tried-*"))) == 4  # each did fail once


def test_a_dead_pool_process_is_survived(tmp_path):
    out = run_tasks(dies_once, [(str(tmp_path), i) for i in range(4)], workers=2)
    assert (tmp_path / "died-0").exists()
    assert out.results == [100, 101, 102, 103] and not out.failures


@pytest.mark.parametrize("workers", [1, 2])
def test_a_task_that_fails_twice_is_reported_and_the_others_still_come_back(workers):
    count = Count()
    out = run_tasks(fails_for_odd, list(range(5)), workers=workers, label=lambda t: f"seed {t}", progress=count)
    assert out.results == [0, None, 2, None, 4]
    assert [f.label for f in out.failures] == ["seed 1", "seed 3"]
    text = str(out.failures[0])
    assert text == f"seed 1: failed {ATTEMPTS} times: ValueError: odd task 1 second line"  # one line
    assert count.done == 5


@pytest.mark.parametrize("workers", [1, 2])
def test_a_task_on_bad_input_is_reported_after_one_attempt(tmp_path, workers):
    count = Count()
    out = run_tasks(corrupt_capture_for_even, [(str(tmp_path), i) for i in range(4)], workers=workers,
                    label=lambda t: f"capture c{t[1]}.pcapng", progress=count)
    assert out.results == [None, 1, None, 3]
    assert [str(f) for f in out.failures] == [
        "capture c0.pcapng: bad input, not retried: c0.pcapng at offset 0: not a pcapng file",
        "capture c2.pcapng: bad input, not retried: c2.pcapng at offset 0: not a pcapng file"]
    assert {p.name: p.read_text() for p in tmp_path.glob("attempts-*")} == {f"attempts-{i}": "x" for i in range(4)}
    assert count.done == 4
    assert out.exit_code == 1  # the others came back


@pytest.mark.parametrize("workers", [1, 2])
def test_the_exit_code_is_2_only_when_every_task_was_bad_input(tmp_path, workers):
    bad = run_tasks(corrupt_capture_for_even, [(str(tmp_path), i) for i in (0, 2)], workers=workers)
    assert bad.succeeded == [] and len(bad.failures) == 2 and bad.exit_code == 2
    failed = run_tasks(fails_for_odd, [1, 3], workers=workers)  # failed twice, not on their input
    assert failed.succeeded == [] and failed.exit_code == 1
    assert run_tasks(fails_for_odd, [0, 2], workers=workers).exit_code == 0
