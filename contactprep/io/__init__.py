"""Readers and writers for the files the toolkit meets. Imports nothing else of ours.

Every reader raises :class:`InputError` with a message that names the file and the problem,
so a batch run can record it and keep going. Every writer goes through :func:`atomic_output`.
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


__all__ = ["InputError", "atomic_output", "commit_output", "fsync_dir", "lone_surrogate"]


def lone_surrogate(text: str) -> int | None:
    """Where ``text`` holds a lone surrogate (JSON's "\\ud800": text no UTF-8 file can hold),
    the index of the first; None for text that encodes."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as err:
        return err.start
    return None


@contextmanager
def atomic_output(path, *, suffix: str = ".tmp", fsync: bool = False, temporary=None,
                  commit: bool = True):
    """Write a file so that no reader ever sees it half-written.

    Yields a temporary path beside ``path`` (same folder, so the rename is atomic); when the
    block ends without an exception the file gets the usual permissions (umask, not
    mkstemp's 0600) and is renamed to ``path``, otherwise it is removed. ``suffix``: the
    temporary name's ending, for writers that pick the format from it (".gif");
    ``fsync``: flush the file to disk before the rename and the folder after it (survives a
    power loss, not just a kill). ``temporary``: a fixed temporary path instead of a fresh
    name, for a folder whose owner must recognise a killed writer's leftover (the shards'
    ``NAME.partial``); a leftover there is removed first, and the block creates the file
    (h5py wants to create it itself). ``commit=False`` (with ``temporary``): the block's
    file stays at the temporary path, for :func:`commit_output` to finish later (removed
    only if the block fails).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not commit and temporary is None:
        raise ValueError("commit=False needs a fixed temporary path")
    if temporary is None:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
        os.close(fd)
    else:
        tmp = Path(temporary)
        tmp.unlink(missing_ok=True)
    try:
        yield Path(tmp)
        if commit:
            commit_output(tmp, path, fsync=fsync)
    except BaseException:
        with suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def commit_output(tmp, path, *, fsync: bool = False) -> None:
    """The end of :func:`atomic_output`, for a file written at ``tmp`` beside ``path``: the
    usual permissions (umask), then the rename; ``fsync``: the file flushed to disk before
    the rename and the folder after it. (``label``'s workers write a shard's temporary file
    and leave the commit to the parent, so that they do not wait on the disk.)"""
    path = Path(path)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    if fsync:
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
    os.replace(tmp, path)
    if fsync:
        fsync_dir(path.parent)


def fsync_dir(path) -> None:
    """Flush a folder's entries (a rename in it) to disk; silently skipped where unsupported."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
