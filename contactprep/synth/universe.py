"""Writing the universe: the id choice, body models, AMASS, KIT-ML and the ground truth.

**Ids** come from the bundled manifest (:func:`choose_motions`): about 60/20/20 over TEMOS's
train/val/test splits (each split non-empty from 3 motions on), about 30% CMU-sourced (stored
under ``CMU/``, 120 fps), the others under ``KIT/`` at 100 fps except about one in ten KIT ids
stored only under ``EKUT/`` (found through the fallback order), and at least one path with a
space (``KIT/572/dance_waltz 01_poses.npz``). Each motion is generated from its own seed
``(seed, id)``; with faults, one extra id per fault is drawn after the clean ones, so the
clean motions are the same with and without them.

**KIT-ML files** hold the MMM joints of the same frames: forward kinematics of the AMASS poses
(with the heel vertices) mapped by TEMOS's SMPL-H -> MMM correspondence
(``skeletons.MMM_FROM_SMPL``), metres -> MMM units and z up -> y up
(``skeletons.smpl_to_mmm_mm``), with the AMASS frame count, as KIT-ML's files have it.

``truth/expected.json`` holds ``status`` (id -> what ``match`` reports with default options),
``kinds``, ``splits``, ``subdatasets``, ``fps``, ``genders``, ``faults`` (id -> fault),
``length_offsets``, ``label_errors`` and ``label_errors_header_only``.
"""
from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
from tqdm import tqdm

from contactprep.body import GENDERS, joints_and_heels
from contactprep.io import InputError, amass, atomic_output, kitml
from contactprep.io.amass import write_npz
from contactprep.manifest import load_manifest
from contactprep.skeletons import MMM_FROM_SMPL, MMM_JOINTS, SMPL_JOINTS, smpl_to_mmm_mm
from contactprep.synth.body_model import body_model_arrays, synthetic_model
from contactprep.synth.faults import (FAULT_EDITS, FAULT_STATUS, FAULTS, LENGTH_OFFSET,
                                      MotionFiles, fault_source)
from contactprep.synth.gaits import KINDS
from contactprep.synth.motion import generate
from contactprep.synth.texts import describe

SECONDS = {"walk": (3.0, 8.0), "walk_backwards": (3.0, 6.0), "run": (2.5, 5.0), "jump": (2.5, 4.0),
           "stand": (2.0, 5.0), "turn": (3.0, 5.0), "kick": (2.5, 4.5), "crouch": (3.5, 7.0)}
FPS = {"KIT": 100.0, "CMU": 120.0, "EKUT": 100.0}
GENDER_P = (("male", 0.45), ("female", 0.45), ("neutral", 0.10))
_N_TEXTS_P = ((1, 0.45), (2, 0.35), (3, 0.20))  # annotations per motion


class MotionCountError(ValueError):
    """A number of clean motions no universe can have (negative, 0 without the faults, or
    more of a split than the manifest holds); raised before anything is written."""


@dataclass
class Motion:
    """One motion of the universe, as :func:`choose_motions` picks it."""

    id: str                   # KIT-ML id
    entry: object             # its manifest entry (None for the not_in_manifest fault)
    split: str                # train / val / test ("-" outside the manifest)
    amass_rel: str            # AMASS path relative to amass/, e.g. "KIT/3/walk_01_poses.npz"
    fault: Optional[str] = None
    subdataset: str = ""      # KIT, CMU or EKUT
    fps: float = 0.0
    kind: str = ""            # one of KINDS
    seconds: float = 0.0
    gender: str = ""


def split_counts(n):
    """Motions per split, about 60/20/20 and each split non-empty from 3 motions on."""
    if n <= 0:
        return {"train": 0, "val": 0, "test": 0}
    val = max(1, round(0.2 * n)) if n >= 3 else 0
    test = max(1, round(0.2 * n)) if n >= 2 else 0
    return {"train": n - val - test, "val": val, "test": test}


