"""Evaluation of a checkpoint or of a folder of samples: the evaluation set (KIT-ML joints at
100 Hz, every description, the contact labels) read from shards, the samples drawn as TEMOS
draws them, their scores (``metrics``), and the tables: ``metrics.md`` and ``metrics.json``
beside each other, and two of them side by side (``compare_tables``).

The formulas, the protocols and the sampling rows are ``contactprep.metrics``'; the names are
re-exported here, so ``evaluate.compute_metrics`` is ``metrics.compute_metrics``.
"""
from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from . import cleanup
from . import features as feat
from .data import open_records
from .io import InputError, atomic_output
from .io.kitml import KITML_FPS
from .metrics import (CWV_CHANNELS, CWV_COLUMNS, CWV_REPORT_FACTOR, DEFAULT_PROTOCOL, METRIC_COLUMNS,
                      METRIC_KEYS, PROTOCOL_LABELS, PROTOCOLS, PROTOCOLS_BY_NAME, Protocol,
                      aggregate_stats, compute_metrics, contact_weighted_velocity,
                      contact_weighted_velocity_per_sequence, cwv_report_units, description_index,
                      foot_speeds, get_protocol, protocol_results, score_samples, sequence_stats)
from .skeletons import MM_PER_METRE, MMM_JOINTS, MODEL_FPS


def record_has_labels(record) -> bool:
    """Whether a shard record carries usable contact labels (present, one row per frame,
    not discarded by the labeller)."""
    c = getattr(record, "contacts", None)
    if c is None:
        return False
    c = np.asarray(c)
    attrs = getattr(record, "attrs", {}) or {}
    return (c.ndim == 2 and c.shape[1] == 4 and c.shape[0] == len(record.mmm_joints)
            and c.shape[0] > 0 and not bool(attrs.get("discard", False)))


def record_in_split(record, split: str, manifest=None) -> bool:
    """split 'train' | 'val' | 'test' by ``attrs['split']`` (else the manifest's, as
    ``data.record_split``); 'gtest' by ``attrs['gtest']`` (else the manifest's)."""
    from .data import record_split

    attrs = getattr(record, "attrs", None) or {}
    if split == "gtest":
        if "gtest" in attrs:
            return bool(attrs["gtest"])
        if manifest is None:
            from .manifest import load_manifest
            manifest = load_manifest()
        entry = manifest.get(str(record.id))
        return bool(entry is not None and entry.gtest)
    return record_split(record, manifest) == split


def record_step(record) -> int:
    """Subsampling step of a record's MMM joints to the model's 12.5 fps. The joints in the
    shards are KIT-ML frames (100 Hz, ``attrs['kitml_fps']`` if given): step 8."""
    attrs = getattr(record, "attrs", {}) or {}
    return feat.subsample_step(attrs.get("kitml_fps") or KITML_FPS, MODEL_FPS)


def load_eval_set(records: Mapping, split: str = "gtest", max_frames: int | None = None,
                  labelled_only: bool = False) -> dict:
    """The evaluation set from any Mapping id -> record (ShardSet or in-memory).

    Returns {"ids" (sorted), "texts" (every description of each id), "joints" (list of
    (T_i, 21, 3) float32 KIT-ML joints, mm, 100 Hz), "contacts" (list of (T_i, 4) uint8 at
    100 Hz, or None), "steps" (KIT-ML frames per model frame, 8), "skipped": {reason: count}}.
    Motions of fewer than 2 model frames or without descriptions are skipped; with
    ``labelled_only`` also those without contact labels (the report's Tables 2-3 are on the
    labelled test motions only, APE/AVE included). ``max_frames``: at most this many model
    frames per motion.
    """
    ids, texts, joints, contacts, steps = [], [], [], [], []
    skipped = {"no_text": 0, "too_short": 0}
    if labelled_only:
        skipped["unlabelled"] = 0
    # A ShardSet answers splits from its index without opening shards.
    fast = callable(getattr(records, "split", None)) and hasattr(records, "index")
    manifest = None
    for rid in sorted(records.split(split) if fast else records):
        rec = records[rid]
        if not fast:
            attrs = getattr(rec, "attrs", None) or {}
            needs = "gtest" not in attrs if split == "gtest" else not attrs.get("split")
            if needs and manifest is None:  # read the bundled manifest once, only if needed
                from .manifest import load_manifest
                manifest = load_manifest()
            if not record_in_split(rec, split, manifest):
                continue
        rec_texts = [t for t in (getattr(rec, "texts", None) or []) if isinstance(t, str) and t.strip()]
        if not rec_texts:
            skipped["no_text"] += 1
            continue
        step = record_step(rec)
        j = np.asarray(rec.mmm_joints, dtype=np.float32)
        if max_frames is not None:
            j = j[: max_frames * step]
        if len(j[::step]) < 2:
            skipped["too_short"] += 1
            continue
        c = None
        if record_has_labels(rec):
            c = np.asarray(rec.contacts, dtype=np.uint8)[: len(j)]
        elif labelled_only:
            skipped["unlabelled"] += 1
            continue
        ids.append(str(rid))
        texts.append(rec_texts)
        joints.append(j)
        contacts.append(c)
        steps.append(step)
    return {"ids": ids, "texts": texts, "joints": joints, "contacts": contacts, "steps": steps,
            "skipped": skipped}


