"""Output files: one rule for their folders, atomic replacement, exclusive locks.

The rule, for every file or folder a command writes (``run --out/--capture``, the
config's ``[sinks]``, ``[capture]`` and ``[calibration]`` files, ``simulate
--out/--plot/--capture``, ``replay --out``, ``capture export --csv``): **its folder
must exist**. A missing folder is a usage error naming it (exit 2); nothing creates
folders. :func:`output_problem` says what is wrong with a path, or None.

Files written in one go (a replay's estimates, an export, ``simulate``'s files)
go through :func:`atomic_write` / :class:`AtomicFile`: a temporary name in the same
folder, renamed over the target only on success, removed on failure, so a failed
command leaves neither a 0-byte nor a half-written file behind. A target that exists
and is not a regular file (``/dev/null``, a FIFO, a terminal) is written in place:
a rename would replace the device node with a file.

One command's files are distinct (:func:`clash_problem`): an output that is one of
the command's inputs (``replay X --out X`` would destroy the capture it reads), or
two outputs that are one file (``--out F --capture F``), is a usage error naming
both, before anything is written. Two spellings of one file are one file; device
nodes such as ``/dev/null`` may be named any number of times.

A daemon's outputs are locked while it runs (:class:`OutputLock`): ``fcntl.flock``
on ``PATH.lock`` beside the output, which holds the owner's pid; a second
process asking for the same path gets :class:`~firmware_bridge.errors.OutputInUse`
naming the path and that pid. The lock file is removed when the lock is released.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import functools
import logging
import os
import stat as stat_
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any

from firmware_bridge.errors import OutputFailed, OutputInUse

log = logging.getLogger(__name__)

__all__ = ["output_problem", "dir_output_problem", "clash_problem", "AtomicFile", "atomic_path", "atomic_write",
           "OutputLock", "lock_outputs"]


def output_problem(path: str | os.PathLike[str], *, allow_stdout: bool = False) -> str | None:
    """Why ``path`` cannot be written as a file (its folder is missing, it is a folder, ...), or None."""
    text = os.fspath(path)
    if text == "-":
        return None if allow_stdout else "'-' (stdout) is not accepted here; give a file name"
    if not text:
        return "empty file name"
    p = Path(text)
    if p.is_dir():
        return f"{text} is a folder, not a file"
    folder = p.parent
    if not folder.is_dir():
        return f"folder {str(folder)!r} does not exist (create it first)"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"folder {str(folder)!r} is not writable"
    if p.exists() and not os.access(p, os.W_OK):
        return f"{text} is not writable"
    return None


def _identity(path: str) -> tuple[object, ...] | None:
    """What makes two paths one file: the inode of an existing regular file, else the resolved path; None
    for what is not a file to clash on (stdout's ``-``, an empty name, a device node, a FIFO)."""
    if not path or path == "-":
        return None
    try:
        st = os.stat(path)
    except OSError:
        return ("path", os.path.realpath(path))
    if not stat_.S_ISREG(st.st_mode):
        return None
    return ("inode", st.st_dev, st.st_ino)


def clash_problem(outputs: Sequence[tuple[str, str | None]], inputs: Sequence[tuple[str, str | None]] = ()
                  ) -> str | None:
    """Why these (name, path) outputs cannot all be written next to these inputs, or None: an output that is
    an input, or two outputs that are one file (module docstring). Empty paths and ``-`` are skipped."""
    read: dict[tuple[object, ...], str | None] = {}
    for _where, path in inputs:
        key = _identity(path or "")
        if key is not None:
            read.setdefault(key, path)
    written: dict[tuple[object, ...], str] = {}
    for where, path in outputs:
        key = _identity(path or "")
        if key is None:
            continue
        if key in read:
            return f"{where} {path} is the input {read[key]}: it would be overwritten"
        if key in written:
            return f"{where} and {written[key]} are the same file ({path}): give each its own"
        written[key] = where
    return None


def dir_output_problem(path: str | os.PathLike[str]) -> str | None:
    """Why ``path`` cannot be an output folder (it may exist; its parent must), or None."""
    p = Path(os.fspath(path))
    if p.exists():
        if not p.is_dir():
            return f"{p} exists and is not a folder"
        return None if os.access(p, os.W_OK | os.X_OK) else f"folder {str(p)!r} is not writable"
    parent = p.parent
    if not parent.is_dir():
        return f"folder {str(parent)!r} does not exist (create it first)"
    return None


class AtomicFile:
    """A file written under a temporary name in the target's folder; :meth:`commit` renames it
    over the target, :meth:`discard` removes it. Opened at the first :meth:`open` call, which also
    takes the target's :class:`OutputLock` until the commit or discard (OutputInUse while a running
    daemon writes that file: a replay's estimates must not replace its records)."""

    def __init__(self, path: str | os.PathLike[str], mode: str = "w", *, keep_suffix: bool = False,
                 **open_kwargs: Any) -> None:
        self.path = Path(os.fspath(path))
        self._suffix = f".tmp{self.path.suffix}" if keep_suffix else ".tmp"  # (a writer that reads the suffix)
        self._mode = mode
        self._open_kwargs = open_kwargs
        self._tmp: Path | None = None
        self._fh: IO[Any] | None = None
        self._in_place = _is_special(self.path)
        self._lock: OutputLock | None = None

    @property
    def opened(self) -> bool:
        return self._tmp is not None

    @property
    def temp_path(self) -> Path:
        """The temporary file's path (created now if need be), for writers that open a path themselves."""
        self.open()
        assert self._tmp is not None
        return self._tmp

    def open(self) -> IO[Any]:
        if self._fh is None and self._in_place:  # a device node or FIFO: written where it is (module docstring)
            self._tmp = self.path
            self._fh = open(self.path, self._mode, **self._open_kwargs)
        if self._fh is None:
            if self._lock is None:
                self._lock = OutputLock(self.path).acquire()
            try:
                fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=self._suffix, dir=self.path.parent)
            except BaseException:
                self._unlock()
                raise
            self._tmp = Path(tmp)
            self._fh = os.fdopen(fd, self._mode, **self._open_kwargs)
        return self._fh

    def commit(self) -> None:
        """Close and rename over the target (which then exists even if nothing was written)."""
        fh = self.open()
        fh.close()
        assert self._tmp is not None
        if self._in_place:
            self._tmp = None
            return
        os.chmod(self._tmp, 0o666 & ~_umask())
        os.replace(self._tmp, self.path)
        self._tmp = None
        self._unlock()

    def _unlock(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def discard(self) -> None:
        """Close and remove the temporary file; the target is left as it was. Idempotent."""
        if self._fh is not None and not self._fh.closed:
            with contextlib.suppress(OSError):  # a device that refused the write refuses the flush too
                self._fh.close()
        if self._in_place:
            self._tmp = None
            return
        if self._tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                self._tmp.unlink()
            self._tmp = None
        self._unlock()


def _is_special(path: Path) -> bool:
    """The path exists and is not a regular file (a device node, a FIFO, a socket): not to be renamed over."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return not (stat_.S_ISREG(mode) or stat_.S_ISDIR(mode))


@functools.cache
def _umask() -> int:
    """The process's umask (read once: reading it means setting it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], mode: str = "wb", *, keep_suffix: bool = False) -> Iterator[Path]:
    """``with atomic_path(p) as tmp: writer(tmp)``, for writers that open a path themselves (an MCAP or Parquet
    writer, matplotlib): ``p`` appears only if the block completes (:class:`AtomicFile`; ``keep_suffix`` for a
    writer that reads the format from the name)."""
    f = AtomicFile(path, mode, keep_suffix=keep_suffix)
    try:
        yield f.temp_path
    except BaseException:
        f.discard()
        raise
    f.commit()


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", **open_kwargs: Any) -> Iterator[IO[Any]]:
    """``with atomic_write(p) as fh: ...``: ``p`` appears only if the block completes."""
    f = AtomicFile(path, mode, **open_kwargs)
    try:
        yield f.open()
    except BaseException:
        f.discard()
        raise
    f.commit()


class OutputLock:
    """An exclusive ``flock`` on ``PATH.lock`` for as long as the lock is held (a context manager).

    ``acquire()`` raises :class:`OutputInUse` (naming ``PATH`` and the holder's pid) when another
    process holds it. Locks are per open file, so two in one process conflict too.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = os.fspath(path)
        real = os.path.realpath(self.path)  # two spellings of one file are one lock
        self.lock_path = real + ".lock"
        self._fd: int | None = None

    def acquire(self) -> OutputLock:
        if self._fd is not None:
            return self
        while True:
            try:
                fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as exc:  # the output's folder refuses new files (/proc, a read-only mount)
                raise OutputFailed(f"{self.path}: cannot be written here: its lock file {self.lock_path} "
                                   f"cannot be created ({exc.strerror or exc})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = _read_pid(fd)
                os.close(fd)
                if exc.errno in _NO_LOCKS:  # a file system without flock (some NFS mounts): write unlocked
                    with contextlib.suppress(OSError):
                        os.unlink(self.lock_path)
                    log.warning("%s: this file system cannot lock (%s); written without the lock",
                                self.path, exc.strerror or exc)
                    return self
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise
                raise OutputInUse(self.path, holder) from None
            # the holder we waited on may have unlinked the file before we locked it: lock the live one
            try:
                live = os.stat(self.lock_path)
            except FileNotFoundError:
                os.close(fd)
                continue
            mine = os.fstat(fd)
            if (live.st_dev, live.st_ino) != (mine.st_dev, mine.st_ino):
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            self._fd = fd
            return self

    def release(self) -> None:
        """Remove the lock file and unlock; idempotent."""
        if self._fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.lock_path)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


#: flock errors that say the file system has no locks, not that someone holds this one
_NO_LOCKS = frozenset(e for e in (getattr(errno, n, None) for n in ("ENOLCK", "EOPNOTSUPP", "ENOTSUP", "ENOSYS"))
                      if e is not None)


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def lock_outputs(paths: list[str]) -> contextlib.ExitStack:
    """Lock every path in ``paths`` (``-`` and empty ones skipped, duplicates once); all or none."""
    stack = contextlib.ExitStack()
    seen: set[str] = set()
    try:
        for p in paths:
            if not p or p == "-":
                continue
            lock = OutputLock(p)
            if lock.lock_path in seen:
                continue
            seen.add(lock.lock_path)
            stack.enter_context(lock)
    except BaseException:
        stack.close()
        raise
    return stack
