"""Motions from sentences: joints, contact probabilities and a skeleton animation per sample.

``generate_motions`` runs a model (its ``model.sample``) batched over all
(text, sample) pairs; ``write_generations`` writes, per text and sample,
``NNN_sK.joints.npy`` (T, 21, 3) float32 MMM millimetres y up (like KIT-ML's files, at
12.5 fps), ``NNN_sK.contacts.npy`` (T, 4) float32 probabilities in FOOT_JOINTS order
(LMrot, RMrot, LF, RF) when the model predicts contacts, and ``NNN_sK.mp4`` (when ffmpeg
is found: on PATH or from ``pip install contactprep[mp4]``) or ``.gif`` (Pillow) with the
feet coloured by predicted contact and the floor drawn; with ``clean_feet`` also
``NNN_sK.raw_joints.npy``, the motion before clean-up; ``index.json`` lists what was
written (with ``clean_feet``: what the clean-up did to each motion, ``cleanup_effect``, and
with ``floor`` the least sliding any leg-only clean-up could have left, its floor). A
seed makes a run repeatable (same seed, texts, lengths, samples and batch size -> the same
motions).
"""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import torch

from . import features as feat
from . import cleanup
from .cleanup import CONTACT_THRESHOLD
from .io import InputError, atomic_output
from .io.kitml import KITML_FPS
from .skeletons import (FOOT_JOINTS, FOOT_MMM_INDICES, MMM_BONES, MMM_UNITS_PER_METRE, MODEL_FPS,
                        N_MMM)

DEFAULT_SECONDS = 5.0


def frames_for(frames=None, seconds=None, fps=MODEL_FPS, max_frames=None) -> int:
    """Number of frames from --frames or --seconds (default 5 s) at ``fps``; at most
    ``max_frames`` (the model's positional-encoding table) when given."""
    if frames is not None and seconds is not None:
        raise ValueError("give frames or seconds, not both")
    given = None if seconds is None else float(seconds)  # (frames is None then)
    if frames is None:
        frames = int(round((DEFAULT_SECONDS if given is None else given) * fps))
    frames = int(frames)
    if frames < 2:
        if given is not None:  # say it in the unit the user gave
            raise ValueError(f"{given:g} s is {frames} frame(s) at {fps:g} fps; need at least 2 "
                             f"({2 / fps:g} s)")
        raise ValueError(f"need at least 2 frames, got {frames}")
    if max_frames is not None and frames > max_frames:
        raise ValueError(f"{frames} frames ({frames / fps:g} s) is more than the model's "
                         f"{max_frames} ({max_frames / fps:g} s at {fps:g} fps)")
    return frames


