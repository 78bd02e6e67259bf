"""What the training sweeps beside this file share: labelled shards of a synthetic universe
(``contactprep synth`` -> ``match`` -> ``label`` into ``root/u`` and ``root/shards``) and
their common command-line options."""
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


def add_sweep_options(ap, *, motions: int, quick: str) -> None:
    """--seeds, --motions, --epochs, --workers and --quick (whose help says what it runs)."""
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--motions", type=int, default=motions)
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help=quick)


def contact_speed_ratio(speeds, probs, threshold=0.5) -> float:
    """Generated foot speed on predicted contact over the speed elsewhere, pooled over motions:
    lists of (T_i, 4) foot speeds and (T_i, 4) contact probabilities (FOOT_JOINTS order) ->
    mean speed where p >= ``threshold`` / mean where not; nan where either side is empty."""
    import numpy as np

    s, on = np.concatenate(speeds), np.concatenate(probs) >= threshold
    return float("nan") if not on.any() or on.all() else float(s[on].mean() / s[~on].mean())
