"""Where tasks run: the local process pool, a running Dask scheduler, or a Dask LocalCluster.

::

    --executor local              this machine's process pool (--workers N, default one per core;
                                  one task or one worker: in this process)
    --executor dask://HOST:PORT   a distributed.Client on a running scheduler (its workers, wherever)
    --executor dask               a LocalCluster on this machine (--workers N processes, one thread each)

A task is plain data (a seed or a capture path, and the config as plain dicts) and a
module-level function of it; its result is a plain record (dicts, lists, numbers,
text). The function runs the same code whichever executor ran it, so the same
task gives the same record bit for bit (on the same versions of the packages and
the same CPU kind: numba and numpy may round differently on another one).

Failures. A task that raises is run once more (Dask: ``retries=1``; the pool:
resubmitted); a Dask worker that dies has its tasks rescheduled by the
scheduler (its ``allowed-failures``); a dead pool process breaks the pool, which
is rebuilt and counts one attempt for the tasks it held. A task whose input is bad
(a malformed capture or config: :data:`BAD_INPUT`) fails the same way every time
and is not run again: a corrupt capture of gigabytes is not decoded twice. A task
that failed (twice, or once on bad input) is a :class:`TaskFailure` (its label:
the seed or the capture, and the error as text), and the other tasks' results are
still returned, in task order.
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import os
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

from firmware_bridge.errors import BridgeError, CaptureError, ConfigError, UsageError

log = logging.getLogger(__name__)

__all__ = ["EXTRA", "ExecutorSpec", "TaskError", "TaskFailure", "Outcome", "executor_spec", "require_cluster",
           "missing_cluster_packages", "run_tasks", "ATTEMPTS", "BAD_INPUT", "CONNECT_TIMEOUT_S"]

EXTRA = "cluster"
#: a task is run at most this many times (one retry)
ATTEMPTS = 2
#: errors of the task's input itself: the same on every attempt, so the task is not run again
BAD_INPUT = (CaptureError, ConfigError)
#: how long a Client waits for the scheduler of ``dask://HOST:PORT``
CONNECT_TIMEOUT_S = 10.0
_MODULES = {"dask": ("dask", "distributed"), "parquet": ("pyarrow",)}
_DISTS = {"dask": "dask[distributed]", "distributed": "dask[distributed]", "pyarrow": "pyarrow"}


def missing_cluster_packages(*, dask: bool = False, parquet: bool = False) -> list[str]:
    """The distributions of the cluster extra that ``dask`` and/or ``parquet`` need and that are absent."""
    missing: list[str] = []
    for need, wanted in (("dask", dask), ("parquet", parquet)):
        for module in _MODULES[need] if wanted else ():
            if importlib.util.find_spec(module) is None and _DISTS[module] not in missing:
                missing.append(_DISTS[module])
    return missing


def require_cluster(what: str, *, dask: bool = False, parquet: bool = False) -> None:
    """UsageError naming the extra when ``what`` (an option) needs packages that are not installed."""
    missing = missing_cluster_packages(dask=dask, parquet=parquet)
    if missing:
        raise UsageError(f"{what} needs the {EXTRA} extra ({', '.join(missing)}), which is not installed: "
                         f"pip install 'firmware-bridge[{EXTRA}]'")


@dataclass(frozen=True)
class ExecutorSpec:
    """``local``, or ``dask`` with a scheduler address (``tcp://HOST:PORT``) or None (a LocalCluster)."""

    kind: str = "local"
    address: str | None = None

    def __str__(self) -> str:
        if self.kind == "local":
            return "local"
        return f"dask://{self.address.removeprefix('tcp://')}" if self.address else "dask"


def executor_spec(text: str) -> ExecutorSpec:
    """The argparse type of ``--executor``: ``local``, ``dask`` or ``dask://HOST:PORT``; the dask forms
    need the cluster extra (checked here, so that a missing extra stops the command as it is parsed)."""
    if text == "local":
        return ExecutorSpec()
    if text == "dask":
        spec = ExecutorSpec("dask")
    elif text.startswith("dask://"):
        host, sep, port = text[len("dask://"):].rpartition(":")
        if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            raise argparse.ArgumentTypeError(f"expected dask://HOST:PORT with a port 1..65535, got {text!r}")
        spec = ExecutorSpec("dask", f"tcp://{host}:{int(port)}")
    else:
        raise argparse.ArgumentTypeError(f"expected local, dask or dask://HOST:PORT, got {text!r}")
    try:
        require_cluster(f"--executor {text}", dask=True)
    except UsageError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix(f"--executor {text} ")) from None
    return spec