def generate_motions(model, texts, *, samples=3, frames=62, fact=1.0, mean=False, seed=0,
                     batch_size=32, device="cpu", progress=True, clean_feet=False,
                     floor=False) -> list[dict]:
    """Sample ``samples`` motions of ``frames`` frames for each text.

    Returns one dict per (text, sample), text-major: ``text``, ``text_index``, ``sample``,
    ``joints`` (frames, 21, 3) float32 mm y up, ``contact_prob`` (frames, 4) float32 or None.
    With ``clean_feet`` (True or "pin": ``cleanup.clean_feet``; "fit": ``footfit.fit_clean``)
    the joints are cleaned with their own predicted contacts and the motion as drawn is kept as ``raw_joints``; the draws
    themselves do not change (same seed, same raw motions), and ``clean_feet`` holds
    ``cleanup.cleanup_effect``: contact-weighted foot speed cleaned / raw, largest bone change
    (with ``floor`` also ``floor_ratio`` and ``grounded_floor_ratio``: ``cleanup.slide_floor``
    without and with its ceiling, over the raw speed).
    """
    from .evaluate import clean_many_with_contacts, clean_method

    from tqdm import tqdm

    texts = [str(t) for t in texts]
    if not texts:
        raise ValueError("no text to generate from")
    if samples < 1 or batch_size < 1:
        raise ValueError("samples and batch_size must be >= 1")
    method = clean_method(clean_feet)
    if floor and not method:
        raise ValueError("the floor is the clean-up's: floor needs clean_feet")
    pairs = [(ti, k) for ti in range(len(texts)) for k in range(samples)]
    from .runtime import resolve_device

    device = resolve_device(str(device))
    gen = torch.Generator(device=device).manual_seed(int(seed))
    out = []
    if hasattr(model, "eval"):
        model.eval()
    chunks = [pairs[i: i + batch_size] for i in range(0, len(pairs), batch_size)]
    for chunk in tqdm(chunks, desc="generate", unit="batch",
                      disable=not progress or not sys.stderr.isatty()):
        with torch.no_grad():
            feats, logits = model.sample([texts[ti] for ti, _ in chunk], [frames] * len(chunk),
                                         fact=fact, mean=mean, generator=gen)
        joints = feat.features_to_joints(feats.detach().float().cpu())
        probs = None if logits is None else torch.sigmoid(logits.detach().float().cpu())
        for b, (ti, k) in enumerate(chunk):
            item = {
                "text": texts[ti], "text_index": ti, "sample": k,
                "joints": feat.as_numpy(joints[b, :frames]),
                "contact_prob": None if probs is None else feat.as_numpy(probs[b, :frames]),
            }
            out.append(item)
    if method:  # all at once: the fit solves many motions together
        cleaned = clean_many_with_contacts([m["joints"] for m in out], [m["contact_prob"] for m in out],
                                           method)
        for item, joints in zip(out, cleaned):
            item["raw_joints"], item["joints"] = item["joints"], joints
            item["clean_feet"] = cleanup.cleanup_effect(item["raw_joints"], item["joints"],
                                                        item["contact_prob"], floor=floor)
    return out


def _slug(text: str, n=40) -> str:
    s = re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")
    return s[:n].strip("-") or "text"


def _atomic_save_npy(path: Path, arr: np.ndarray) -> None:
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, arr, allow_pickle=False)


def ffmpeg_available() -> bool:
    """Whether matplotlib can write MP4: ffmpeg on PATH (or in matplotlib's
    ``animation.ffmpeg_path``), else the binary of the optional ``imageio-ffmpeg`` package
    (``pip install contactprep[mp4]``), which is then handed to matplotlib."""
    import matplotlib
    from matplotlib import animation

    if animation.FFMpegWriter.isAvailable():
        return True
    try:
        import imageio_ffmpeg
    except ImportError:
        return False
    try:
        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:  # the package is there but has no binary for this platform
        return False
    matplotlib.rcParams["animation.ffmpeg_path"] = exe
    return animation.FFMpegWriter.isAvailable()


def animation_format() -> str:
    """'mp4' when ffmpeg is available (``ffmpeg_available``), else 'gif'."""
    return "mp4" if ffmpeg_available() else "gif"


