"""What the tenth stop's stranger test found, each as the mistake a user makes and the one line it gets:

an output that is the command's own input, two outputs that are one file, a device node given as an
output (written in place, never replaced by a file), a replay writing a file a running daemon holds,
configs that `config check` passed and `run` then refused with a traceback, empty or missing captures
given to `capture inspect` / `export`, and `emulate`'s world starting at the clock's zero (the first
TCP client's first packet integrated the machine's uptime); then the smaller ones: a mode named twice,
`--runs` beside `--errors table1-corners`, a UDP sink to port 0, an address this machine does not have,
an unknown option pointed at its subcommand's help, a text file named `.pcapng`, the emulated device
of the wrong bus kind."""

from __future__ import annotations

import os
import stat
import threading

import pytest

from firmware_bridge.cli import main
from firmware_bridge.errors import OutputInUse
from firmware_bridge.runtime.outputs import AtomicFile, OutputLock, atomic_write, clash_problem
from firmware_bridge.runtime.simulate import RunSpec, simulate_run


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    path = tmp_path_factory.mktemp("cap") / "sim.pcapng"
    simulate_run(RunSpec(route="rectangle", modes=("og",), capture_path=str(path)))
    return path


def _run(argv, capsys):
    code = main(argv)
    return code, capsys.readouterr().err.strip().splitlines()


# -- clash_problem, the rule ------------------------------------------------------------------------------

def test_an_output_that_is_an_input_is_named_with_both_spellings(tmp_path):
    src = tmp_path / "a.pcapng"
    src.write_bytes(b"x")
    other = tmp_path / "sub" / ".." / "a.pcapng"
    (tmp_path / "sub").mkdir()
    why = clash_problem([("--out", str(other))], [("", str(src))])
    assert why is not None and "is the input" in why and str(other) in why


def test_a_hard_link_is_one_file_and_a_device_node_never_clashes(tmp_path):
    a = tmp_path / "a.csv"
    a.write_text("1\n")
    os.link(a, tmp_path / "b.csv")
    assert "same file" in clash_problem([("--csv", str(a)), ("--mcap", str(tmp_path / "b.csv"))])
    assert clash_problem([("--out", os.devnull), ("--mcap", os.devnull)]) is None
    assert clash_problem([("--out", "-"), ("--capture", "-"), ("--mcap", "")]) is None
    assert clash_problem([("--out", str(tmp_path / "new1")), ("--capture", str(tmp_path / "new2"))]) is None
    # two spellings of a file that does not exist yet are one file too
    assert clash_problem([("--out", str(tmp_path / "n.x")), ("--capture", str(tmp_path / "." / "n.x"))])