# --------------------------------------------------------------------------- sampling a split

def sample_joints(model, texts, lengths, *, fact=1.0, mean=False, generator=None, noise=None):
    """One call of the model: -> (joints (B, T, 21, 3) float64 mm y up, contact
    probabilities (B, T, 4) or None). Uses ``model.sample``; ``noise`` (B, D) is passed on
    only when given."""
    extra = {} if noise is None else {"noise": noise}
    with torch.no_grad():
        feats, logits = model.sample(list(texts), [int(n) for n in lengths], fact=fact, mean=mean,
                                     generator=generator, **extra)
    joints = feat.features_to_joints(feats.detach().to("cpu", torch.float64))
    probs = None if logits is None else torch.sigmoid(logits.detach().float().cpu())
    return joints, probs


def sample_noise(n_seq: int, dim: int, samples: int, seed: int) -> list[torch.Tensor]:
    """Latent noise per sample k: (n_seq, dim) standard normal, row i for sequence i, from
    a CPU generator seeded by (seed, k). So sample k of a text depends on the seed, k and the
    text's place in the evaluation set only, not on --batch-size or --samples: row (i)'s noise
    is the same whatever N rows (ii)/(iii) use (and its description too: ``sample_split``)."""
    out = []
    for k in range(samples):
        g = torch.Generator().manual_seed(int(seed) * 1_000_003 + k)
        out.append(torch.randn(n_seq, dim, generator=g))
    return out