def animate_skeleton(joints_mm, contact_prob, path, fps=MODEL_FPS, title=None,
                     threshold=CONTACT_THRESHOLD):
    """Draw an MMM skeleton animation to ``path`` (.mp4 needs ffmpeg; .gif uses Pillow).

    joints_mm: (T, 21, 3) mm y up; contact_prob: (T, 4) in FOOT_JOINTS order or None. Feet
    are red when the predicted contact probability is >= ``threshold``, blue otherwise
    (grey without predictions); the floor (y = 0 after the features' floor shift, else the
    lowest foot) is drawn as a grid, and each foot leaves a trace on it so sliding shows.
    Written to a temporary name and renamed. Returns the Path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    # physical metres, as plot-contacts and the GLB draw them (MMM's "mm" are 1/640 m)
    j = np.asarray(joints_mm, dtype=np.float64) / MMM_UNITS_PER_METRE
    if j.ndim != 3 or j.shape[1:] != (N_MMM, 3) or len(j) < 1:
        raise ValueError(f"joints must be (T, {N_MMM}, 3), got {j.shape}")
    probs = None if contact_prob is None else np.asarray(contact_prob, dtype=np.float64)
    if probs is not None and probs.shape != (len(j), 4):
        raise ValueError(f"contact_prob must be ({len(j)}, 4), got {probs.shape}")
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ValueError(f"animation path must end in .mp4 or .gif: {path}")
    if suffix == ".mp4" and not ffmpeg_available():
        raise RuntimeError(f"cannot write {path}: MP4 needs ffmpeg (install it, or "
                           "`pip install contactprep[mp4]`); a .gif path needs nothing more")

    # Plot z up without mirroring: MMM (x, y, z) -> (x, -z, y), the inverse of skeletons'
    # SMPL -> MMM axis change.
    X, Y, Z = j[..., 0], -j[..., 2], j[..., 1]
    floor = min(0.0, float(Z[:, list(FOOT_MMM_INDICES)].min()))
    pad = 0.3
    cx, cy = (X.max() + X.min()) / 2, (Y.max() + Y.min()) / 2
    half = max(X.max() - X.min(), Y.max() - Y.min(), Z.max() - floor) / 2 + pad

    fig = plt.figure(figsize=(5, 5), dpi=80)
    ax = fig.add_subplot(projection="3d")
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_zlim(floor, floor + 2 * half)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("-z (m)")
    ax.set_zlabel("height (m)")
    ax.view_init(elev=20, azim=-60)
    gx, gy = np.meshgrid(np.linspace(cx - half, cx + half, 9), np.linspace(cy - half, cy + half, 9))
    ax.plot_wireframe(gx, gy, np.full_like(gx, floor), color="0.8", linewidth=0.5)
    if title:
        ax.set_title(title if len(title) <= 60 else title[:57] + "...", fontsize=9)

    bones = [ax.plot([], [], [], color="0.2", linewidth=2)[0] for _ in MMM_BONES]
    feet = ax.scatter([], [], [], s=40, depthshade=False)
    traces = [ax.plot([], [], [], linewidth=1, color=c)[0] for c in ("tab:orange",) * 2 + ("tab:green",) * 2]
    label = ax.text2D(0.02, 0.95, "", transform=ax.transAxes, fontsize=8)
    foot_idx = list(FOOT_MMM_INDICES)

    def draw(t):
        for line, (a, b) in zip(bones, MMM_BONES):
            line.set_data_3d([X[t, a], X[t, b]], [Y[t, a], Y[t, b]], [Z[t, a], Z[t, b]])
        feet._offsets3d = (X[t, foot_idx], Y[t, foot_idx], Z[t, foot_idx])
        if probs is None:
            feet.set_color(["0.5"] * 4)
        else:
            feet.set_color(["tab:red" if p >= threshold else "tab:blue" for p in probs[t]])
        for c, line in enumerate(traces):
            k = foot_idx[c]
            line.set_data_3d(X[: t + 1, k], Y[: t + 1, k], np.full(t + 1, floor))
        on = "" if probs is None else " contact: " + ",".join(
            n for n, p in zip(FOOT_JOINTS, probs[t]) if p >= threshold)
        label.set_text(f"frame {t + 1}/{len(j)}{on}")
        return [*bones, feet, *traces, label]

    anim = animation.FuncAnimation(fig, draw, frames=len(j), interval=1000.0 / fps, blit=False)
    writer = animation.FFMpegWriter(fps=fps) if suffix == ".mp4" else animation.PillowWriter(fps=fps)
    try:
        with atomic_output(path, suffix=suffix) as tmp:  # the writer picks the format by suffix
            anim.save(str(tmp), writer=writer)
    finally:
        plt.close(fig)
    return path


def write_generations(results: list[dict], out_dir, *, animation=True, fps=MODEL_FPS,
                      checkpoint=None, config=None, progress=True) -> dict:
    """Write the files of ``generate_motions``'s results into ``out_dir`` and an
    ``index.json`` (returned as a dict): texts, and per sample its files and frame count.
    A rerun into the same folder replaces the run before: the files its index.json lists and
    this run does not write are removed."""
    from tqdm import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    previous = _files_of_index(out / "index.json")
    fmt = animation_format() if animation else None
    entries = []
    for r in tqdm(results, desc="write", unit="motion", disable=not progress or not sys.stderr.isatty()):
        stem = f"{r['text_index']:03d}_s{r['sample']}_{_slug(r['text'])}"
        entry = {"text": r["text"], "text_index": r["text_index"], "sample": r["sample"],
                 "frames": int(len(r["joints"])), "joints": f"{stem}.joints.npy"}
        _atomic_save_npy(out / entry["joints"], np.asarray(r["joints"], dtype=np.float32))
        if r.get("raw_joints") is not None:  # --clean-feet: the motion before clean-up
            entry["raw_joints"] = f"{stem}.raw_joints.npy"
            _atomic_save_npy(out / entry["raw_joints"], np.asarray(r["raw_joints"], dtype=np.float32))
        if r.get("clean_feet") is not None:  # what the clean-up did (nan -> null: no contact)
            entry["clean_feet"] = {k: (None if v != v else round(v, 6)) for k, v in r["clean_feet"].items()}
        if r.get("contact_prob") is not None:
            entry["contacts"] = f"{stem}.contacts.npy"
            _atomic_save_npy(out / entry["contacts"], np.asarray(r["contact_prob"], dtype=np.float32))
        if fmt:
            entry["animation"] = f"{stem}.{fmt}"
            animate_skeleton(r["joints"], r.get("contact_prob"), out / entry["animation"], fps=fps,
                             title=f'"{r["text"]}" (sample {r["sample"]})')
        entries.append(entry)
    index = {
        "fps": fps, "units": "joints: MMM millimetres, y up; contacts: probabilities",
        "joint_layout": "MMM 21 joints", "contact_channels": list(FOOT_JOINTS),
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "config": config or {}, "motions": entries,
    }
    with atomic_output(out / "index.json") as tmp, open(tmp, "w", encoding="utf-8") as fh:
        json.dump(index, fh, indent=1)
    # The previous run's files that this one did not rewrite (fewer samples, no --clean-feet,
    # no animation) would sit under the same names as this run's: a raw_joints.npy from
    # another draw beside the new joints.npy. Only files its index.json lists are removed.
    for name in previous - _listed_files(entries):
        (out / name).unlink(missing_ok=True)
    return index


_FILE_KEYS = ("joints", "raw_joints", "contacts", "animation")


def _files_of_index(path: Path) -> set:
    """The file names an index.json of write_generations lists (none if absent or unreadable:
    then nothing is removed)."""
    try:
        motions = json.loads(path.read_text("utf-8")).get("motions") or []
    except (OSError, ValueError, AttributeError):
        return set()
    return _listed_files(motions)


def _listed_files(motions) -> set:
    """The plain file names (no folder, nothing outside) of index.json's motion entries."""
    return {m[k] for m in motions if isinstance(m, dict) for k in _FILE_KEYS
            if isinstance(m.get(k), str) and Path(m[k]).name == m[k]}


