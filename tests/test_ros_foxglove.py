"""The live view: the Foxglove WebSocket protocol spoken by a plain client, and a client that never reads.

The reading client is the ``websockets`` package with the protocol written out
in ``tests/foxglove_protocol.py`` (advertise, subscribe, binary message frames
with opcode 0x01); payloads are decoded by rosbags from the schema text the
server advertised. The stalled client is a raw socket with a 4 KiB receive
buffer that subscribes to everything and never reads.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import select
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("mcap_ros2")
websockets = pytest.importorskip("websockets")
typesys = pytest.importorskip("rosbags.typesys")

from foxglove_protocol import SUBPROTOCOLS, StalledClient, parse_message_data, subscribe  # noqa: E402

from firmware_bridge.ros.convert import TopicPlan  # noqa: E402
from firmware_bridge.ros.schemas import full_text  # noqa: E402
from firmware_bridge.ros.sinks import FoxgloveSink  # noqa: E402

pytestmark = pytest.mark.module_time(s=21)  # the longest modules start first (tests/conftest.py)

ROOT = Path(__file__).resolve().parents[1]


def _record(i: int) -> dict:
    t = 10.0 + 0.1 * i
    return {"t": t, "tick": i, "mode": "ogc", "x_m": 0.01 * i, "y_m": -0.002 * i, "theta_rad": math.sin(i / 50),
            "cov": [[1e-4, 1e-6, 2e-6], [1e-6, 2e-4, 3e-6], [2e-6, 3e-6, 1e-5]], "valid": True,
            "calib": {"eps_r": 1e-3, "eps_l": -1e-3, "b_m": 2e-3, "eps_g": 0.0, "bias_g_rad_s": 1e-5},
            "calib_sigma": {"eps_r": 1e-3, "eps_l": 1e-3, "b_m": 1e-3, "eps_g": 1e-3, "bias_g_rad_s": 1e-4},
            "updates": {"A": "applied", "B": "applied"}, "nis": {"A": 0.5, "B": 0.2}, "compass_state": "ok",
            "link": "connected", "health": {"robot": "ok", "gyro": "ok", "compass": "ok"}}


def _decoder(channel: dict):
    """A deserializer built from the advertised schema text alone."""
    store = typesys.get_typestore(typesys.Stores.EMPTY)
    store.register(typesys.get_types_from_msg(channel["schema"], channel["schemaName"]))
    return lambda payload: store.deserialize_cdr(payload, channel["schemaName"])


async def _advertised(ws) -> dict[str, dict]:
    while True:
        msg = json.loads(await ws.recv())
        if msg["op"] == "advertise":
            return {c["topic"]: c for c in msg["channels"]}


@pytest.fixture
def sink():
    s = FoxgloveSink("127.0.0.1:0", TopicPlan.for_modes(["ogc"], "ogc"), gyro_rate_var_rad2_s2=7.6e-5,
                     compass_var_rad2=3.7e-3)
    s.start_session(clock_offset_ns=0, clock={"source": "test"})
    try:
        yield s
    finally:
        s.close()


def test_advertise_subscribe_and_binary_message_frames(sink):
    host, port = sink.address

    async def client() -> None:
        async with websockets.connect(f"ws://{host}:{port}", subprotocols=SUBPROTOCOLS, max_size=None) as ws:
            assert ws.subprotocol in SUBPROTOCOLS
            channels = await _advertised(ws)
            assert set(channels) == set(sink.plan.topics())
            odom = channels["/odom"]
            assert (odom["encoding"], odom["schemaEncoding"], odom["schemaName"]) == \
                ("cdr", "ros2msg", "nav_msgs/msg/Odometry")
            assert odom["schema"] == full_text("nav_msgs/msg/Odometry")
            await ws.send(subscribe({7: odom["id"]}))
            decode = _decoder(odom)
            sent: dict[int, dict] = {}
            loop = asyncio.get_running_loop()
            deadline = loop.time() + 10.0
            i = 0
            frame = None
            while frame is None and loop.time() < deadline:  # until the server has the subscription
                rec = _record(i)
                sent[round(rec["t"] * 1e9)] = rec
                await loop.run_in_executor(None, sink.write, rec)
                i += 1
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.05)
                except TimeoutError:
                    pass
            assert isinstance(frame, bytes), "no message frame arrived"
            for _ in range(5):  # and the next ones, one per record
                rec = _record(i)
                sent[round(rec["t"] * 1e9)] = rec
                await loop.run_in_executor(None, sink.write, rec)
                i += 1
            for _ in range(6):
                sub_id, log_ns, payload = parse_message_data(frame)
                assert sub_id == 7
                rec = sent[log_ns]
                m = decode(payload)
                assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == log_ns
                assert (m.pose.pose.position.x, m.pose.pose.position.y) == (rec["x_m"], rec["y_m"])
                if _ < 5:
                    frame = await asyncio.wait_for(ws.recv(), 5.0)

    asyncio.run(client())


def test_a_client_that_never_reads_makes_no_write_wait_and_starves_no_one(sink):
    host, port = sink.address
    stalled = StalledClient(host, port)
    try:
        assert "101" in stalled.status_line
        stalled.subscribe_all(stalled.read_advertise())

        async def run() -> tuple[list[float], int, int]:
            async with websockets.connect(f"ws://{host}:{port}", subprotocols=SUBPROTOCOLS, max_size=None) as ws:
                channels = await _advertised(ws)
                await ws.send(subscribe({1: channels["/odom"]["id"]}))
                loop = asyncio.get_running_loop()
                n = 12_000  # about 11 MB for the stalled client: several times what the sockets can buffer

                def push() -> list[float]:
                    took = []
                    for i in range(n):
                        t0 = time.perf_counter()
                        sink.write(_record(i))
                        took.append(time.perf_counter() - t0)
                    return took

                pushing = loop.run_in_executor(None, push)
                newest = 0
                received = 0
                while not pushing.done() or newest < round(_record(n - 1)["t"] * 1e9):
                    try:
                        frame = await asyncio.wait_for(ws.recv(), 10.0)
                    except TimeoutError:
                        break
                    _, log_ns, _ = parse_message_data(frame)
                    newest = max(newest, log_ns)
                    received += 1
                return await pushing, newest, received

        took, newest, received = asyncio.run(run())
    finally:
        stalled.close()
    assert sink.messages > 30_000  # every topic encoded for the stalled subscriber
    assert statistics.median(took) < 2e-3 and max(took) < 0.25  # no write waited for the stalled socket
    assert newest == round(_record(11_999)["t"] * 1e9)  # the reading client got the very last message
    assert received > 1000


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _connect_when_listening(port: int, deadline_s: float) -> StalledClient:
    while True:
        try:
            return StalledClient("127.0.0.1", port, timeout_s=5.0)
        except (ConnectionRefusedError, ConnectionResetError):
            if time.monotonic() > deadline_s:
                raise
            select.select([], [], [], 0.05)  # the daemon is still starting: poll the port, bounded


def _daemon(tmp_path: Path, name: str, rate_hz: float, extra: list[str]) -> subprocess.Popen:
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text(f"[scheduler]\nrate_hz = {rate_hz}\n[gyro]\nnull_calibration_s = 0.3\n"
                   "[sinks]\nstatus_period_s = 1.0\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.Popen([sys.executable, "-m", "firmware_bridge", "-q", "run", "--config", str(cfg),
                             "--duration", "14", "--status-json", *extra],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, env=env, cwd=tmp_path)


def _last_status(stderr: str) -> dict:
    return [json.loads(line)["status"] for line in stderr.splitlines() if line.startswith('{"status"')][-1]


@pytest.mark.slow
def test_run_serves_odom_at_the_tick_rate_and_a_stalled_client_never_holds_a_tick(tmp_path):
    """The daemon at the loop benchmark's rate (50 Hz) with a reading and a stalled client.

    Beside it, at the same time, the same daemon without the Foxglove output (its ticks are the
    baseline's count). Every tick reaches the reading client, nothing is dropped, and no tick waits
    for the stalled socket (that would hold it for seconds). The lateness percentiles are timing,
    which a test on a shared machine cannot judge (two daemons side by side differed 4x in p99 under
    load): the loop benchmark measures them against its baseline.
    """
    rate_hz = 50.0
    port = _free_port()
    proc = _daemon(tmp_path, "fox", rate_hz, ["--foxglove", f"127.0.0.1:{port}"])
    base = _daemon(tmp_path, "base", rate_hz, [])
    stalled = None
    try:
        stalled = _connect_when_listening(port, time.monotonic() + 60)
        stalled.subscribe_all(stalled.read_advertise())

        async def read_odom() -> list[int]:
            async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS) as ws:
                channels = await _advertised(ws)
                decode = _decoder(channels["/odom"])
                await ws.send(subscribe({3: channels["/odom"]["id"]}))
                stamps: list[int] = []
                while len(stamps) < 250:  # 5 s of ticks
                    _, log_ns, payload = parse_message_data(await asyncio.wait_for(ws.recv(), 20.0))
                    m = decode(payload)
                    assert m.header.frame_id == "odom" and m.child_frame_id == "base_link"
                    stamps.append(log_ns)
                return stamps

        stamps = asyncio.run(read_odom())
        rest = proc.communicate(timeout=60)[1].decode()
        base_rest = base.communicate(timeout=60)[1].decode()
    finally:
        if stalled is not None:
            stalled.close()
        for p in (proc, base):
            if p.poll() is None:
                p.kill()
                p.communicate()
    assert proc.returncode == 0, rest[-2000:]
    assert base.returncode == 0, base_rest[-2000:]
    gaps_s = [(b - a) / 1e9 for a, b in zip(stamps, stamps[1:])]
    assert all(g > 0 for g in gaps_s)
    assert statistics.median(gaps_s) == pytest.approx(1.0 / rate_hz, rel=0.05)
    span_ticks = (stamps[-1] - stamps[0]) / 1e9 * rate_hz
    assert len(stamps) - 1 == pytest.approx(span_ticks, abs=3)  # one /odom per tick, none lost
    status, baseline = _last_status(rest), _last_status(base_rest)
    assert status["sinks"]["foxglove"]["dropped"] == 0
    assert status["timing"]["ticks"] > 300 and baseline["timing"]["ticks"] > 300
    timing = (status["timing"], baseline["timing"])
    # a write that waited for the stalled socket would hold ticks for seconds: never
    assert status["timing"]["lateness_max_ms"] < 100.0, timing