class TaskError(RuntimeError):
    """What a task raised, as text (so that it pickles back from any worker)."""


@dataclass(frozen=True)
class TaskFailure:
    label: str  # "seed 7", "capture A.pcapng"
    error: str
    bad_input: bool = False  # failed once on its input (BAD_INPUT), not run again

    def __str__(self) -> str:
        if self.bad_input:
            return f"{self.label}: bad input, not retried: {self.error}"
        return f"{self.label}: failed {ATTEMPTS} times: {self.error}"

    def record(self, what: str, convert: Callable[[str], Any] = str) -> dict[str, Any]:
        """The ``--json`` entry of ``failed``: ``{what: the label without "what ", "error": ...}``
        (``record("capture")``, ``record("seed", int)``)."""
        return {what: convert(self.label.removeprefix(f"{what} ")), "error": self.error}


@dataclass(frozen=True)
class _BadInput:
    """What a worker returns (not raises: Dask would run it again) when the task's input is bad."""

    error: str


@dataclass
class Outcome:
    """Results in task order (None where the task failed) and the failures."""

    results: list[Any]
    failures: list[TaskFailure] = field(default_factory=list)

    @property
    def succeeded(self) -> list[Any]:
        return [r for r in self.results if r is not None]

    @property
    def exit_code(self) -> int:
        """0 when every task succeeded; 2 when none did and every one failed on its input (the command's
        input was wrong, as a bad file given to a single-capture command); 1 otherwise (something failed)."""
        if not self.failures:
            return 0
        if not self.succeeded and all(f.bad_input for f in self.failures):
            return 2
        return 1


def _error_text(exc: BaseException) -> str:
    """One line: the error's type (unless it is one of ours) and message, whitespace folded, at most 500 chars."""
    text = " ".join((str(exc) or type(exc).__name__).split())
    if not isinstance(exc, TaskError | BridgeError):
        text = f"{type(exc).__name__}: {text}"
    return text if len(text) <= 500 else text[:497] + "..."


def _run_task(fn: Callable[[Any], Any], task: Any, quiet: bool = True) -> Any:
    """What a worker runs: ``fn(task)``, quiet (its results and errors come back), errors as TaskError,
    bad input as a _BadInput result."""
    if quiet:
        logging.getLogger().setLevel(logging.ERROR)
    try:
        return fn(task)
    except BAD_INPUT as exc:
        return _BadInput(_error_text(exc))
    except Exception as exc:
        raise TaskError(_error_text(exc)) from None


def _settle(out: Outcome, failures: dict[int, TaskFailure], i: int, result: Any, label: str) -> None:
    """What task ``i`` returned (:func:`_run_task`): its result, or its failure on bad input."""
    if isinstance(result, _BadInput):
        failures[i] = TaskFailure(label, result.error, bad_input=True)
    else:
        out.results[i] = result


def run_tasks(fn: Callable[[Any], Any], tasks: Sequence[Any], *, executor: ExecutorSpec | None = None,
              workers: int | None = None, label: Callable[[Any], str] = str, progress: Any = None,
              name: str = "task") -> Outcome:
    """Run ``fn`` on every task (module docstring); ``progress.advance(1)`` as each one ends."""
    executor = executor or ExecutorSpec()
    if not tasks:
        return Outcome([])
    if executor.kind == "dask":
        return _run_dask(fn, tasks, executor, workers, label, progress, name)
    return _run_local(fn, tasks, workers, label, progress)


def _advance(progress: Any) -> None:
    if progress is not None:
        progress.advance(1)