def sample_split(model, eval_set: dict, *, split="gtest", samples=10, fact=1.0, mean=False,
                 batch_size=32, seed=0, device="cpu", progress=True, description="temos",
                 clean_feet=False) -> dict:
    """Generate TEMOS-format samples of every motion of ``eval_set`` (``load_eval_set``).

    Sample k of a motion has the motion's length at the model's 12.5 fps (ceil(T / 8)), the
    description ``description_index`` picks ("temos") or the first ("first"), and noise from
    ``sample_noise`` (models without ``cfg.latent_dim`` draw from one generator seeded with
    ``seed``); its 12.5 fps joints, with ``clean_feet`` first cleaned with its own predicted
    contacts (``clean_many_with_contacts``, all drawn motions at once: ``clean_feet`` True or
    "pin", or "fit"), are upsampled to 100 Hz with TEMOS's blend. Returns {"samples": {id: [N
    (T', 21, 3) float32]}, "mean":
    {id: array} or None, "texts": {id: [N texts]}, "single": {id: array} or None,
    "single_texts": {id: text} or None}, T' = (ceil(T / 8) - 1) * 8 + 1.

    Row (i) is TEMOS's one-sample run (``sample.py`` with one sample: sample 0's noise, but
    the description its own draw picks, ``description_index`` with N = 1). Where that is
    sample 0's description for every motion, "single" is None and row (i) is sample 0;
    else "single" holds the one-sample run, drawn again (one more pass) with sample 0's noise.
    """
    from tqdm import tqdm

    from .runtime import resolve_device

    if samples < 1:
        raise ValueError("samples must be >= 1")
    method = clean_method(clean_feet)
    ids = eval_set["ids"]
    n_seq = len(ids)
    if n_seq == 0:
        raise ValueError("the evaluation set is empty")
    frames = [len(j[::s]) for j, s in zip(eval_set["joints"], eval_set["steps"])]
    order = np.argsort(frames, kind="stable")
    batches = [order[i: i + batch_size] for i in range(0, n_seq, batch_size)]
    device = resolve_device(str(device))
    gen = torch.Generator(device=device).manual_seed(int(seed))
    dim = getattr(getattr(model, "cfg", None), "latent_dim", None)
    noise = sample_noise(n_seq, dim, samples, seed) if dim else None

    def text(i, k, n_samples=samples):
        ts = eval_set["texts"][i]
        if description == "first":
            return ts[0]
        return ts[description_index(split, len(ts), k, n_samples, i)]

    # TEMOS's row (i) comes from its own one-sample run: a motion's description may differ.
    redraw = [i for i in range(n_seq) if text(i, 0, 1) != text(i, 0)]

    # (the mean row too: TEMOS samples the mean as a one-sample run)
    bar = tqdm(total=len(batches) * (samples + int(mean) + int(bool(redraw))), desc="sample",
               unit="batch", disable=not progress or not sys.stderr.isatty())

    def run(k, n_samples=samples):  # k None: the distribution mean
        out = {}  # id -> (12.5 fps joints, contact probabilities or None)
        for idx in batches:
            eps = None if (k is None or noise is None) else noise[k][torch.as_tensor(idx)]
            joints, probs = sample_joints(model, [text(i, k or 0, 1 if k is None else n_samples)
                                                  for i in idx],
                                          [frames[i] for i in idx], fact=fact, mean=k is None,
                                          generator=gen, noise=eps)
            for b, i in enumerate(idx):
                out[ids[i]] = (joints[b, : frames[i]].numpy().astype(np.float32),
                               None if probs is None else probs[b, : frames[i]].numpy())
            bar.update(1)
        return out

    drawn = [run(k) for k in range(samples)]
    if mean:
        drawn.append(run(None))
    # The whole one-sample run, in the same batches, so it is the --samples 1 run bit for bit.
    if redraw:
        drawn.append(run(0, 1))
    bar.close()
    if method:  # every drawn motion at once: the fit solves many motions together
        keys = [(n, kid) for n, run_ in enumerate(drawn) for kid in run_]
        cleaned = clean_many_with_contacts([drawn[n][kid][0] for n, kid in keys],
                                           [drawn[n][kid][1] for n, kid in keys], method)
        for (n, kid), j in zip(keys, cleaned):
            drawn[n][kid] = (j, None)
    steps = dict(zip(ids, eval_set["steps"]))
    drawn = [{kid: feat.upsample(j, MODEL_FPS, MODEL_FPS * steps[kid]).astype(np.float32)
              for kid, (j, _) in run_.items()} for run_ in drawn]
    per_k = drawn[:samples]
    mean_set = drawn[samples] if mean else None
    single = drawn[-1] if redraw else None
    return {"samples": {kid: [p[kid] for p in per_k] for kid in ids}, "mean": mean_set,
            "texts": {kid: [text(i, k) for k in range(samples)] for i, kid in enumerate(ids)},
            "single": single,
            "single_texts": {ids[i]: text(i, 0, 1) for i in redraw} if redraw else None}


# The clean-ups ``clean_feet`` may name: "pin" (``cleanup.clean_feet``, True means it) and
# "fit" (``footfit.fit_clean_many``: slower, less sliding where a model steps).
CLEAN_METHODS = ("pin", "fit")


def clean_method(clean_feet):
    """A ``clean_feet`` argument (False/None/0: none, True/1: "pin", or a name of
    CLEAN_METHODS) -> None or the method's name; ValueError for anything else."""
    if isinstance(clean_feet, str):
        if clean_feet in CLEAN_METHODS:
            return clean_feet
    elif clean_feet is None or isinstance(clean_feet, (bool, np.bool_, int, np.integer)):
        return "pin" if clean_feet else None
    raise ValueError(f"clean_feet must be True, False or one of {', '.join(CLEAN_METHODS)}; "
                     f"got {clean_feet!r}")


def clean_settings(clean_feet) -> dict:
    """What a run records of its clean-up: ``clean_feet`` (bool), and ``clean_feet_method``
    where it cleaned (``clean_method``'s name)."""
    method = clean_method(clean_feet)
    return {"clean_feet": method is not None, **({"clean_feet_method": method} if method else {})}