def _clean_entries(manifest, usable, n_motions, rng) -> list:
    """Manifest entries of the clean motions: per split some CMU and the rest KIT, then a path
    with a space in place of one KIT pick."""
    chosen = []
    counts = split_counts(n_motions)
    n_cmus = {s: int(round(0.3 * c)) if c >= 2 else 0 for s, c in counts.items()}
    if n_motions >= 2 and not any(n_cmus.values()):
        n_cmus["test"] = 1   # always some CMU-sourced (120 fps) motion
    for split, count in counts.items():
        pool = [e for e in usable if e.split == split]
        cmu = sorted((e for e in pool if e.identifier == "cmu"), key=lambda e: e.kitml_id)
        kit = sorted((e for e in pool if e.identifier == "kit" and " " not in e.amass_path),
                     key=lambda e: e.kitml_id)
        n_cmu = min(len(cmu), n_cmus[split])
        if count - n_cmu > len(kit):
            raise MotionCountError(f"n_motions={n_motions} needs {count} {split} motions; the "
                                   f"manifest has {len(kit) + len(cmu)} usable ones")
        picks = [cmu[i] for i in rng.choice(len(cmu), n_cmu, replace=False)]
        picks += [kit[i] for i in rng.choice(len(kit), count - n_cmu, replace=False)]
        chosen += picks
    spaced = sorted(e.kitml_id for e in usable if " " in e.amass_path)
    if chosen and spaced:
        # A path with a space ("572/dance_waltz 01_poses.npz") replaces the first KIT pick.
        space = manifest[spaced[int(rng.integers(len(spaced)))]]
        i = next((k for k, e in enumerate(chosen)
                  if e.identifier == "kit" and e.split == space.split), 0)
        chosen[i] = space
    return chosen