def _run_local(fn: Callable[[Any], Any], tasks: Sequence[Any], workers: int | None, label: Callable[[Any], str],
               progress: Any) -> Outcome:
    n = len(tasks)
    out = Outcome([None] * n)
    failures: dict[int, TaskFailure] = {}
    workers = workers or min(n, os.cpu_count() or 1)
    if workers <= 1 or n == 1:  # in this process (its logging as configured)
        for i, task in enumerate(tasks):
            error = ""
            for _ in range(ATTEMPTS):
                try:
                    result = _run_task(fn, task, quiet=False)
                except TaskError as exc:
                    error = str(exc)
                    continue
                _settle(out, failures, i, result, label(task))
                break
            else:
                failures[i] = TaskFailure(label(task), error)
            _advance(progress)
        out.failures = [failures[i] for i in sorted(failures)]
        return out
    tries = [0] * n
    pool = ProcessPoolExecutor(max_workers=min(workers, n))
    running: dict[Future[Any], int] = {pool.submit(_run_task, fn, t): i for i, t in enumerate(tasks)}
    try:
        while running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            again: list[int] = []
            broken = False
            for fut in done:
                i = running.pop(fut)
                try:
                    _settle(out, failures, i, fut.result(), label(tasks[i]))
                    _advance(progress)
                    continue
                except BrokenProcessPool:
                    broken, error = True, "a worker process died"
                except Exception as exc:
                    error = _error_text(exc)
                tries[i] += 1
                if tries[i] < ATTEMPTS:
                    again.append(i)
                else:
                    failures[i] = TaskFailure(label(tasks[i]), error)
                    _advance(progress)
            if broken:  # every task the pool held is lost with it: rebuild the pool, resubmit them
                for i in list(running.values()):
                    tries[i] += 1
                    if tries[i] < ATTEMPTS:
                        again.append(i)
                    else:
                        failures[i] = TaskFailure(label(tasks[i]), "a worker process died")
                        _advance(progress)
                running.clear()
                pool.shutdown(wait=False, cancel_futures=True)
                pool = ProcessPoolExecutor(max_workers=min(workers, n))
            for i in again:
                running[pool.submit(_run_task, fn, tasks[i])] = i
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    out.failures = [failures[i] for i in sorted(failures)]
    return out


def _connect_dask(distributed: Any, spec: ExecutorSpec) -> Any:
    """A Client of the scheduler at ``spec``, or BridgeError within a bounded time: the Client's own timeout
    does not bound a server that accepts and never answers, and a server that answers in another protocol
    (HTTP) made it read a length of exabytes (MemoryError); both were a hang or a traceback."""
    import threading

    got: dict[str, Any] = {}

    def connect() -> None:
        try:
            got["client"] = distributed.Client(spec.address, timeout=CONNECT_TIMEOUT_S)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread, which names it
            got["error"] = exc

    thread = threading.Thread(target=connect, name="dask-connect", daemon=True)  # (a stuck one cannot hold exit)
    thread.start()
    thread.join(2.0 * CONNECT_TIMEOUT_S)
    if thread.is_alive():
        raise BridgeError(f"cannot reach the Dask scheduler at {spec}: no answer in {2 * CONNECT_TIMEOUT_S:g} s "
                          "(is it a Dask scheduler?)")
    exc = got.get("error")
    if isinstance(exc, (OSError, TimeoutError)):
        raise BridgeError(f"cannot reach the Dask scheduler at {spec}: {exc}") from None
    if exc is not None:
        raise BridgeError(f"cannot reach the Dask scheduler at {spec}: it does not answer as one "
                          f"({type(exc).__name__}: {str(exc)[:120]})") from None
    return got["client"]


def _run_dask(fn: Callable[[Any], Any], tasks: Sequence[Any], spec: ExecutorSpec, workers: int | None,
              label: Callable[[Any], str], progress: Any, name: str) -> Outcome:
    import distributed

    if not log.isEnabledFor(logging.INFO):
        logging.getLogger("distributed").setLevel(logging.WARNING)
    cluster = None
    try:
        if spec.address:
            client = _connect_dask(distributed, spec)
        else:
            cluster = distributed.LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                               processes=True, dashboard_address=None)
            client = distributed.Client(cluster)
    except (OSError, TimeoutError) as exc:
        where = f"the Dask scheduler at {spec}" if spec.address else "a local Dask cluster"
        raise BridgeError(f"cannot reach {where}: {exc}") from None
    n = len(tasks)
    out = Outcome([None] * n)
    failures: dict[int, TaskFailure] = {}
    run = uuid.uuid4().hex[:8]
    try:
        futures = [client.submit(_run_task, fn, t, key=f"{name}-{i}-{run}", retries=ATTEMPTS - 1, pure=False)
                   for i, t in enumerate(tasks)]
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in distributed.as_completed(futures):
            i = index[fut.key]
            if fut.status == "finished":
                _settle(out, failures, i, fut.result(), label(tasks[i]))
            else:
                try:
                    error = _error_text(fut.exception())
                except Exception as exc:  # cancelled: the scheduler lost it
                    error = _error_text(exc)
                failures[i] = TaskFailure(label(tasks[i]), error)
            fut.release()
            _advance(progress)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    out.failures = [failures[i] for i in sorted(failures)]
    return out
