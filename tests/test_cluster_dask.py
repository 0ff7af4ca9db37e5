"""simulate on a real Dask cluster: a ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1.

The cluster is three subprocesses; their readiness is read from their own log lines
(``Scheduler at: tcp://127.0.0.1:PORT``, ``Registered to: ...``) through ``select`` with a
deadline, and so is the progress of the ``simulate`` under test: no sleeps, no threads.
The scheduler takes a free port (``--port 0``) and says which; the workers and the
client find it from that line.
"""

from __future__ import annotations

import json
import math
import os
import re
import select
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")
pq = pytest.importorskip("pyarrow.parquet")

ROOT = Path(__file__).resolve().parents[1]
RUNS = 8
SIM = ["simulate", "--runs", str(RUNS), "--modes", "og", "--route", "rectangle", "--json"]
pytestmark = [pytest.mark.slow, pytest.mark.module_time(s=39)]  # the longest modules start first (tests/conftest.py)
#: the ``dask`` command of this interpreter's environment (``dask scheduler``, ``dask worker``)
DASK = [sys.executable, "-m", "dask"]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    env["FIRMWARE_BRIDGE_PROGRESS_INTERVAL_S"] = "0"  # a progress line per finished run
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    return env


class Logged:
    """A subprocess whose stderr (and stdout) are read as they come, by select, never blocking."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(), cwd=cwd,
                                     start_new_session=True)
        self.out = {self.proc.stdout.fileno(): bytearray(), self.proc.stderr.fileno(): bytearray()}
        self.eof: set[int] = set()

    def read(self, fd: int) -> None:
        chunk = os.read(fd, 65536)
        if chunk:
            self.out[fd] += chunk
        else:
            self.eof.add(fd)

    @property
    def stdout(self) -> str:
        return self.out[self.proc.stdout.fileno()].decode(errors="replace")

    @property
    def stderr(self) -> str:
        return self.out[self.proc.stderr.fileno()].decode(errors="replace")

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)


def pump(procs: list[Logged], until, timeout_s: float) -> None:
    """Read every process's output until ``until()`` holds; AssertionError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not until():
        left = deadline - time.monotonic()
        assert left > 0, "timed out; logs:\n" + "\n".join(p.stderr[-2000:] for p in procs)
        fds = {fd: p for p in procs for fd in p.out if fd not in p.eof}
        ready, _, _ = select.select(list(fds), [], [], min(left, 1.0))
        for fd in ready:
            fds[fd].read(fd)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """(scheduler port, [scheduler, worker 1, worker 2])."""
    cwd = tmp_path_factory.mktemp("dask")
    procs: list[Logged] = []
    try:
        sched = Logged([*DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                        "--dashboard-address", "127.0.0.1:0"], cwd)
        procs.append(sched)
        pump(procs, lambda: re.search(r"Scheduler at:\s+tcp://127\.0\.0\.1:(\d+)", sched.stderr), 60)
        port = int(re.search(r"Scheduler at:\s+tcp://127\.0\.0\.1:(\d+)", sched.stderr).group(1))
        for _ in range(2):
            procs.append(Logged([*DASK, "worker", f"tcp://127.0.0.1:{port}", "--nworkers", "1", "--nthreads", "1",
                                 "--host", "127.0.0.1", "--no-dashboard", "--death-timeout", "60"], cwd))
        pump(procs, lambda: all("Registered to" in w.stderr for w in procs[1:]), 120)
        yield port, procs
    finally:
        for p in procs:
            p.kill()


