"""Every everyday mistake of the issue "A newcomer's first hour", as the user meets it: the real
program in a subprocess, from a scratch folder. Each gives its exit code (2 bad usage or input,
1 runtime failure), exactly one line on stderr naming the problem, no traceback, and leaves no
file behind (the folder is the same before and after)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytestmark = pytest.mark.module_time(s=35)  # the longest modules start first (tests/conftest.py)

ROBOT_URL_TOML = '[robot]\ntransport = "{url}"\n'


@dataclass(frozen=True)
class Case:
    args: tuple[str, ...]
    code: int
    says: str  # a piece of the one stderr line (case-sensitive)
    files: dict[str, str] = field(default_factory=dict)  # made before the run (name -> text)
    env: dict[str, str] = field(default_factory=dict)


CASES = {
    # simulate
    "simulate --laps 0": Case(("simulate", "--laps", "0"), 2, "--laps: must be an integer >= 1"),
    "simulate random with laps": Case(("simulate", "--route", "random", "--laps", "2"), 2, "route random has no laps"),
    "simulate --runs 0": Case(("simulate", "--runs", "0"), 2, "--runs"),
    "simulate --compass-noise-deg -1": Case(("simulate", "--compass-noise-deg", "-1"), 2, "--compass-noise-deg"),
    "simulate --workers 0": Case(("simulate", "--workers", "0"), 2, "--workers"),
    "simulate --out existing file": Case(("simulate", "--out", "taken.json"), 2, "taken.json exists and is not a folder",
                                         files={"taken.json": "{}"}),
    "simulate --out in a missing folder": Case(("simulate", "--out", "missing/runs"), 2, "folder 'missing' does not exist"),
    "simulate --plot in a missing folder": Case(("simulate", "--plot", "missing/x.png"), 2,
                                                "folder 'missing' does not exist"),
    "simulate --plot without matplotlib": Case(("simulate", "--plot", "x.png"), 2, "firmware-bridge[plot]",
                                               env={"HIDE_MATPLOTLIB": "1"}),
    # the format is the suffix's: a name matplotlib cannot write failed after every run, with a traceback
    "simulate --plot of a format matplotlib has not": Case(("simulate", "--plot", "x.txt"), 2,
                                                           "matplotlib cannot write '.txt' files"),
    "simulate --plot without a suffix": Case(("simulate", "--plot", "trajectories"), 2,
                                             "matplotlib takes the format from the suffix"),
    # the filter's figures as the run takes them: the config's own with what --floor tells (the held slip
    # model's rate from the slippery floor, the config's spread of 0) are refused before any run
    "simulate --floor slippery with a held model of no spread": Case(
        ("simulate", "--config", "c.toml", "--modes", "ogca", "--floor", "slippery", "--no-progress"), 2,
        "(with what --floor slippery tells the filter): accel_slip_loss_std must be > 0",
        files={"c.toml": "[filter.noise]\naccel_slip_loss_std = 0.0\n"}),
    # run
    "run --duration -5": Case(("run", "--duration", "-5"), 2, "--duration: must be a finite number > 0"),
    "run --duration 0": Case(("run", "--duration", "0"), 2, "--duration: must be a finite number > 0"),
    "run --duration nan": Case(("run", "--duration", "nan"), 2, "--duration"),
    "run --out in a missing folder": Case(("run", "--out", "missing/dir/x.jsonl", "--duration", "1"), 2,
                                          "folder 'missing/dir' does not exist"),
    "run --capture in a missing folder": Case(("run", "--capture", "missing/x.pcapng", "--duration", "1"), 2,
                                              "folder 'missing' does not exist"),
    "run --out a folder": Case(("run", "--out", ".", "--duration", "1"), 2, "is a folder"),
    "run with a config's output in a missing folder": Case(
        ("run", "--config", "c.toml", "--duration", "1"), 2, "[sinks.csv] folder 'nowhere' does not exist",
        files={"c.toml": '[sinks]\ncsv = "nowhere/x.csv"\n'}),
    "run with an ftp URL": Case(("run", "--config", "c.toml", "--duration", "1"), 2, "unknown transport scheme 'ftp'",
                                files={"c.toml": ROBOT_URL_TOML.format(url="ftp://x")}),
    "run on a missing serial port": Case(
        ("run", "--config", "c.toml", "--out", "o.jsonl", "--capture", "c.pcapng", "--duration", "5"), 1,
        "/dev/ttyUSB9: no such serial port", files={"c.toml": ROBOT_URL_TOML.format(url="/dev/ttyUSB9")}),
    "run on a missing i2c adapter": Case(
        ("run", "--config", "c.toml", "--out", "o.jsonl", "--duration", "5"), 1, "i2c",
        files={"c.toml": '[compass]\ntransport = "i2c:9"\n'}),
    # config check: URLs as run parses them
    "config check ftp://x": Case(("config", "check", "c.toml"), 2, "[robot.transport] unknown transport scheme 'ftp'",
                                 files={"c.toml": ROBOT_URL_TOML.format(url="ftp://x")}),
    "config check baud=abc": Case(("config", "check", "c.toml"), 2, "baud='abc' is not a number",
                                  files={"c.toml": ROBOT_URL_TOML.format(url="serial:///dev/ttyS0?baud=abc")}),
    "config check an unknown option": Case(("config", "check", "c.toml"), 2, "unknown serial option(s) speed",
                                           files={"c.toml": ROBOT_URL_TOML.format(url="/dev/ttyS0?speed=9600")}),
    "config check i2c:x": Case(("config", "check", "c.toml"), 2, "[compass.transport]",
                               files={"c.toml": '[compass]\ntransport = "i2c:x"\n'}),
    "config check emu:nothing": Case(("config", "check", "c.toml"), 2, "unknown emulated device 'nothing'",
                                     files={"c.toml": ROBOT_URL_TOML.format(url="emu:nothing")}),
    "config check a tcp port out of range": Case(("config", "check", "c.toml"), 2, "port 99999 out of range",
                                                 files={"c.toml": ROBOT_URL_TOML.format(url="tcp://127.0.0.1:99999")}),
    "config check a CAN interface": Case(("config", "check", "c.toml"), 2, "unknown CAN interface 'nocan'",
                                         files={"c.toml": '[gyro]\nsource = "can-adc"\ntransport = "can:nocan:can0"\n'}),
    "config check laps on the random route": Case(("config", "check", "c.toml"), 2,
                                                  "[emulation.laps] route 'random' has no laps",
                                                  files={"c.toml": '[emulation]\nroute = "random"\nlaps = 3\n'}),
    # replay
    "replay an empty pcapng": Case(("replay", "empty.pcapng", "--out", "o.jsonl"), 2, "nothing to replay",
                                   files={"empty.pcapng": ""}),
    "replay an empty csv": Case(("replay", "empty.csv", "--out", "o.jsonl"), 2, "empty.csv", files={"empty.csv": ""}),
    "replay a missing file": Case(("replay", "nothing.pcapng"), 2, "nothing.pcapng: cannot open"),
    "replay --rate 0": Case(("replay", "log.csv", "--rate", "0"), 2, "--rate: must be a finite number > 0",
                            files={"log.csv": ""}),
    "replay --rate -5": Case(("replay", "log.csv", "--rate", "-5"), 2, "--rate: must be", files={"log.csv": ""}),
    "replay --rate on a capture": Case(("replay", "empty.pcapng", "--rate", "10"), 2, "--rate applies to sensor logs",
                                       files={"empty.pcapng": ""}),
    "replay --out in a missing folder": Case(("replay", "empty.pcapng", "--out", "missing/o.jsonl"), 2,
                                             "folder 'missing' does not exist", files={"empty.pcapng": ""}),
    "replay --out - with --json": Case(("replay", "empty.pcapng", "--out", "-", "--json"), 2, "both write stdout",
                                       files={"empty.pcapng": ""}),
    "replay --modes nonsense": Case(("replay", "empty.pcapng", "--modes", "kalman"), 2, "--modes",
                                    files={"empty.pcapng": ""}),
    # a malformed calibration file: every run failed on it (exit 1, a line per seed); read once before the runs now
    "simulate with a malformed calibration file": Case(("simulate", "--config", "c.toml", "--runs", "2", "--no-progress"),
                                                       2, "cal.json: not valid JSON",
                                                       files={"c.toml": '[calibration]\nfile = "cal.json"\n',
                                                              "cal.json": "{not json"}),
    # tune: a capture that is not one is bad input (named once, not decoded again), nothing to rank
    "tune on a file that is not a capture": Case(("tune", "x.pcapng", "--vary", "gyro_arw_rad_per_rtsec=1e-4:1e-3",
                                                  "--no-progress"), 2, "x.pcapng: bad input, not retried: ",
                                                 files={"x.pcapng": "\0" * 64}),
    # capture
    "capture export --csv in a missing folder": Case(("capture", "export", "x.pcapng", "--csv", "missing/x.csv"), 2,
                                                     "folder 'missing' does not exist", files={"x.pcapng": ""}),
    "capture export of a broken file": Case(("capture", "export", "x.pcapng", "--csv", "x.csv"), 2, "x.pcapng",
                                            files={"x.pcapng": "\0" * 64}),
    # emulate
    "emulate --tcp port 99999": Case(("emulate", "pioneer", "--tcp", "127.0.0.1:99999"), 2,
                                     "--tcp: port must be 0..65535"),
    "emulate --tcp without a port": Case(("emulate", "pioneer", "--tcp", "127.0.0.1"), 2, "expected HOST:PORT"),
    # numpy's seeds are non-negative: a negative one was a traceback (emulate) or every run failing (simulate)
    "emulate --seed -1": Case(("emulate", "pioneer", "--seed", "-1"), 2, "--seed: must be an integer >= 0"),
    "simulate --seed -1": Case(("simulate", "--seed", "-1"), 2, "--seed: must be an integer >= 0"),
    "run with a negative emulation seed": Case(("run", "--config", "c.toml", "--duration", "1"), 2,
                                               "[emulation.seed] must be >= 0", files={"c.toml": "[emulation]\nseed = -1\n"}),
    # a port out of range was found only when the server bound it (exit 1)
    "run --foxglove port 99999": Case(("run", "--foxglove", "127.0.0.1:99999", "--duration", "1"), 2,
                                      "--foxglove: port must be 0..65535"),
    "run with a config's foxglove without a port": Case(("run", "--config", "c.toml", "--duration", "1"), 2,
                                                        "[sinks.foxglove] must be HOST:PORT",
                                                        files={"c.toml": '[sinks]\nfoxglove = "localhost"\n'}),
    "emulate --tcp on a busy port": Case(("emulate", "pioneer", "--tcp", "127.0.0.1:{busy_port}"), 1,
                                         "the port is in use"),
    "emulate --pty over a file": Case(("emulate", "pioneer", "--pty", "notalink"), 2, "notalink exists and is not a symlink",
                                      files={"notalink": "x"}),
    "emulate --pty in a missing folder": Case(("emulate", "pioneer", "--pty", "missing/tty"), 2,
                                              "folder 'missing' does not exist"),
    # the pass-through (issue 19): nothing runs, nothing is logged before the one line
    "run --passthrough on an address this machine has not": Case(
        ("run", "--passthrough", "999.1.1.1:8101", "--duration", "2"), 2, "cannot listen on 999.1.1.1:8101"),
    "run --passthrough on a busy port": Case(("run", "--passthrough", "127.0.0.1:{busy_port}", "--duration", "2"), 1,
                                             "cannot listen for the pass-through"),
    # checked when parsed, as emulate --pty is (it was exit 1 after the start-up, and left a capture)
    "run --passthrough-pty in a missing folder": Case(("run", "--passthrough-pty", "missing/tty", "--duration", "2"), 2,
                                                      "folder 'missing' does not exist"),
}


def _tree(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): (p.stat().st_size if p.is_file() else -1) for p in sorted(root.rglob("*"))}


@pytest.fixture
def busy_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    yield s.getsockname()[1]
    s.close()


@pytest.mark.parametrize("name", list(CASES))
def test_mistake_is_one_line_with_the_right_exit_code_and_leaves_nothing(name, tmp_path, busy_port):
    case = CASES[name]
    work = tmp_path / "work"
    work.mkdir()
    for fname, text in case.files.items():
        (work / fname).write_text(text)
    env = {k: v for k, v in os.environ.items() if not k.startswith("FIRMWARE_BRIDGE")}
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")])
    if case.env.get("HIDE_MATPLOTLIB"):  # "after the plain install": matplotlib cannot be imported
        hide = tmp_path / "hide"
        (hide / "matplotlib").mkdir(parents=True)
        (hide / "matplotlib" / "__init__.py").write_text("raise ImportError('matplotlib hidden by the test')\n")
        env["PYTHONPATH"] = os.pathsep.join([str(hide), env["PYTHONPATH"]])
    args = [a.format(busy_port=busy_port) for a in case.args]
    before = _tree(work)
    out = subprocess.run([sys.executable, "-m", "firmware_bridge", *args], cwd=work, env=env, capture_output=True,
                         text=True, timeout=120, stdin=subprocess.DEVNULL)
    lines = out.stderr.splitlines()
    assert out.returncode == case.code, out.stderr
    assert "Traceback" not in out.stderr
    assert len(lines) == 1, out.stderr
    assert case.says in lines[0], lines[0]
    assert lines[0].startswith("firmware-bridge")
    assert _tree(work) == before, "files were left behind"
