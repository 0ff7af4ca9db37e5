"""The compiled kernels are cached per user (NUMBA_CACHE_DIR, else $XDG_CACHE_HOME/firmware-bridge/numba,
else ~/.cache/...), never inside the package; with no writable place, nothing is cached."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_bridge.estimation import compiled

PACKAGE = Path(compiled.__file__).resolve().parents[1]


def test_cache_dir_follows_xdg_then_home(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compiled.cache_dir() == str(tmp_path / "xdg" / "firmware-bridge" / "numba")
    assert (tmp_path / "xdg" / "firmware-bridge" / "numba").is_dir()
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")  # the XDG spec: relative paths are invalid
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert compiled.cache_dir() == str(tmp_path / "home" / ".cache" / "firmware-bridge" / "numba")
    assert compiled.cache_dir(str(tmp_path / "numba")) == str(tmp_path / "numba")  # NUMBA_CACHE_DIR wins


def test_no_cache_when_the_folder_cannot_be_made(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))  # a file where the folder would go
    assert compiled.cache_dir() is None


@pytest.mark.skipif(not compiled.AVAILABLE, reason="numba not importable here")
def test_warming_the_kernels_writes_the_user_cache_and_nothing_in_the_package(tmp_path):
    def in_package() -> set[Path]:
        return {p for p in PACKAGE.rglob("*") if p.suffix in (".nbi", ".nbc")}

    before = in_package()
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "FIRMWARE_BRIDGE_NO_JIT")}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    env["PYTHONPATH"] = os.pathsep.join([str(PACKAGE.parent), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", "from firmware_bridge.estimation import compiled as c; c.warm(); "
                          "import numba; print(c.CACHE_DIR); print(repr(numba.config.CACHE_DIR))"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    cache, numba_setting = out.stdout.split()
    assert cache == str(tmp_path / "firmware-bridge" / "numba")
    assert numba_setting == "''"  # numba's own setting, for other code in the process, left as it was
    assert {p.name.split("-")[0] for p in Path(cache).rglob("*.nbi")} == {
        "compiled._predict", "compiled._scalar_update", "compiled._update_a_vector", "compiled._sparse_f_times",
        "compiled._second_order_carry", "compiled._second_order_cov"}
    assert in_package() == before