def clean_many_with_contacts(joints, contact_probs, method="pin") -> list:
    """The clean-up ``method`` ("pin": ``cleanup.clean_feet``; "fit":
    ``footfit.fit_clean_many``, which solves many motions together) of
    generated motions (lists of (n_i, 21, 3) and their (n_i, 4) predicted contacts); a model
    without a contact head (plain TEMOS) has none to clean with."""
    if any(p is None for p in contact_probs):
        raise ValueError("clean-feet needs the model's predicted contacts, and this checkpoint "
                         "has no contact head (trained with --contact-weight 0)")
    if clean_method(method) == "fit":
        from . import footfit

        return footfit.fit_clean_many(joints, contact_probs)
    return [cleanup.clean_feet(j, p) for j, p in zip(joints, contact_probs)]


def _eval_references(eval_set: dict) -> tuple[dict, dict]:
    return (dict(zip(eval_set["ids"], eval_set["joints"])),
            dict(zip(eval_set["ids"], eval_set["contacts"])))


def evaluate_model(model, eval_set: dict, *, split="gtest", samples=10, fact=1.0, mean=False,
                   batch_size=32, seed=0, device="cpu", progress=True, protocol=DEFAULT_PROTOCOL,
                   clean_feet=False) -> dict:
    """``sample_split`` then ``score_samples``: the rows for ``model`` on ``eval_set``.
    Returns ``score_samples``'s dict plus "skipped" and "texts" (the descriptions used)."""
    proto = get_protocol(protocol)
    drawn = sample_split(model, eval_set, split=split, samples=samples, fact=fact, mean=mean,
                         batch_size=batch_size, seed=seed, device=device, progress=progress,
                         description=proto.description, clean_feet=clean_feet)
    refs, cons = _eval_references(eval_set)
    res = score_samples(drawn["samples"], refs, cons, protocol=proto, mean=drawn["mean"],
                        single=drawn["single"], step=eval_set["steps"][0])
    res["skipped"] = dict(eval_set.get("skipped", {}))
    res["texts"] = drawn["texts"]
    if drawn["single_texts"]:
        res["single_texts"] = drawn["single_texts"]
    return res


def _open_records(shards):
    """(records, what to call them in an error)."""
    is_path = isinstance(shards, (str, os.PathLike))
    return open_records(shards), (str(shards) if is_path else "<in-memory records>")


def load_split_model(checkpoint, shards, *, split="gtest", device="cpu", max_frames=None,
                     labelled_only=False):
    """(model, checkpoint dict, eval set, shards description) for a split of shards; the
    evaluation set is checked first: an empty one is a mistake to report before loading."""
    from .model.checkpoint import load_checkpoint
    from .runtime import resolve_device

    records, shards_desc = _open_records(shards)
    eval_set = load_eval_set(records, split, max_frames=max_frames, labelled_only=labelled_only)
    if not eval_set["ids"]:
        left = ", ".join(f"{k} {v}" for k, v in eval_set["skipped"].items() if v) or "none"
        what = f"{split!r} motions with contact labels" if labelled_only else f"{split!r} motions"
        raise InputError(shards_desc, f"no usable {what} to evaluate (left out: {left}); "
                                      f"is it the right --split?")
    model, ckpt = load_checkpoint(checkpoint, device=resolve_device(str(device)))
    if hasattr(model, "eval"):
        model.eval()
    return model, ckpt, eval_set, shards_desc


def _protocol_config(proto: Protocol) -> dict:
    d = asdict(proto)
    d["heading_joints"] = [MMM_JOINTS[i] for i in proto.heading_joints]
    return d


