"""The README's two commands, in that order, in a fresh venv: `pip install .`, one `firmware-bridge run`
on emulated hardware, then `pip install -e '.[test]'`; afterwards `firmware-bridge --help` and
`python -m firmware_bridge --help` work from outside the repo (a numba cache written into the
installed package used to leave a `firmware_bridge/` folder that shadowed the editable install).

The venv sees the system's site-packages (``--system-site-packages``), so the dependencies are
already there and nothing is downloaded but the build backend; the project itself is installed.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.module_time(s=36)  # the longest modules start first (tests/conftest.py)

ROOT = Path(__file__).resolve().parents[1]
_SKIP = shutil.ignore_patterns(".git", "__pycache__", "*.egg-info", "build", "dist", ".pytest_cache",
                               ".ruff_cache", "*.nbi", "*.nbc", ".venv*", ".hypothesis")


def _run(args: list[str], *, cwd: Path, env: dict[str, str], timeout_s: float = 600) -> str:
    out = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout_s,
                         stdin=subprocess.DEVNULL)
    assert out.returncode == 0, f"{' '.join(args)} exited {out.returncode}:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    return out.stdout


@pytest.mark.slow
def test_readme_commands_in_order_in_a_fresh_venv_leave_a_working_cli(tmp_path):
    src = tmp_path / "firmware-bridge"
    shutil.copytree(ROOT, src, ignore=_SKIP)  # a fresh clone, so that the build leaves our tree alone
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True, timeout=120)
    bin_dir = venv / "bin"
    py = str(bin_dir / "python")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "NUMBA_CACHE_DIR", "VIRTUAL_ENV", "PYTHONHOME")
           and not k.startswith("FIRMWARE_BRIDGE")}
    env["PATH"] = os.pathsep.join([str(bin_dir), env.get("PATH", "")])
    env["XDG_CACHE_HOME"] = str(tmp_path / "user-cache")  # this user's cache, not the real one
    outside = tmp_path / "elsewhere"
    outside.mkdir()

    _run([py, "-m", "pip", "install", "-q", "--disable-pip-version-check", "."], cwd=src, env=env)
    site = Path(_run([py, "-c", "import firmware_bridge, os; print(os.path.dirname(firmware_bridge.__file__))"],
                     cwd=outside, env=env).strip())
    assert site.is_relative_to(venv)  # the venv's copy, not the system's
    out = _run([str(bin_dir / "firmware-bridge"), "-q", "run", "--duration", "3", "--out", "-"], cwd=src, env=env)
    assert out.count("\n") >= 1 and '"x_m"' in out

    _run([py, "-m", "pip", "install", "-q", "--disable-pip-version-check", "-e", ".[test]"], cwd=src, env=env)
    usage = _run([str(bin_dir / "firmware-bridge"), "--help"], cwd=outside, env=env)
    assert usage.startswith("usage: firmware-bridge")
    usage = _run([py, "-m", "firmware_bridge", "--help"], cwd=outside, env=env)
    assert usage.startswith("usage: firmware-bridge")
    where = _run([py, "-c", "import firmware_bridge; print(firmware_bridge.__file__)"], cwd=outside, env=env)
    assert Path(where.strip()).is_relative_to(src)  # the editable install is the one imported
    # pip removed what it installed; nothing it did not install was written there
    leftovers = [str(p.relative_to(site)) for p in site.rglob("*")] if site.exists() else []
    assert not leftovers, f"left inside site-packages/firmware_bridge: {leftovers}"
    assert list((tmp_path / "user-cache" / "firmware-bridge" / "numba").rglob("*.nbi")), "no per-user cache"
