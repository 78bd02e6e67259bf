"""Readers and writers for the files the toolkit meets. Imports nothing else of ours.

Every reader raises :class:`InputError` with a message that names the file and the problem,
so a batch run can record it and keep going.
"""
import os
import tempfile
from contextlib import contextmanager, suppress
from pathlib import Path


class InputError(ValueError):
    """A user file is missing, malformed or inconsistent. ``str(err)`` names the file."""

    def __init__(self, path, problem):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


__all__ = ["InputError", "atomic_output"]


@contextmanager
def atomic_output(path, *, suffix: str = ".tmp", fsync: bool = False):
    """Write a file so that no reader ever sees it half-written.

    Yields a temporary path beside ``path`` (same folder, so the rename is atomic); when the
    block ends without an exception the file gets the usual permissions (umask, not
    mkstemp's 0600) and is renamed to ``path``, otherwise it is removed. ``suffix``: the
    temporary name's ending, for writers that pick the format from it (".gif");
    ``fsync``: flush it to disk before the rename (survives a power loss, not just a kill).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        if fsync:
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