def evaluate_checkpoint(checkpoint, shards, *, split="gtest", samples=10, fact=1.0, mean=False,
                        batch_size=32, seed=0, device="cpu", progress=True, max_frames=None,
                        labelled_only=False, protocol=DEFAULT_PROTOCOL, clean_feet=False) -> dict:
    """Evaluate a checkpoint on shards (a directory or any Mapping of records). Returns the
    full result: rows, counts, ids, the checkpoint path and the configuration (the protocol
    included). ``labelled_only``: only motions with contact labels (the report's Tables 2-3);
    ``protocol``: "temos" (default) or "contactprep" (module docstring); ``clean_feet``: score
    the motions after a clean-up with their own predicted contacts (True or "pin":
    ``cleanup.clean_feet``; "fit": ``footfit.fit_clean``)."""
    proto = get_protocol(protocol)
    model, ckpt, eval_set, shards_desc = load_split_model(
        checkpoint, shards, split=split, device=device, max_frames=max_frames,
        labelled_only=labelled_only)
    res = evaluate_model(model, eval_set, split=split, samples=samples, fact=fact, mean=mean,
                         batch_size=batch_size, seed=seed, device=device, progress=progress,
                         protocol=proto, clean_feet=clean_feet)
    res["checkpoint"] = str(Path(checkpoint).resolve())
    res["shards"] = shards_desc
    res["configuration"] = {
        "protocol": proto.name, "protocol_settings": _protocol_config(proto),
        "split": split, "samples": samples, "fact": fact, "mean": mean, "batch_size": batch_size,
        "seed": seed, "device": str(device), "fps": MODEL_FPS, "units": "m, m/s",
        "labelled_only": bool(labelled_only), **clean_settings(clean_feet),
        "feature_layout": feat.FEATURE_LAYOUT, "cwv_columns": list(CWV_COLUMNS),
        "model_config": _jsonable(ckpt.get("config", {})),
        "checkpoint_epoch": _jsonable(ckpt.get("epoch")), "checkpoint_step": _jsonable(ckpt.get("step")),
    }
    return res


# --------------------------------------------------------------------------- sample folders

def split_keyids(split: str, ids_file=None, manifest=None) -> list[str]:
    """The ids of a split in TEMOS's order (its kit-splits files are sorted): from
    ``ids_file`` (one id per line, e.g. a TEMOS kit-splits file) when given, else the
    bundled manifest's (or ``manifest``'s)."""
    if ids_file is not None:
        p = Path(ids_file)
        try:
            ids = [ln.strip() for ln in p.read_text(encoding="utf-8").splitlines() if ln.strip()]
        except (OSError, UnicodeDecodeError) as err:
            raise InputError(p, f"cannot read the id list ({err})") from None
        if not ids:
            raise InputError(p, "the id list is empty")
        return ids
    from .manifest import load_manifest, split_ids

    return split_ids(manifest if manifest is not None else load_manifest(), split)


def evaluate_motions(motions, kitml, *, split="gtest", ids_file=None, shards=None,
                     protocol=DEFAULT_PROTOCOL, manifest=None, labelled_only=False) -> dict:
    """Score sample folders in TEMOS's format (``io.temos_samples``) against KIT-ML.

    motions: one folder or a list of at most two, one per layout: ``<id>.npy`` (one sample:
    row (i)) and/or ``<id>_<k>.npy`` (N samples: rows (ii) and (iii), and (i) from k = 0 when
    no one-sample folder is given). The references are the KIT-ML joints
    (``<kitml>/<id>_fke.csv``, 100 Hz) of every id of the split (or of ``ids_file``); CWV on
    the ids that ``shards`` holds with labels; ``labelled_only`` (needs ``shards``): only
    those ids, APE/AVE included (the report's Tables 2-3). A missing or bad file is an
    InputError naming it. Returns the rows as ``score_samples`` does, with "configuration"
    and "motions"."""
    from .io.kitml import paths, read_fke
    from .io.temos_samples import read_sample_folder

    proto = get_protocol(protocol)
    folders = [motions] if isinstance(motions, (str, os.PathLike)) else list(motions)
    if not 1 <= len(folders) <= 2:
        raise ValueError("give one or two sample folders (one per layout)")
    keyids = split_keyids(split, ids_file, manifest)
    records = None
    if shards is not None:
        records, shards_desc = _open_records(shards)
    if labelled_only:
        if records is None:
            raise ValueError("labelled_only needs the shards (their contact labels)")
        keyids = [kid for kid in keyids if kid in records and record_has_labels(records[kid])]
        if not keyids:
            raise InputError(shards_desc, f"none of the {split!r} ids has contact labels here")
    layouts = {}
    for folder in folders:
        n, sets = read_sample_folder(folder, keyids)
        kind = "single" if n == 0 else "multi"
        if kind in layouts:
            raise InputError(folder, f"a second {kind}-sample folder (the first: {layouts[kind][0]})")
        layouts[kind] = (str(folder), sets)
    refs = {kid: read_fke(paths(kitml, kid)[0]) for kid in keyids}
    contacts, step = {}, feat.subsample_step(KITML_FPS, MODEL_FPS)
    if records is not None:
        for kid in keyids:
            rec = records.get(kid)
            if rec is not None and record_has_labels(rec):
                if len(rec.contacts) != len(refs[kid]):
                    raise InputError(paths(kitml, kid)[0], f"{len(refs[kid])} frames, but the "
                                     f"shards' labels of {kid} have {len(rec.contacts)}")
                contacts[kid] = np.asarray(rec.contacts, dtype=np.uint8)
                step = record_step(rec)
    single = layouts.get("single", (None, None))[1]
    multi = layouts.get("multi", (None, None))[1]
    res = score_samples(multi, refs, contacts, protocol=proto,
                        single={k: v[0] for k, v in single.items()} if single else None, step=step)
    res["motions"] = {kind: path for kind, (path, _) in layouts.items()}
    res["configuration"] = {
        "protocol": proto.name, "protocol_settings": _protocol_config(proto), "split": split,
        "ids_file": None if ids_file is None else str(ids_file), "samples": res["n_samples"],
        "kitml": str(kitml), "shards": None if shards is None else str(shards),
        "labelled_only": bool(labelled_only), "units": "m, m/s", "cwv_columns": list(CWV_COLUMNS),
    }
    return res


