"""Argument types of the command line: every option is checked when it is parsed.

Each function is an argparse ``type=``: it returns the converted value or raises
``argparse.ArgumentTypeError`` with a message that says what is expected, so a
mistake is one line on stderr and exit code 2 before anything runs.
:class:`OneLineParser` makes argparse's own errors one line too (no usage block).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from typing import NoReturn

from firmware_bridge.runtime.outputs import dir_output_problem, output_problem

__all__ = ["OneLineParser", "number", "integer", "modes", "host_port", "output_file", "output_dir",
           "parquet_file", "MODES", "SIMULATE_MODES"]

MODES = ("odometry", "gyro", "og", "ogc", "ogcd", "oga", "ogca")
#: ``simulate``'s default: the modes without the accelerometer's update C (runtime.simulate.DEFAULT_MODES)
SIMULATE_MODES = ("odometry", "gyro", "og", "ogc", "ogcd")


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line: ``PROG: error: MESSAGE (see PROG --help)``."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def exit(self, status: int = 0, message: str | None = None) -> NoReturn:
        if message:
            sys.stderr.write(message)
        raise SystemExit(status)


def _bounds_text(lo: float | None, hi: float | None, open_lo: bool) -> str:
    parts = []
    if lo is not None:
        parts.append(f"{'>' if open_lo else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"<= {hi:g}")
    return " and ".join(parts)


def number(lo: float | None = None, hi: float | None = None, *, open_lo: bool = False) -> Callable[[str], float]:
    """A finite float within ``[lo, hi]`` (``(lo, hi]`` with ``open_lo``)."""
    want = _bounds_text(lo, hi, open_lo)

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number{' ' + want if want else ''}, got {text!r}") from None
        if not math.isfinite(value) or (lo is not None and (value <= lo if open_lo else value < lo)) or \
                (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"must be a finite number {want}, got {text!r}".replace("  ", " "))
        return value

    parse.__name__ = "number"
    return parse


def integer(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An integer within ``[lo, hi]``."""
    want = _bounds_text(lo, hi, False)

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer{' ' + want if want else ''}, got {text!r}") from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"must be an integer {want}, got {text!r}")
        return value

    parse.__name__ = "integer"
    return parse


def modes(text: str) -> list[str]:
    """A comma-separated subset of :data:`MODES`."""
    chosen = [m.strip() for m in text.split(",")]
    bad = [m for m in chosen if m not in MODES]
    if bad or not chosen:
        raise argparse.ArgumentTypeError(f"modes must be a comma-separated subset of {','.join(MODES)}; got {text!r}")
    twice = sorted({m for m in chosen if chosen.count(m) > 1})
    if twice:  # each mode is one filter on the stream: a second copy would be the same figures again
        raise argparse.ArgumentTypeError(f"mode {', '.join(twice)} named twice in {text!r}")
    return chosen


def host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``:PORT`` for 127.0.0.1), the port in 0..65535 (0: any free port)."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    if not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"port must be 0..65535, got {port} in {text!r}")
    return host.strip("[]") or "127.0.0.1", int(port)


def output_file(*, allow_stdout: bool = False) -> Callable[[str], str]:
    """A file the command will write: its folder must exist (see :mod:`firmware_bridge.runtime.outputs`)."""

    def parse(text: str) -> str:
        problem = output_problem(text, allow_stdout=allow_stdout)
        if problem:
            raise argparse.ArgumentTypeError(problem)
        return text

    parse.__name__ = "output file"
    return parse


def output_dir(text: str) -> str:
    """A folder the command will write into: it may exist (as a folder); its parent must."""
    problem = dir_output_problem(text)
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return text


def parquet_file(text: str) -> str:
    """A Parquet file the command will write: its folder must exist, and the cluster extra's pyarrow
    must be installed (checked here, before any work)."""
    from firmware_bridge.cluster.executor import missing_cluster_packages

    problem = output_problem(text)
    if problem:
        raise argparse.ArgumentTypeError(problem)
    if missing_cluster_packages(parquet=True):
        raise argparse.ArgumentTypeError("needs the cluster extra (pyarrow), which is not installed: "
                                         "pip install 'firmware-bridge[cluster]'")
    return text
