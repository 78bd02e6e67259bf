"""Process locks on files: one writer per shard folder part, one index update at a time.

``FileLock`` holds an exclusive ``flock`` on a file, which the kernel releases when the
holder dies, so a lock file a killed process left behind is simply taken over; the file
records who holds it (pid, host, start, command) for the refusal message ``LockHeld`` gives.
Used by the shard writer (``index.lock``) and by ``contactprep label`` (``label.lock``).

A forked child (``label``'s workers) closes its copies of the locks held at the fork
(``os.register_at_fork``): closing a copy leaves the parent's lock in place, and the child
then cannot keep a lock alive after its parent died, nor release the parent's.
"""
from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
import weakref
from pathlib import Path


class LockHeld(RuntimeError):
    """Another live process holds a lock file. ``str()`` names the file and the holder."""

    def __init__(self, path, holder: dict | None):
        self.path = str(path)
        self.holder = holder or {}
        who = (f"process {self.holder.get('pid')} on {self.holder.get('host')} "
               f"(started {self.holder.get('started', '?')}: {self.holder.get('command', '?')})"
               if self.holder else "another process")
        super().__init__(f"{self.path} is held by {who}")


_HELD: weakref.WeakSet = weakref.WeakSet()  # the FileLocks this process holds


def _forget_inherited() -> None:
    """In a forked child: close the copies of the locks' descriptors, without unlocking."""
    for lock in list(_HELD):
        if lock._fd is not None:
            try:
                os.close(lock._fd)
            except OSError:
                pass
            lock._fd = None
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_inherited)


class FileLock:
    """An exclusive lock on a file, via ``flock``: released by the kernel when the holder dies,
    so a lock file left by a killed process is simply taken over. The file records who holds it
    (pid, host, start, command) for the refusal message.

    ``wait`` seconds to wait for a held lock (0: refuse at once, raising LockHeld).
    """

    def __init__(self, path, *, wait: float = 0.0, note: str = ""):
        self.path = Path(path)
        self.wait = wait
        self.note = note
        self._fd = None

    def acquire(self) -> "FileLock":
        deadline = time.monotonic() + self.wait
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                os.close(fd)
                if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise
                if time.monotonic() >= deadline:
                    raise LockHeld(self.path, read_lock_holder(self.path)) from None
                time.sleep(0.01)
                continue
            # The file may have been unlinked by its previous holder between our open and
            # flock: then we hold a lock nobody else sees. Retry on the current file.
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            break
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "started": time.strftime("%Y-%m-%d %H:%M:%S"), "command": self.note}
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        self._fd = fd
        _HELD.add(self)
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            # Remove the file while still holding it (tidy folder); a process waiting on the
            # old inode notices the unlink in acquire() and retries on a fresh file.
            try:
                if os.stat(self.path).st_ino == os.fstat(self._fd).st_ino:
                    os.unlink(self.path)
            except FileNotFoundError:
                pass
        finally:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None
            _HELD.discard(self)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def lock_is_held(path) -> bool:
    """True when a live process holds ``path`` (probe: try a shared lock without waiting)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def read_lock_holder(path) -> dict | None:
    """What a lock file says about its holder (pid, host, started, command); None if unreadable."""
    try:
        text = Path(path).read_text("utf-8").strip()
        return json.loads(text) if text else None
    except (OSError, ValueError):
        return None


__all__ = ["FileLock", "LockHeld", "lock_is_held", "read_lock_holder"]