def _jsonable(x):
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, torch.Tensor):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    return str(x)


# --------------------------------------------------------------------------- tables and files

def _fmt(x, digits):
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def markdown_tables(res: Mapping) -> str:
    """The report's layout: an APE block, an AVE block and (when labels exist) a CWV block,
    rows (i)/(ii)/(iii)[/mean]. Metres and metres per second."""
    rows = [p for p in PROTOCOLS if p in res]
    lines = []
    cfg = res.get("configuration") or {}
    if cfg:
        source = (f"Checkpoint `{res['checkpoint']}`" if res.get("checkpoint")
                  else "Samples " + ", ".join(f"`{v}`" for v in (res.get("motions") or {}).values()))
        lines += [f"{source}: {res.get('n_sequences')} {cfg.get('split')} sequences, "
                  f"{cfg.get('samples')} sample(s) per text"
                  + (f", fact {cfg.get('fact')}, seed {cfg.get('seed')}" if "seed" in cfg else "")
                  + f"; protocol {cfg.get('protocol', DEFAULT_PROTOCOL)}"
                  + (", feet cleaned" if cfg.get("clean_feet") else "")
                  + (" (fitted)" if cfg.get("clean_feet_method") == "fit" else "") + ".", ""]
    for block, title in (("APE", "Average Positional Error (m)"), ("AVE", "Average Variance Error (m)")):
        keys = [f"{block}_root", f"{block}_traj", f"{block}_mean_pose", f"{block}_mean_joints"]
        lines += [f"| {title} | " + " | ".join(METRIC_COLUMNS) + " |",
                  "|---|" + "---:|" * 4]
        lines += [f"| {PROTOCOL_LABELS[p]} | " + " | ".join(_fmt(res[p][k], 3) for k in keys) + " |"
                  for p in rows]
        lines.append("")
    n_cwv = res.get("n_cwv")
    if any(res[p].get("CWV") is not None for p in rows):
        lines += ["| Contact Weighted Velocity (m/s) | " + " | ".join(CWV_COLUMNS) + " |",
                  "|---|" + "---:|" * 4]
        for p in rows:
            c = res[p].get("CWV") or [None] * 4
            lines.append(f"| {PROTOCOL_LABELS[p]} | " + " | ".join(_fmt(v, 4) for v in c) + " |")
        lines.append("")
        lines.append(f"CWV on {n_cwv} of {res.get('n_sequences')} sequences that have contact labels, "
                     f"in m/s at 12.5 fps; the report's Tables 2-3 print rows (i)/(ii) in MMM mm "
                     f"per 12.5 fps frame (x {CWV_REPORT_FACTOR:g}) and row (iii) 1000 times "
                     f"smaller (x {CWV_REPORT_FACTOR / MM_PER_METRE:g}).")
    else:
        lines.append(f"CWV: no contact labels among the {res.get('n_sequences')} sequences.")
    return "\n".join(lines) + "\n"