@pytest.fixture(scope="module")
def local_summary(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("local")
    proc = subprocess.run([sys.executable, "-m", "firmware_bridge", "-q", *SIM, "--executor", "local",
                           "--workers", "2", "--no-progress"], capture_output=True, text=True, env=_env(), cwd=cwd,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def _simulate_on(port: int, cwd: Path, procs: list[Logged], *, kill_after: int | None = None) -> tuple[Logged, bool]:
    sim = Logged([sys.executable, "-m", "firmware_bridge", "-q", *SIM, "--executor", f"dask://127.0.0.1:{port}",
                  "--summary", str(cwd / "s.parquet")], cwd)
    everyone = [*procs, sim]
    killed = False
    try:
        if kill_after is not None:  # a worker dies while runs are in flight: SIGKILL, nanny and worker at once
            pump(everyone, lambda: f"runs: {kill_after}/{RUNS}" in sim.stderr or sim.proc.poll() is not None, 240)
            if sim.proc.poll() is None:
                procs[2].kill()
                killed = True
        pump(everyone, lambda: len(sim.eof) == 2, 300)  # both of its pipes read to their end
        sim.proc.wait(timeout=30)
    finally:
        sim.kill()
    return sim, killed


def _check_rows(path: Path, summary: dict) -> None:
    rows = pq.read_table(path).to_pylist()
    assert sorted(r["seed"] for r in rows) == list(range(1, RUNS + 1))
    assert {r["mode"] for r in rows} == {"og"}
    # the rows are the runs the summary was computed from
    assert statistics.median(r["final_error_m"] for r in rows) == summary["modes"]["og"]["final_error_m"]["median"]
    assert math.isclose(statistics.fmean(r["nees"] for r in rows), summary["modes"]["og"]["nees"]["mean"],
                        rel_tol=1e-12)


def test_a_real_dask_cluster_gives_the_local_summary_bit_for_bit(cluster, local_summary, tmp_path):
    port, procs = cluster
    sim, _ = _simulate_on(port, tmp_path, procs)
    assert sim.proc.returncode == 0, sim.stderr
    assert json.loads(sim.stdout) == local_summary  # floats compared exactly
    assert f"runs: {RUNS}/{RUNS} (100%)" in sim.stderr  # the progress reporter's final line
    _check_rows(tmp_path / "s.parquet", local_summary)


def test_a_corrupt_capture_on_the_cluster_is_bad_input_and_not_run_again(cluster, tmp_path):
    """The worker returns the capture's error rather than raising it (Dask would run a raising task again,
    ``retries=1``): each capture is one line naming it as bad input; nothing replayed, exit 2."""
    port, procs = cluster
    (tmp_path / "a.pcapng").write_bytes(b"\x0a\x0d\x0d\x0a" + b"\xff" * 60)  # an SHB's type, then garbage
    (tmp_path / "b.pcapng").write_bytes(b"PK\x03\x04" + b"\x00" * 60)  # not a pcapng at all
    rep = Logged([sys.executable, "-m", "firmware_bridge", "replay", "a.pcapng", "b.pcapng", "--no-progress",
                  "--executor", f"dask://127.0.0.1:{port}"], tmp_path)
    try:
        pump([*procs, rep], lambda: len(rep.eof) == 2, 120)
        rep.proc.wait(timeout=30)
    finally:
        rep.kill()
    assert rep.proc.returncode == 2, rep.stderr
    lines = [ln for ln in rep.stderr.splitlines() if ln.startswith("firmware-bridge: replay: ")]
    assert len(lines) == 2, rep.stderr
    assert "a.pcapng: bad input, not retried: " in lines[0] and "offset 8" in lines[0]
    assert "b.pcapng: bad input, not retried: " in lines[1] and "not a pcapng file" in lines[1]


def test_a_worker_killed_mid_run_loses_no_run(cluster, local_summary, tmp_path):
    port, procs = cluster
    sim, killed = _simulate_on(port, tmp_path, procs, kill_after=2)
    assert killed, "the runs ended before the worker could be killed"
    assert procs[2].proc.returncode == -signal.SIGKILL
    assert sim.proc.returncode == 0, sim.stderr
    assert "Removing worker" in procs[0].stderr or "Remove worker" in procs[0].stderr  # the scheduler saw it die
    assert json.loads(sim.stdout) == local_summary
    _check_rows(tmp_path / "s.parquet", local_summary)
