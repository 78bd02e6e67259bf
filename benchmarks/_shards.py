"""Labelled shards of a synthetic universe, for the benchmark scripts beside this file:
``contactprep synth`` -> ``match`` -> ``label`` into ``root/u`` and ``root/shards``."""
from __future__ import annotations

from pathlib import Path


def make_shards(root: Path, n_motions: int, seed: int = 0) -> Path:
    """Make the universe (``n_motions``, ``seed``) under ``root / "u"``, match and label it;
    returns the shard folder ``root / "shards"``."""
    from contactprep import label, match, synth

    root = Path(root)
    synth.make_universe(root / "u", n_motions=n_motions, seed=seed, progress=False)
    records = match.match_all(root / "u" / "kitml", root / "u" / "amass", progress=False)
    label.label_all(records, root / "u" / "kitml", root / "u" / "amass", root / "u" / "body_models",
                    root / "shards", progress=False, quiet=True)
    return root / "shards"