def read_texts(path) -> list[str]:
    """Non-empty lines of a text file (one sentence per line)."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(p, f"cannot read texts: {e}") from None
    texts = [ln.strip() for ln in lines if ln.strip()]
    if not texts:
        raise InputError(p, "no sentences in the file")
    return texts


def generate_from_checkpoint(checkpoint, texts, out_dir, *, samples=3, frames=None, seconds=None,
                             fact=1.0, seed=0, batch_size=32, device="cpu", animation=True,
                             progress=True, clean_feet=False, floor=False) -> dict:
    """Load a checkpoint, generate, write the files; returns the index dict."""
    from .evaluate import clean_settings
    from .model.checkpoint import load_checkpoint
    from .runtime import resolve_device

    device = resolve_device(str(device))
    model, ckpt = load_checkpoint(checkpoint, device=device)
    # Every model runs at MODEL_FPS (data.py subsamples each motion to it), and so does the
    # clean-up and its score; a checkpoint's config has no frame rate of its own.
    n = frames_for(frames, seconds, MODEL_FPS, max_frames=(ckpt.get("config") or {}).get("max_frames"))
    results = generate_motions(model, texts, samples=samples, frames=n, fact=fact, seed=seed,
                               batch_size=batch_size, device=device, progress=progress,
                               clean_feet=clean_feet, floor=floor)
    config = {"samples": samples, "frames": n, "fact": fact, "seed": seed, "batch_size": batch_size,
              "floor": bool(floor), **clean_settings(clean_feet)}
    return write_generations(results, out_dir, animation=animation, fps=MODEL_FPS,
                             checkpoint=Path(checkpoint).resolve(), config=config, progress=progress)


def generate_split_samples(checkpoint, shards, out_dir, *, split="gtest", samples=10, fact=1.0,
                           seed=0, batch_size=32, device="cpu", protocol="temos",
                           clean_feet=False, progress=True) -> dict:
    """A sample folder in TEMOS's format for a split of shards, so TEMOS's own ``evaluate.py``
    (or ``contactprep evaluate --motions``) scores our model unchanged.

    For every usable motion of the split: ``<id>.npy`` (``samples`` = 1) or ``<id>_<k>.npy``
    (k = 0..samples-1), (T, 21, 3) float32 MMM mm y up at 100 Hz (the model's 12.5 fps output
    upsampled with TEMOS's blend), exactly the motions ``evaluate_checkpoint`` scores with the
    same arguments (``evaluate.sample_split``: same noise, same descriptions under the
    protocol's rule). Also ``keyids.txt`` (the ids written, one per line, for ``--ids``) and
    ``samples.json`` (the descriptions used and the settings). A rerun into the same folder
    replaces the run before, files included; a folder of ``.npy`` files without samples.json is
    refused. Returns samples.json's dict."""
    from .evaluate import clean_settings, get_protocol, load_split_model, sample_split
    from .io.temos_samples import replace_sample_folder

    proto = get_protocol(protocol)
    model, _, eval_set, shards_desc = load_split_model(checkpoint, shards, split=split, device=device)
    drawn = sample_split(model, eval_set, split=split, samples=samples, fact=fact,
                         batch_size=batch_size, seed=seed, device=device, progress=progress,
                         description=proto.description, clean_feet=clean_feet)
    out = Path(out_dir)
    replace_sample_folder(out, drawn["samples"], marker="samples.json")  # a rerun replaces a run
    with atomic_output(out / "keyids.txt") as tmp:
        tmp.write_text("".join(f"{kid}\n" for kid in eval_set["ids"]), encoding="utf-8")
    info = {"checkpoint": str(Path(checkpoint).resolve()), "shards": shards_desc, "split": split,
            "samples": samples, "fact": fact, "seed": seed, "batch_size": batch_size,
            "protocol": proto.name, **clean_settings(clean_feet), "fps": KITML_FPS,
            "units": "MMM millimetres, y up", "ids": eval_set["ids"], "texts": drawn["texts"]}
    with atomic_output(out / "samples.json") as tmp, open(tmp, "w", encoding="utf-8") as fh:
        json.dump(info, fh, indent=1)
    return info


__all__ = ["generate_motions", "generate_split_samples", "write_generations", "animate_skeleton", "animation_format",
           "ffmpeg_available", "frames_for", "read_texts", "generate_from_checkpoint"]