def _clean_motions(chosen, rng) -> list:
    """The clean motions of ``chosen`` entries, about one KIT id in ten stored under EKUT/."""
    kit_ids = [k for k, e in enumerate(chosen) if e.identifier == "kit" and " " not in e.amass_path]
    n_ekut = max(1, len(kit_ids) // 10) if len(chosen) >= 5 and kit_ids else 0
    ekut = set(rng.choice(kit_ids, n_ekut, replace=False).tolist()) if n_ekut else set()
    motions = []
    for k, e in enumerate(chosen):
        rel = e.candidates()[0]
        if k in ekut:  # found only through the fallback order (kit: KIT, CMU, EKUT)
            rel = f"EKUT/{e.amass_path}"
        motions.append(Motion(e.kitml_id, e, e.split, rel))
    return motions


def _fault_motions(manifest, usable, taken, rng) -> list:
    """One motion per fault, from KIT entries not ``taken``."""
    rest = sorted((e for e in usable if e.kitml_id not in taken and e.identifier == "kit"),
                  key=lambda e: e.kitml_id)
    picks = rng.choice(len(rest), len(FAULTS), replace=False)
    return [Motion(*fault_source(fault, rest[i], manifest), fault=fault)
            for fault, i in zip(FAULTS, picks)]


def choose_motions(manifest, n_motions, seed, with_faults=False) -> list:
    """Deterministic choice of ids, sub-datasets, kinds, genders and durations.

    Returns a list of :class:`Motion` sorted by id: ``n_motions`` clean ones spread over the
    TEMOS splits (CMU-sourced ones at 120 fps, some KIT ones stored under the EKUT fallback,
    at least one path with a space) and, with faults, one extra id per entry of FAULTS.
    """
    rng = np.random.default_rng([int(seed), 7])
    usable = [e for e in manifest.values()
              if not e.known_missing and e.split in ("train", "val", "test")]
    motions = _clean_motions(_clean_entries(manifest, usable, n_motions, rng), rng)
    if with_faults:  # their own generator: the clean motions' draws below stay as without them
        motions += _fault_motions(manifest, usable, {m.id for m in motions},
                                  np.random.default_rng([int(seed), 7, 1]))
    kinds = [KINDS[i] for i in rng.permutation(len(KINDS))]
    for k, m in enumerate(motions):
        m.subdataset = m.amass_rel.split("/", 1)[0]
        m.fps = FPS[m.subdataset]
        m.kind = kinds[k % len(kinds)]
        lo, hi = SECONDS[m.kind]
        m.seconds = float(np.round(rng.uniform(lo, hi), 2))
        m.gender = GENDER_P[int(rng.choice(3, p=[p for _, p in GENDER_P]))][0]
    return sorted(motions, key=lambda m: m.id)


def mmm_from_fk(joints, heels) -> np.ndarray:
    """MMM joints ``(T, 21, 3)`` float32 (MMM units, y up) from SMPL-H joints ``(T, 22, 3)``
    and heel vertices ``(T, 2, 3)`` (metres, z up), by TEMOS's correspondence."""
    src = np.concatenate([np.asarray(joints, dtype=np.float64),
                          np.asarray(heels, dtype=np.float64)], axis=1)
    names = list(SMPL_JOINTS) + ["left_heel", "right_heel"]
    idx = [names.index(MMM_FROM_SMPL[j]) for j in MMM_JOINTS]
    return smpl_to_mmm_mm(src[:, idx]).astype(np.float32)


def _meta(m: Motion, n_texts) -> dict:
    """The KIT-ML meta of a motion, its source ids derived from its AMASS path."""
    ident = m.entry.identifier if m.entry is not None else "kit"
    stem = Path(m.amass_rel).name.replace("_poses.npz", "")
    subject = Path(m.amass_rel).parent.name
    digits = "".join(ch for ch in stem if ch.isdigit()) or "1"
    motion_id = int(subject) if subject.isdigit() else 1000 + int(m.id) % 1000
    return {"nb_annotations": n_texts,
            "source": {"database": {"identifier": ident, "motion_id": motion_id,
                                    "motion_file_id": int(digits[-6:])}},
            "synthetic": True}


def _motion_files(m: Motion, seed: int, models: dict):
    """Generate one motion: its files (before any fault) and its ground-truth contacts."""
    rng = np.random.default_rng([int(seed), int(m.id), 11])
    model = models[m.gender]
    poses, trans, betas, contacts, info = generate(m.kind, m.fps, m.seconds, rng, model, None)
    joints, heels = joints_and_heels(model, poses, trans, betas)
    n_texts = int(rng.choice([n for n, _ in _N_TEXTS_P], p=[p for _, p in _N_TEXTS_P]))
    texts = describe(m.kind, info, m.gender, rng, n_texts)
    return MotionFiles(poses, trans, betas, mmm_from_fk(joints, heels), texts,
                       _meta(m, len(texts))), contacts


def _write_motion(out: Path, m: Motion, seed: int, models: dict) -> dict:
    """Generate and write one motion (with its fault); returns ``frames``, ``seconds`` and
    whether an AMASS file was written (``amass``)."""
    files, contacts = _motion_files(m, seed, models)
    if m.fault:
        FAULT_EDITS[m.fault](files)
    amass_path = out / "amass" / m.amass_rel
    if files.write_amass:
        amass.write_sequence(amass_path, files.poses, files.trans, files.betas, m.gender, m.fps)
        if files.truncate_amass:
            size = amass_path.stat().st_size
            with open(amass_path, "r+b") as fh:
                fh.truncate(size // 2)
    kitml.write_motion(out / "kitml", m.id, files.mmm, files.texts, files.meta)
    write_npz(out / "truth" / f"{m.id}.npz",
              {"contacts": contacts, "kind": np.array(m.kind), "fps": np.array(m.fps),
               "amass_path": np.array(m.amass_rel)})
    n = len(files.poses)
    return {"frames": n, "seconds": n / m.fps, "amass": files.write_amass}


def _write_json(path: Path, data) -> None:
    with atomic_output(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=1, sort_keys=True)
        fh.write("\n")


def _write_body_models(out: Path, seed: int) -> dict:
    """Write the three synthetic SMPL-H models; returns them in memory, by gender."""
    models = {}
    for g in GENDERS:
        arrays = body_model_arrays(g, seed)
        write_npz(out / "body_models" / "smplh" / g / "model.npz", arrays, compressed=True)
        models[g] = synthetic_model(g, seed, arrays)
    return models


def _expected(motions, written, status, seed, n_motions, with_faults) -> dict:
    """The contents of ``truth/expected.json``: what each later stage must report."""
    return {
        "status": status,
        "kinds": {m.id: m.kind for m in motions},
        "splits": {m.id: m.split for m in motions},
        "subdatasets": {m.id: m.subdataset if written[m.id]["amass"] else None for m in motions},
        "fps": {m.id: m.fps for m in motions},
        "genders": {m.id: m.gender for m in motions},
        "faults": {m.id: m.fault for m in motions if m.fault},
        "length_offsets": {m.id: LENGTH_OFFSET for m in motions if m.fault == "length_mismatch"},
        # Ids `match` reports as matched but labelling must fail: none with match's default
        # value check (NaN poses are caught there as amass_invalid); with `match
        # --header-only` the NaN-pose id is matched and the labeller must report the error.
        "label_errors": [],
        "label_errors_header_only": sorted(m.id for m in motions if m.fault == "nan_poses"),
        "seed": int(seed), "n_motions": int(n_motions), "with_faults": bool(with_faults),
    }


_FOLDERS = ("body_models", "amass", "kitml", "truth")  # what synth writes, all of it


def _prepare_out(out: Path) -> Path:
    """The folder to write into, a previous universe in it removed: written over, its files
    of other ids would stay beside the new ones (match would find both, expected.json only
    the new). Only synth's own folders are removed, and only where the folder is synth's
    (truth/expected.json, or nothing but synth's folders); else InputError."""
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    if not out.is_dir():
        return out
    others = sorted(p.name for p in out.iterdir() if p.name not in _FOLDERS)
    if others and not (out / "truth" / "expected.json").is_file():
        raise InputError(out, f"folder is not empty (e.g. {others[0]}) and holds no synthetic "
                              f"universe (truth/expected.json); choose another --out")
    for name in _FOLDERS:
        if (out / name).is_symlink():  # never write synthetic files into a linked real folder
            raise InputError(out / name, "is a link; synth writes its own folders: choose "
                                         "another --out")
        if (out / name).is_dir():
            shutil.rmtree(out / name)
    return out


def make_universe(out_dir, n_motions: int = 24, seed: int = 0, with_faults: bool = False,
                  progress: bool = True) -> dict:
    """Write a synthetic KIT-ML + AMASS + SMPL-H universe under ``out_dir`` (see the package
    docstring).

    ``n_motions`` clean motions (matched by ``contactprep match``), plus one motion per fault
    in FAULTS when ``with_faults`` (0 clean motions only with the faults). Same arguments -> the
    same data: every file synth writes itself is byte-identical, the AMASS npz
    (``io.amass.write_sequence``) equal array by array. A previous universe in ``out_dir`` is
    replaced; a non-empty folder that holds none is refused (InputError); a count no universe
    can have (MotionCountError) is refused before anything there is touched. Returns a summary
    dict: ``out``, ``n_motions``, ``n_faults``, ``ids``, ``frames`` (AMASS frames written),
    ``seconds``, ``status_counts`` (what match will report), ``elapsed_s``.
    """
    if n_motions < 0:
        raise MotionCountError(f"n_motions must be >= 0, got {n_motions}")
    if n_motions == 0 and not with_faults:  # 0 is only for a universe of the faults alone
        raise MotionCountError("0 clean motions without the faults (--with-faults) make an "
                               "empty universe")
    if seed < 0:  # numpy's seed sequences take non-negative entropy only
        raise ValueError(f"seed must be >= 0, got {seed}")
    start = time.perf_counter()
    motions = choose_motions(load_manifest(), n_motions, seed, with_faults)  # may refuse
    out = _prepare_out(Path(out_dir))
    models = _write_body_models(out, seed)
    for sub in FPS:
        (out / "amass" / sub).mkdir(parents=True, exist_ok=True)
    show = progress and sys.stderr.isatty()
    written = {m.id: _write_motion(out, m, seed, models)
               for m in tqdm(motions, desc="synth", unit="motion", disable=not show)}
    status = {m.id: FAULT_STATUS[m.fault] if m.fault else "matched" for m in motions}
    _write_json(out / "truth" / "expected.json",
                _expected(motions, written, status, seed, n_motions, with_faults))
    counts: dict = {}
    for s in status.values():
        counts[s] = counts.get(s, 0) + 1
    frames, seconds = 0, 0.0
    for rec in written.values():
        if rec["amass"]:
            frames += rec["frames"]
            seconds += rec["seconds"]
    return {"out": str(out), "n_motions": int(n_motions),
            "n_faults": sum(1 for m in motions if m.fault),
            "ids": [m.id for m in motions], "frames": frames, "seconds": seconds,
            "status_counts": counts, "elapsed_s": time.perf_counter() - start}
