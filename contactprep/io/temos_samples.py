"""Sample folders in TEMOS's format: what its ``sample.py`` writes and its ``evaluate.py`` reads.

One folder per run: ``<keyid>.npy`` when one sample was drawn per id, or ``<keyid>_<k>.npy``
for k = 0..N-1, each a (T, 21, 3) array of MMM joints (millimetres, y up) at 100 Hz. TEMOS
upsamples its 12.5 fps output to 100 Hz before saving (``features.upsample``) and reads the
files back as float32. Other files in the folder are ignored, as TEMOS ignores them.

Every reader raises :class:`contactprep.io.InputError` naming the file and the problem.
Imports nothing of ours but ``InputError`` and ``atomic_output`` (the import rule for io/).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from contactprep.io import InputError, atomic_output

N_JOINTS = 21


def sample_path(folder, keyid: str, k: int | None = None) -> Path:
    """``<folder>/<keyid>.npy`` (k None: the one-sample layout) or ``<keyid>_<k>.npy``."""
    return Path(folder) / (f"{keyid}.npy" if k is None else f"{keyid}_{k}.npy")


def read_sample(path) -> np.ndarray:
    """One sample file -> (T, 21, 3) float32 (TEMOS's ``torch.from_numpy(...).float()``), T >= 2."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "sample file is missing")
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
        raise InputError(path, f"cannot read the sample as a .npy array ({err})") from None
    if not isinstance(arr, np.ndarray) or arr.ndim != 3 or arr.shape[1:] != (N_JOINTS, 3):
        shape = getattr(arr, "shape", None)
        raise InputError(path, f"sample has shape {shape}, expected (T, {N_JOINTS}, 3) MMM joints")
    if arr.dtype.kind not in "fiu":
        raise InputError(path, f"sample has dtype {arr.dtype}, expected numbers")
    if len(arr) < 2:
        raise InputError(path, f"sample has {len(arr)} frame(s); the metrics need at least 2")
    with np.errstate(over="ignore"):  # beyond float32 is refused just below, not warned about
        out = arr.astype(np.float32)
    if not np.isfinite(out).all():
        raise InputError(path, "sample holds NaN or Inf (or values beyond float32)")
    return out


def folder_layout(folder, keyids) -> int:
    """Number of samples per id the folder holds: 0 for the one-sample layout
    (``<keyid>.npy``), N for ``<keyid>_0.npy`` .. ``<keyid>_<N-1>.npy`` (counted on the first
    id). InputError when neither layout is there for the first id, or both are."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "sample folder does not exist")
    keyids = list(keyids)
    if not keyids:
        raise InputError(folder, "no ids to read samples for")
    first = keyids[0]
    single = sample_path(folder, first).is_file()
    n = 0
    while sample_path(folder, first, n).is_file():
        n += 1
    if single and n:
        raise InputError(folder, f"holds both {first}.npy and {first}_0.npy: one layout per "
                                 "folder (TEMOS writes them to separate folders)")
    if not single and not n:
        raise InputError(sample_path(folder, first),
                         f"sample file is missing (nor is there {first}_0.npy)")
    return n


def read_sample_folder(folder, keyids) -> tuple[int, dict[str, list[np.ndarray]]]:
    """Read the samples of every id: -> (N (0 for the one-sample layout), {id: [arrays]}),
    one (T, 21, 3) float32 array per sample (one for N = 0). Every id must have every
    sample; the first missing or bad file is an InputError naming it."""
    n = folder_layout(folder, keyids)
    ks = [None] if n == 0 else list(range(n))
    return n, {kid: [read_sample(sample_path(folder, kid, k)) for k in ks] for kid in keyids}


def write_sample_folder(folder, samples: dict[str, list[np.ndarray]]) -> list[Path]:
    """Write {id: [N arrays (T, 21, 3)]} in TEMOS's layout (``<id>.npy`` when N = 1, else
    ``<id>_<k>.npy``), float32, each file atomically. Returns the paths written."""
    written = []
    for kid, arrays in samples.items():
        ks = [None] if len(arrays) == 1 else range(len(arrays))
        for k, arr in zip(ks, arrays):
            path = sample_path(folder, kid, k)
            with atomic_output(path) as tmp, open(tmp, "wb") as fh:
                np.save(fh, np.asarray(arr, dtype=np.float32), allow_pickle=False)
            written.append(path)
    return written


def replace_sample_folder(folder, samples: dict[str, list[np.ndarray]], marker: str) -> list[Path]:
    """:func:`write_sample_folder` into a folder a run of ours may have filled before, then
    remove that run's ``.npy`` files this one did not rewrite: a rerun with fewer samples or
    other ids would otherwise leave them, and a reader that counts files would score two runs
    as one. ``marker``: the file our runs leave beside their samples (samples.json); a folder
    that holds ``.npy`` files without it is not ours to clear, and is refused (InputError)."""
    folder = Path(folder)
    old = sorted(folder.glob("*.npy")) if folder.is_dir() else []
    if old and not (folder / marker).is_file():
        raise InputError(folder, f"holds {len(old)} .npy file(s) (e.g. {old[0].name}) but no "
                                 f"{marker}: not a folder this command wrote; choose an empty "
                                 f"folder")
    written = write_sample_folder(folder, samples)
    keep = set(written)
    for path in old:
        if path not in keep:
            path.unlink(missing_ok=True)
    return written


__all__ = ["sample_path", "read_sample", "folder_layout", "read_sample_folder", "write_sample_folder",
           "replace_sample_folder"]