def _atomic_write_text(path: Path, text: str) -> None:
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_results(res: Mapping, out_dir) -> tuple[Path, Path]:
    """Write ``metrics.md`` (tables) and ``metrics.json`` (everything) atomically."""
    out = Path(out_dir)
    md, js = out / "metrics.md", out / "metrics.json"
    _atomic_write_text(md, markdown_tables(res))
    _atomic_write_text(js, json.dumps(_jsonable(res), indent=1) + "\n")
    return md, js


def read_results(path) -> dict:
    """metrics.json (or a folder holding one) -> dict; InputError when missing/malformed."""
    p = Path(path)
    if p.is_dir():
        p = p / "metrics.json"
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(p, "no metrics.json here (run `contactprep evaluate --out DIR` first)") from None
    except (OSError, ValueError) as e:
        raise InputError(p, f"cannot read evaluation results: {e}") from None
    if not isinstance(data, dict) or not any(p_ in data for p_ in PROTOCOLS):
        raise InputError(p, "not an evaluation result (no protocol entries)")
    return data


def compare_tables(a: Mapping, b: Mapping, name_a="A", name_b="B") -> str:
    """Two evaluations side by side per protocol and metric, with B - A."""
    lines = [f"| protocol | metric | {name_a} | {name_b} | {name_b} - {name_a} |",
             "|---|---|---:|---:|---:|"]
    for p in PROTOCOLS:
        if p not in a and p not in b:
            continue
        pa, pb = a.get(p, {}), b.get(p, {})
        items = [(k, pa.get(k), pb.get(k), 3) for k in METRIC_KEYS]
        ca, cb = pa.get("CWV") or [None] * 4, pb.get("CWV") or [None] * 4
        items += [(f"CWV {c}", ca[i], cb[i], 4) for i, c in enumerate(CWV_COLUMNS)]
        for k, va, vb, d in items:
            if va is None and vb is None:
                continue
            diff = None if va is None or vb is None else vb - va
            lines.append(f"| {PROTOCOL_LABELS[p]} | {k} | {_fmt(va, d)} | {_fmt(vb, d)} | "
                         f"{'-' if diff is None else f'{diff:+.{d}f}'} |")
    for key in ("n_sequences", "n_cwv"):
        lines.append(f"| | {key} | {a.get(key, '-')} | {b.get(key, '-')} | |")
    # Settings that make two tables incomparable (or explain a difference): shown when they differ.
    conf_a, conf_b = a.get("configuration") or {}, b.get("configuration") or {}
    for key in COMPARE_SETTINGS:
        va, vb = (_setting(c, key) for c in (conf_a, conf_b))
        if va != vb:
            lines.append(f"| | {key} (differs) | {va} | {vb} | |")
    return "\n".join(lines) + "\n"


COMPARE_SETTINGS = ("protocol", "split", "samples", "fact", "mean", "seed", "labelled_only", "clean_feet",
                    "clean_feet_method")


def _setting(conf, key):
    """A configuration's setting for ``compare_tables``; files from before the fitted
    clean-up cleaned by pinning."""
    if key == "clean_feet_method" and key not in conf:
        return "pin" if conf.get("clean_feet") else "-"
    return conf.get(key, "-")


__all__ = [
    "METRIC_KEYS", "CWV_COLUMNS", "CWV_CHANNELS", "PROTOCOLS", "Protocol", "PROTOCOLS_BY_NAME",
    "DEFAULT_PROTOCOL", "get_protocol", "description_index", "compute_metrics", "sequence_stats",
    "aggregate_stats", "foot_speeds", "contact_weighted_velocity",
    "contact_weighted_velocity_per_sequence", "cwv_report_units", "protocol_results",
    "score_samples", "load_eval_set", "record_has_labels", "sample_split", "evaluate_model",
    "evaluate_checkpoint", "evaluate_motions", "split_keyids",
    "sample_joints", "sample_noise", "clean_method", "clean_settings", "clean_many_with_contacts",
    "CLEAN_METHODS", "markdown_tables", "write_results", "read_results",
    "compare_tables",
]