# -- the commands ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv", [
    ["replay", "{cap}", "--out", "{cap}"],
    ["capture", "export", "{cap}", "--csv", "{cap}"],
    ["capture", "export", "{cap}", "--mcap", "{cap}"],
])
def test_writing_over_the_input_is_refused_and_the_capture_kept(capture, argv, capsys):
    before = capture.read_bytes()
    with pytest.raises(SystemExit) as exc:
        main([a.format(cap=capture) for a in argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is the input" in err[0]
    assert capture.read_bytes() == before


@pytest.mark.parametrize("argv", [
    ["run", "--duration", "1", "--out", "{d}/x", "--capture", "{d}/x"],
    ["simulate", "--runs", "1", "--capture", "{d}/x", "--mcap", "{d}/x"],
    ["capture", "export", "{cap}", "--csv", "{d}/x", "--mcap", "{d}/x"],
])
def test_two_outputs_in_one_file_are_refused_before_anything_runs(capture, tmp_path, argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main([a.format(cap=capture, d=tmp_path) for a in argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "same file" in err[0]
    assert not (tmp_path / "x").exists()


def test_config_keys_naming_one_file_fail_config_check(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[sinks]\njsonl = "{tmp_path}/o"\ncsv = "{tmp_path}/o"\n')
    code, err = _run(["config", "check", str(cfg)], capsys)
    assert code == 2 and len(err) == 1 and "sinks.csv and sinks.jsonl are the same file" in err[0]


def test_a_device_node_is_written_in_place_not_replaced(tmp_path):
    # a FIFO is a node anyone may make; /dev/null and /dev/full behave the same way (not replaced)
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(open(fifo, "rb").read()), daemon=True)
    reader.start()
    with atomic_write(fifo) as fh:
        fh.write("estimate\n")
    reader.join(timeout=10)
    assert got == [b"estimate\n"]
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)  # still the FIFO
    assert [p.name for p in tmp_path.iterdir()] == ["pipe"]  # no temporary file, no lock file left


def test_a_device_that_refuses_the_write_is_an_error_and_stays_a_device():
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full here")
    target = AtomicFile("/dev/full")
    fh = target.open()
    with pytest.raises(OSError):
        fh.write("x" * 100_000)
        fh.flush()
    target.discard()
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)


def test_an_atomic_file_waits_for_no_daemon_it_refuses(tmp_path):
    out = tmp_path / "run.jsonl"
    out.write_text('{"from": "the daemon"}\n')
    with OutputLock(out):  # what a running `run --out run.jsonl` holds
        with pytest.raises(OutputInUse):
            with atomic_write(out) as fh:
                fh.write("a replay's estimates\n")
    assert out.read_text() == '{"from": "the daemon"}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.jsonl"]  # the temp file went too
    with atomic_write(out) as fh:  # released: the next writer is not locked out by the failed one
        fh.write("after\n")
    assert out.read_text() == "after\n"


# -- configs that check passed and run refused --------------------------------------------------------------

@pytest.mark.parametrize("text, key", [
    ("[gyro]\nadc_full_scale_v = 5.5\n", "gyro.adc_full_scale_v"),
    ('[capture]\nfile = "r.pcapng"\nmax_bytes = 10\n', "capture.max_bytes"),
    ('[sinks]\njsonl = "no-such-folder/x.jsonl"\n', "sinks.jsonl"),
    ('[sinks]\nmcap = "no-such-folder/x.mcap"\n', "sinks.mcap"),
    ('[filter]\nmode = "ogcd"\nnoise = { compass_residual_std_deg = 0 }\n', "filter.noise.compass_residual_std_deg"),
])
def test_config_check_refuses_what_run_would(tmp_path, text, key, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    code, err = _run(["config", "check", str(cfg)], capsys)
    assert code == 2 and len(err) == 1 and key in err[0], err


def test_config_check_reads_the_calibration_file(tmp_path, capsys):
    (tmp_path / "cal.json").write_text("{")
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[calibration]\nfile = "{tmp_path}/cal.json"\n')
    code, err = _run(["config", "check", str(cfg)], capsys)
    assert code == 2 and len(err) == 1 and "not valid JSON" in err[0]


def test_every_pga_full_scale_of_the_datasheet_is_accepted(tmp_path, capsys):
    for volts in (6.144, 4.096, 2.048, 1.024, 0.512, 0.256):  # ADS1115 datasheet, Table 3 (adc-and-gyro.md)
        cfg = tmp_path / "c.toml"
        cfg.write_text(f"[gyro]\nadc_full_scale_v = {volts}\n")
        code, err = _run(["config", "check", str(cfg)], capsys)
        assert code == 0, err


# -- captures that hold nothing, or are not there ------------------------------------------------------------

@pytest.mark.parametrize("content", [b"", b"\x0a\x0d\x0d\x0a"])
@pytest.mark.parametrize("argv", [["capture", "inspect", "{f}"], ["capture", "export", "{f}", "--csv", "{d}/o.csv"]])
def test_an_empty_or_truncated_capture_is_bad_input_and_leaves_no_output(tmp_path, content, argv, capsys):
    f = tmp_path / "e.pcapng"
    f.write_bytes(content)
    code, err = _run([a.format(f=f, d=tmp_path) for a in argv], capsys)
    assert code == 2 and len(err) == 1 and err[0].startswith("firmware-bridge: bad input file:"), err
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("argv", [["capture", "inspect", "{p}"], ["capture", "export", "{p}", "--csv", "{d}/o.csv"]])
@pytest.mark.parametrize("what", ["missing", "folder"])
def test_a_missing_capture_or_a_folder_is_a_usage_error(tmp_path, argv, what, capsys):
    p = tmp_path / "nosuch.pcapng"
    if what == "folder":
        p.mkdir()
    with pytest.raises(SystemExit) as exc:
        main([a.format(p=p, d=tmp_path) for a in argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("no such capture" in err[0] or "is a folder" in err[0])


# -- emulate: the world starts when the server does -------------------------------------------------------------

def test_emulate_starts_its_world_on_the_sessions_clock(monkeypatch):
    import emulators.world as world_module
    from emulators.backend import emulate

    made: list = []
    real_world = world_module.World

    class Recording(real_world):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(world_module, "World", Recording)
    stop = threading.Event()
    ready = threading.Event()
    where: list = []

    def on_ready(address):
        where.append(address)
        ready.set()
        stop.set()  # serve no client: the world's start is what is checked

    thread = threading.Thread(target=emulate, args=("pioneer",),
                              kwargs=dict(tcp=("127.0.0.1", 0), pty=None, stop_event=stop, on_ready=on_ready))
    thread.start()
    assert ready.wait(30)
    thread.join(30)
    assert not thread.is_alive()
    assert where and where[0][0] == "127.0.0.1"
    (world,) = made
    import time

    # on the monotonic clock, not at its zero: the machine's uptime is not integrated at the first packet
    assert abs(world.t_s - time.monotonic()) < 60.0
    assert world.clock is not None


# -- the smaller ones ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv, words", [
    (["simulate", "--modes", "og,og"], "mode og named twice"),
    (["simulate", "--modes", "og,,ogc"], "comma-separated subset"),
    (["simulate", "--errors", "table1-corners", "--runs", "5"], "leave --runs out"),
    (["run", "--bogus"], "(see firmware-bridge run --help)"),
    (["capture", "export", "x.pcapng", "--bogus"], "(see firmware-bridge capture export --help)"),
    (["config", "example", "extra"], "(see firmware-bridge config example --help)"),
])
def test_usage_mistakes_get_one_line_naming_them(argv, words, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err


@pytest.mark.parametrize("text, words", [
    ('[sinks]\nudp = "127.0.0.1:0"\n', "port 0 is no destination"),
    ('[accel]\nenabled = true\ntransport = "emu:can"\n', "is a CAN bus, not an I2C bus (use emu:i2c here)"),
    ('[robot]\ntransport = "i2c:1"\n', "is an I2C bus, not a byte stream"),
    ('[scheduler]\nrate_hz = "fast"\n', "must be a number"),
    ('[capture]\nmax_bytes = "big"\n', "must be an integer"),
])
def test_config_mistakes_read_as_english(tmp_path, text, words, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    code, err = _run(["config", "check", str(cfg)], capsys)
    assert code == 2 and len(err) == 1 and words in err[0], err


def test_listening_on_an_address_this_machine_lacks_is_the_users_mistake(capsys):
    # 192.0.2.1 is TEST-NET-1 (RFC 5737): documentation only, never a machine's own address
    code, err = _run(["emulate", "pioneer", "--tcp", "192.0.2.1:0"], capsys)
    assert code == 2 and len(err) == 1 and "no such address on this machine" in err[0], err


def test_a_text_file_named_pcapng_is_not_taken_for_a_sensor_log(tmp_path, capsys):
    f = tmp_path / "t.pcapng"
    f.write_text("t_s,left_m,right_m\n0.0,0,0\n")  # even one that starts like a sensor log's header
    code, err = _run(["replay", str(f)], capsys)
    assert code == 2 and len(err) == 1 and "not a pcapng file" in err[0], err


def test_tune_says_it_takes_no_sensor_log(tmp_path, capsys):
    f = tmp_path / "log.csv"
    f.write_text("t_s\n")
    with pytest.raises(SystemExit) as exc:
        main(["tune", str(f), "--vary", "gyro_arw_rad_per_rtsec=1e-4:1e-3"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "tune takes captures (.pcapng) only" in err and "replay several" not in err


def test_the_emulated_can_node_stops_when_its_bus_is_shut_under_it():
    # a daemon whose real CAN bus failed to open tore the rig down while the node's timer still fired:
    # a traceback in the log before the one-line error; the node now stops sending
    import uuid

    from emulators.can_adc_node import CanAdcNode
    from firmware_bridge.runtime.clock import SimClock

    clock = SimClock()
    node = CanAdcNode(clock, lambda: 2.5, channel=f"t-{uuid.uuid4().hex[:8]}", rate_hz=100.0)
    clock.advance(0.05)
    sent = node.frames_sent
    assert sent >= 4
    node.bus.shutdown()
    clock.advance(0.05)  # raised CanOperationError out of the clock's callback before
    assert node.frames_sent == sent
    node.close()


def test_tune_json_is_a_document_even_when_no_capture_could_be_tuned_on(tmp_path, capsys):
    import json

    empty = tmp_path / "empty.pcapng"
    empty.write_bytes(b"")
    code = main(["-q", "tune", str(empty), "--vary", "gyro_arw_rad_per_rtsec=1e-4:1e-3:3", "--json",
                 "--no-progress"])
    out = capsys.readouterr().out
    assert code == 2  # every capture was bad input
    doc = json.loads(out)
    assert doc["captures"] == [] and doc["settings"] == 3
    assert [f["capture"] for f in doc["failed"]] == [str(empty)]


def test_a_file_system_without_locks_still_gets_its_file_written(tmp_path, monkeypatch, caplog):
    # some NFS mounts (a cluster's shared storage, where fleet replay writes) refuse flock with ENOLCK:
    # that is no holder, so the file is written unlocked with a warning, and no lock file is left
    import errno

    import firmware_bridge.runtime.outputs as outputs

    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(outputs.fcntl, "flock", no_locks)
    out = tmp_path / "est.jsonl"
    with caplog.at_level("WARNING", logger="firmware_bridge.runtime.outputs"):
        with atomic_write(out) as fh:
            fh.write("x\n")
    assert out.read_text() == "x\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["est.jsonl"]
    assert any("cannot lock" in r.getMessage() for r in caplog.records)


def test_sigterm_during_a_replay_leaves_the_old_outputs_and_no_temporary_or_lock_file(tmp_path):
    # SIGTERM (a service manager, `timeout`) killed the process where it stood: a 15 MB temporary file and
    # the lock file stayed, and `--mcap` (written in place) was a truncated MCAP; now it unwinds as Ctrl-C
    import signal
    import subprocess
    import sys
    import time

    cap = tmp_path / "big.pcapng"
    simulate_run(RunSpec(route="rectangle", laps=3, modes=("og",), capture_path=str(cap)))
    out, mcap = tmp_path / "est.jsonl", tmp_path / "est.mcap"
    out.write_text("the previous replay\n")
    mcap.write_bytes(b"the previous mcap")
    env = {k: v for k, v in os.environ.items() if not k.startswith("FIRMWARE_BRIDGE")}
    proc = subprocess.Popen([sys.executable, "-m", "firmware_bridge", "-q", "replay", str(cap), "--out", str(out),
                             "--mcap", str(mcap), "--no-progress"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        # the replay has begun once its temporary files exist (both are made before the work)
        while len(list(tmp_path.glob(".est.*.tmp"))) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert proc.poll() is None, "the replay ended before it could be signalled"
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read()
    left = sorted(p.name for p in tmp_path.iterdir())
    assert code == 143, (code, err, left)
    assert "Traceback" not in err
    assert out.read_text() == "the previous replay\n" and mcap.read_bytes() == b"the previous mcap", (err, left)
    assert left == ["big.pcapng", "est.jsonl", "est.mcap"], (err, left)


class _QuietRobot:
    """What the pass-through asks of the robot driver, for a test of its own counters (no robot behind)."""
    keepalive = True
    robot_info = None
    state = "syncing"
    encoder_mode = 0
    gyro = False
    params = None

    def add_frame_listener(self, fn):
        pass

    def remove_frame_listener(self, fn):
        pass

    def forward(self, data):
        return True


def test_the_pass_throughs_decoder_counts_add_up_over_applications():
    # the status showed only the last application's junk and bad checksums (each one overwrote them)
    import socket
    import time

    from firmware_bridge.runtime.passthrough import PassThrough

    pt = PassThrough(_QuietRobot(), listen=("127.0.0.1", 0))
    host, port = pt.start().removeprefix("tcp://").rsplit(":", 1)
    junk = bytes(range(1, 40))  # no 0xFA 0xFB header in it: all of it is junk to a P2OS decoder
    try:
        for n in (1, 2):
            with socket.create_connection((host, int(port)), timeout=5) as app:
                app.sendall(junk)
                deadline = time.monotonic() + 10
                while pt.stats["app_decoder_junk_bytes"] < n * len(junk) and time.monotonic() < deadline:
                    time.sleep(0.005)  # bounded polling on the counter, with a deadline
            deadline = time.monotonic() + 10
            while pt._link is not None and time.monotonic() < deadline:  # the application has left
                time.sleep(0.005)
            assert pt._link is None
            assert pt.stats["app_decoder_junk_bytes"] == n * len(junk)
    finally:
        pt.stop()
    assert pt.stats["applications"] == 2


@pytest.mark.parametrize("answer", [b"", b"HTTP/1.0 400 Bad Request\r\n\r\n" + b"\xff" * 64])
def test_an_executor_address_that_is_no_dask_scheduler_is_one_error_in_bounded_time(answer):
    # a server that accepts and never answers hung simulate for good; one that answers HTTP made the
    # client read a length of exabytes (MemoryError, a traceback). The client runs in a child process:
    # the stuck connection's IO loop thread is the one thing it cannot take back.
    import socket
    import subprocess
    import sys

    pytest.importorskip("distributed")
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(0.1)
    port = server.getsockname()[1]
    stop = threading.Event()
    conns: list = []

    def serve():
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            conns.append(conn)
            if answer:
                conn.sendall(answer)

    thread = threading.Thread(target=serve)
    thread.start()
    child = ("import distributed, firmware_bridge.cluster.executor as e\n"
             "from firmware_bridge.errors import BridgeError\n"
             "e.CONNECT_TIMEOUT_S = 0.5\n"
             "try:\n"
             f"    e._connect_dask(distributed, e.executor_spec('dask://127.0.0.1:{port}'))\n"
             "except BridgeError as exc:\n"
             "    print(exc)\n")
    try:
        proc = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=60)
    finally:
        stop.set()
        thread.join(10)
        server.close()
        for conn in conns:
            conn.close()
    assert proc.stdout.startswith(f"cannot reach the Dask scheduler at dask://127.0.0.1:{port}"), proc
    assert "Traceback" not in proc.stderr
