"""The KIT-ML -> AMASS manifest: where each KIT-ML motion lives in AMASS and its TEMOS split.

Format (``data_manifest/README.md``): UTF-8 TSV, ``#`` comment lines, a header
``kitml_id identifier amass_path split gtest known_missing``. The bundled table ships as
package data; ``load_manifest(path)`` reads a user's table in the same format.
"""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from importlib import resources
from pathlib import Path



class ManifestError(ValueError):
    """A manifest file is unreadable or malformed. ``str(err)`` names the file and the row.

    Its own type because the manifest comes before io/ in the stages (it imports nothing of
    ours but skeletons); ``contactprep.match`` re-raises it as io's InputError.
    """

    def __init__(self, path, problem):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

COLUMNS = ("kitml_id", "identifier", "amass_path", "split", "gtest", "known_missing")
SPLITS = ("train", "val", "test", "gtest")
# AMASS sub-datasets to try, in order, for each identifier (AMASS-Annotation-Unifier's rule).
FALLBACK_ORDER = {"kit": ("KIT", "CMU", "EKUT"), "cmu": ("CMU", "EKUT", "KIT")}
BUNDLED = "kitml_amass.tsv"


@dataclass(frozen=True)
class Entry:
    kitml_id: str       # 5 digits, e.g. "02489"
    identifier: str     # "kit" or "cmu": the AMASS sub-dataset to try first
    amass_path: str     # relative to the sub-dataset folder, e.g. "139/139_13_poses.npz"
    split: str          # "train", "val", "test" or "-" (in no TEMOS split)
    gtest: bool         # in TEMOS's "gtest" list (the test set of the published tables)
    known_missing: bool  # AMASS-Annotation-Unifier found no AMASS file for it

    @property
    def splits(self) -> tuple[str, ...]:
        """Every split this id belongs to (gtest is a subset of test)."""
        out = () if self.split == "-" else (self.split,)
        return out + (("gtest",) if self.gtest else ())

    def candidates(self) -> tuple[str, ...]:
        """Relative AMASS paths to try, in the fallback order."""
        return tuple(f"{sub}/{self.amass_path}" for sub in FALLBACK_ORDER[self.identifier])


def _parse(text: str, source: str) -> dict[str, Entry]:
    # (file line number, line) of the lines that are not blank or comments: errors name the
    # file's own line numbers
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), start=1)
             if ln.strip() and not ln.startswith("#")]
    if not lines:
        raise ManifestError(source, "manifest is empty")
    rows = [(n, row) for (n, _), row in zip(lines, csv.reader(
        io.StringIO("\n".join(ln for _, ln in lines)), delimiter="\t", quoting=csv.QUOTE_NONE))]
    header = tuple(rows[0][1])
    if header != COLUMNS:
        raise ManifestError(source, f"manifest header is {header}, expected {COLUMNS}")
    entries: dict[str, Entry] = {}
    for lineno, row in rows[1:]:
        if len(row) != len(COLUMNS):
            raise ManifestError(source, f"row {lineno}: {len(row)} columns, expected {len(COLUMNS)}")
        kid, ident, path, split, gtest, missing = row
        if not (len(kid) == 5 and kid.isdigit()):
            raise ManifestError(source, f"row {lineno}: id {kid!r} is not 5 digits")
        if ident not in FALLBACK_ORDER:
            raise ManifestError(source, f"row {lineno}: identifier {ident!r} is not 'kit' or 'cmu'")
        if split not in ("train", "val", "test", "-"):
            raise ManifestError(source, f"row {lineno}: split {split!r} is not train/val/test/-")
        if gtest not in ("0", "1") or missing not in ("0", "1"):
            raise ManifestError(source, f"row {lineno}: gtest/known_missing must be 0 or 1")
        if gtest == "1" and split != "test":  # gtest is a subset of test: else a test motion trains
            raise ManifestError(source, f"row {lineno}: id {kid} is in gtest but its split is "
                                        f"{split!r}, not 'test'")
        if kid in entries:
            raise ManifestError(source, f"row {lineno}: id {kid} appears twice")
        # Paths that would escape the AMASS root ("..", absolute) load here and are refused per
        # id by match (status amass_invalid), so one bad row does not stop a whole batch.
        entries[kid] = Entry(kid, ident, path, split, gtest == "1", missing == "1")
    return dict(sorted(entries.items()))  # id order, whatever the file's


def bundled_text(name: str) -> str:
    """A file of the package data (``data_manifest/``) as text.

    Installed, it is ``contactprep.data_manifest``; a source tree put on ``sys.path`` ahead
    of another install finds its own ``data_manifest/`` folder first.
    """
    own = Path(__file__).resolve().parent.parent / "data_manifest" / name
    if own.is_file():
        return own.read_text("utf-8")
    return resources.files("contactprep.data_manifest").joinpath(name).read_text("utf-8")


def load_manifest(path: str | Path | None = None) -> dict[str, Entry]:
    """Read a manifest: the bundled one when ``path`` is None. Returns id -> Entry, sorted."""
    if path is None:
        return _parse(bundled_text(BUNDLED), f"<bundled {BUNDLED}>")
    path = Path(path)
    try:
        text = path.read_text("utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ManifestError(path, f"cannot read manifest ({err})") from err
    return _parse(text, str(path))


def split_ids(manifest: dict[str, Entry], split: str) -> list[str]:
    """Sorted ids of one split (train, val, test or gtest)."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
    return sorted(k for k, e in manifest.items() if split in e.splits)
