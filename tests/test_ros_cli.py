"""The ROS options on the command line: a missing extra, an unwritable file, a busy port are one line each.

"Not installed" is made real in a child process: a ``sitecustomize`` marks the
extra's modules as absent (``sys.modules[name] = None``, which is what
``importlib`` reports for a module that cannot be found), so the check sees
exactly what it would see without ``pip install 'firmware-bridge[ros]'``.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HIDE = "import sys\nfor _m in ({mods}):\n    sys.modules[_m] = None\n"


def _child(args: list[str], tmp_path: Path, hide: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    paths = [str(ROOT)]
    if hide:
        site = tmp_path / "site"
        site.mkdir(exist_ok=True)
        (site / "sitecustomize.py").write_text(HIDE.format(mods=", ".join(repr(m) for m in hide) + ","))
        paths.insert(0, str(site))
    env["PYTHONPATH"] = os.pathsep.join(paths + [env.get("PYTHONPATH", "")])
    return subprocess.run([sys.executable, "-m", "firmware_bridge", "-v", *args], capture_output=True, text=True,
                          env=env, cwd=tmp_path, timeout=120)


def _one_line(proc: subprocess.CompletedProcess) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr  # nothing ran before the check: not even an INFO line with -v
    return lines[0]


@pytest.mark.parametrize("args", [
    ["run", "--mcap", "out.mcap", "--duration", "5"],
    ["simulate", "--mcap", "out.mcap"],
    ["replay", "unread.pcapng", "--mcap", "out.mcap"],
    ["capture", "export", "unread.pcapng", "--mcap", "out.mcap"],
])
def test_mcap_without_the_extra_is_one_line_naming_it_and_exit_2(tmp_path, args):
    (tmp_path / "unread.pcapng").write_bytes(b"")  # there (a missing capture is its own mistake), never read
    proc = _child(args, tmp_path, hide=("mcap", "mcap_ros2", "foxglove"))
    assert proc.returncode == 2
    line = _one_line(proc)
    assert "firmware-bridge[ros]" in line and "mcap" in line
    assert not (tmp_path / "out.mcap").exists()


def test_foxglove_and_the_config_key_without_the_extra_are_refused_before_work(tmp_path):
    proc = _child(["run", "--foxglove", "--duration", "5"], tmp_path, hide=("foxglove",))
    assert proc.returncode == 2
    line = _one_line(proc)
    assert "--foxglove" in line and "foxglove-sdk" in line and "firmware-bridge[ros]" in line
    cfg = tmp_path / "c.toml"
    cfg.write_text('[sinks]\nmcap = "out.mcap"\n')
    proc = _child(["run", "--config", str(cfg), "--duration", "5"], tmp_path, hide=("mcap_ros2",))
    assert proc.returncode == 2
    assert "mcap-ros2-support" in _one_line(proc)
    assert not (tmp_path / "out.mcap").exists()


def test_an_unwritable_mcap_path_is_one_line_and_exit_2(tmp_path):
    pytest.importorskip("mcap_ros2")
    proc = _child(["simulate", "--mcap", str(tmp_path / "no" / "such" / "dir" / "x.mcap")], tmp_path)
    assert proc.returncode == 2
    line = _one_line(proc)  # the project's one rule for outputs: a missing folder is refused at parse time
    assert "--mcap" in line and "does not exist" in line


def test_a_busy_foxglove_port_is_a_clear_error_not_a_traceback(tmp_path):
    pytest.importorskip("foxglove")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = _child(["run", "--foxglove", f"127.0.0.1:{port}", "--duration", "5"], tmp_path)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert f"cannot serve the Foxglove WebSocket on 127.0.0.1:{port}" in proc.stderr.strip().splitlines()[-1]


def test_capture_export_needs_an_output(tmp_path):
    proc = _child(["capture", "export", "x.pcapng"], tmp_path)
    assert proc.returncode == 2
    assert "--csv" in _one_line(proc) and "--mcap" in proc.stderr


def test_an_mcap_ros2_release_without_its_cdr_encoder_is_one_line_and_exit_2(tmp_path):
    # the CDR encoder is a module of mcap-ros2-support outside its documented API (ros/sinks.py): a
    # release that moves it must be refused with the series to install, not a traceback mid-run
    pytest.importorskip("mcap_ros2")
    proc = _child(["simulate", "--mcap", "out.mcap"], tmp_path, hide=("mcap_ros2._dynamic",))
    assert proc.returncode == 2
    line = _one_line(proc)
    assert "mcap-ros2-support>=0.6,<0.7" in line and "Traceback" not in proc.stderr
    assert not (tmp_path / "out.mcap").exists()
