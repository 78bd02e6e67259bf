"""What ``cleanup.clean_feet`` does to generated-like motions: sliding, bones, APE.

Motions: synthetic ones (``synth.make_sequence``: walk, walk_backwards, run, turn, kick)
at the generated rate (12.5 fps, 5 s = 62 frames), as MMM joints (forward kinematics with
the heel vertices, ``synth.mmm_from_fk``), floor shifted to y = 0 like generated motions.
Their planted feet do not move; to make them slide like a text-to-motion model's, each
foot (ankle, heel, toe; the knee by half as much) drifts across the floor at 0.15-0.4 m/s
in a random direction while its ground-truth contact lasts and swings back during the
next swing; every joint but the root gets 2 mm of frame noise. The "predicted" contact
probabilities are the ground truth blurred, shifted by a frame on some channels, with
logit noise (about 0.01-0.03 in the air, 0.97-0.99 planted): contact when >= 0.5.

Printed per kind and overall (means over motions):

- ``cws``: contact-weighted foot speed, sum_t prob * speed / T over the four foot joints
  (the report's CWV with the predicted probabilities), cleaned / raw; target <= 0.2;
  ``truth/raw``: the same for the motion before the sliding was injected (its planted feet
  still count the landing and lift-off frames' speed at 12.5 fps: a floor on what holding
  only where the leg can reach can give);
- ``bone``: the largest change of any MMM bone's median length, cleaned vs raw; target <= 2 %;
- ``APE``: mean joint position error against the motion before the sliding was injected,
  raw and cleaned, and its change; target: no worse than +5 %;
- ``moved``: mean joint displacement cleaned vs raw (mm), the root's largest (only the
  pelvis drop moves it, straight down) and ``drop``, the pelvis drop's mean (mm).

    python benchmarks/clean_feet.py              # 40 motions, a few seconds
    python benchmarks/clean_feet.py --motions 10
    python benchmarks/clean_feet.py --generated G  # files `contactprep generate --clean-feet --out G` wrote
    python benchmarks/clean_feet.py --generated G --fit  # and the fitted clean-up beside it
    python benchmarks/clean_feet.py --generated G --shifted  # both clean-ups of the motions moved 1.2 m
    python benchmarks/clean_feet.py --batching --texts 12 --samples 10  # the fit's batches
    python benchmarks/clean_feet.py --timing --motions 10  # one motion at a time, one thread

``--generated``: per generated motion (``NAME.raw_joints.npy`` and ``NAME.contacts.npy``),
``cws`` and ``bone`` as above, ``lift`` (the most a foot joint rose above its raw height on a
frame at p >= 0.5, mm), ``binary``: ``cws`` with the frames at p >= 0.5 weighing 1
and the rest 0 (the other reading of "contact-weighted"; nan where the head predicts no
contact at all), ``moved`` and the pelvis drop (no ground truth, so no APE), ``floor``: ``cleanup.slide_floor`` over the raw motion's contact-weighted speed, a
certified lower bound on the ``cws`` of any clean-up that keeps the hips' ground path, the
10 % pelvis-drop cap and the legs' lengths (``clean_feet`` among them: never above its
``cws``), and ``grounded``: the same with the feet also kept at or below their stance
heights (``ceiling=True``), the bound for clean-ups that do not lift a foot to keep it in
reach. Where ``floor`` is above 0.2, no such clean-up reaches the issue's mark on that motion.
With ``--fit`` also, per motion, ``footfit.fit_clean``'s ``cws``, ``bone`` and ``lift``, the jerk (mean
|second difference| of all joints, mm a frame^2) of the raw, pinned and fitted motions and the
fit's seconds; then the median and range of both clean-ups' ``cws`` over the folder, how many
reach 0.2, and the fit's total and per-motion time; last, the same fits solved together
(``fit_clean_many``, as ``generate`` and ``evaluate`` run them): their time, the speed-up over
one at a time, and the largest difference from the one-at-a-time motions.

``--shifted``: how far each clean-up's answer depends on where the motion is on the floor.
Every motion of the folder as ``generate`` writes it (float32) and the same motion moved
(1000, 0, -700) mm along the floor (its coordinates rounded afresh in float32, about 1e-4 mm),
each cleaned by the pinned clean-up and by the fit (``fit_clean_many``, as ``generate`` runs
it); the second answer moved back is compared with the first: per motion the largest
difference of any joint, the mean difference of the foot joints on frames at p >= 0.5, and
the change of ``cws``; then medians and ranges.

``--batching``: the fitted clean-up (``footfit.fit_clean_many``) of ``--texts`` lengths x
``--samples`` sliding motions (as ``evaluate`` draws its samples at each test motion's
length), in padded batches sorted by length (this release) beside one batch a length of at
most 64 motions (the previous one), side by side ``--repeats`` times: medians, ranges, the ratio and the largest
difference between the two.

``--timing``: what one 5 s motion (62 frames) costs, one at a time on one thread (as a
notebook calls them): ``cleanup.clean_feet``, ``footfit.fit_clean`` and ``cleanup_effect(...,
floor=True)`` (both floors) on ``--motions`` sliding motions, the five kinds in turn, each
timed ``--repeats`` times; per stage the median seconds a motion, the range over motions and
the total.

``--branches CKPT --shards S``: where a model's sliding comes from. For every train and val
motion of the shards that travels (root path over 1 m), the same two floors of the model's
motion branch (the decoder fed the motion encoder's mean: a reconstruction) and of its text
branch (one draw, seeded by the motion's id), each weighed by its own predicted contacts,
with the distance each covers. Where the reconstructions of training motions are as
far from a clean-up's reach as the text samples, the decoder cannot make the steps at all;
the text's averaging over gaits is not the cause.

    python benchmarks/clean_feet.py --branches RUN/last.pt --shards SHARDS
"""
from __future__ import annotations

import argparse
import time

import numpy as np

KINDS = ("walk", "walk_backwards", "run", "turn", "kick")
FPS = 12.5
SECONDS = 5.0
MM_PER_M = 1000.0  # the toolkit's metrics read MMM units as millimetres


def truth_motion(kind, rng, seconds=SECONDS):
    """(T, 21, 3) MMM joints, floor at y = 0, and (T, 4) ground-truth contacts."""
    from contactprep import synth
    from contactprep.body import joints_and_heels

    model = synth.synthetic_model()
    poses, trans, betas, contacts = synth.make_sequence(kind, FPS, seconds, rng, model)
    joints, heels = joints_and_heels(model, poses, trans, betas)
    mmm = synth.mmm_from_fk(joints, heels).astype(np.float64)
    mmm[..., 1] -= mmm[:, [14, 15, 19, 20], 1].min()
    return mmm, contacts.astype(bool)


def inject_sliding(truth, contacts, rng):
    """Feet that drift while planted and swing back; 2 mm noise on all joints but the root."""
    from contactprep.cleanup import LEGS, contact_segments

    j = truth.copy()
    T = len(j)
    for leg in LEGS:
        planted = contacts[:, leg["heel_channel"]] | contacts[:, leg["toe_channel"]]
        offset = np.zeros((T, 3))
        segs = contact_segments(planted.astype(float))
        for i, (a, b) in enumerate(segs):
            speed = rng.uniform(0.15, 0.4) * MM_PER_M / FPS  # mm per frame
            ang = rng.uniform(0, 2 * np.pi)
            step = speed * np.array([np.cos(ang), 0.0, np.sin(ang)])
            offset[a:b] = np.arange(b - a)[:, None] * step
            end = segs[i + 1][0] if i + 1 < len(segs) else T
            back = 0.5 + 0.5 * np.cos(np.pi * np.arange(1, end - b + 1) / (end - b + 1))
            offset[b:end] = back[:, None] * offset[b - 1]
        for k, share in ((leg["knee"], 0.5), (leg["ankle"], 1), (leg["heel"], 1), (leg["toe"], 1)):
            j[:, k] += share * offset
    j[:, 1:] += rng.normal(0, 2.0, size=j[:, 1:].shape)
    return j


def predicted(contacts, rng):
    """Contact probabilities a trained head might give: the truth, a frame early or late on
    about half the channels, blurred over 3 frames, through a sigmoid with logit noise."""
    p = contacts.astype(float)
    for c in range(4):
        if rng.random() < 0.5:
            p[:, c] = np.roll(p[:, c], rng.choice([-1, 1]))
    kernel = np.array([0.2, 0.6, 0.2])
    p = np.stack([np.convolve(np.pad(p[:, c], 1, mode="edge"), kernel, "valid") for c in range(4)], 1)
    logit = 9.0 * (p - 0.5) + rng.normal(0, 0.7, p.shape)
    return 1.0 / (1.0 + np.exp(-logit))


def measure(truth, raw, probs):
    from contactprep.cleanup import clean_feet_details, cleanup_effect, contact_weighted_speed

    t0 = time.perf_counter()
    res = clean_feet_details(raw, probs, fps=FPS)
    dt = time.perf_counter() - t0
    clean = res.joints
    effect = cleanup_effect(raw, clean, probs, FPS)
    cws_raw = contact_weighted_speed(raw, probs, FPS).sum()
    ape_raw = np.linalg.norm(raw - truth, axis=-1).mean()
    ape_clean = np.linalg.norm(clean - truth, axis=-1).mean()
    return {
        "cws": effect["slide_ratio"],
        "cws_truth": contact_weighted_speed(truth, probs, FPS).sum() / cws_raw,
        "bone": effect["bone_change"],
        "ape_raw": ape_raw, "ape_clean": ape_clean, "ape_change": ape_clean / ape_raw - 1,
        "moved": np.linalg.norm(clean - raw, axis=-1).mean(),
        "root": np.abs(clean[:, 0] - raw[:, 0]).max(), "seconds": dt,
        "drop": res.pelvis_drop.mean(),
    }


def _jerk(joints):
    """Mean |second difference| of all joints (mm a frame^2): how much a motion jerks."""
    return float(np.linalg.norm(joints[2:] - 2 * joints[1:-1] + joints[:-2], axis=-1).mean())


def generated(folder, fit=False):
    """cws, floor, bone, moved, pelvis drop and grounded floor of every motion in a
    ``generate --clean-feet`` folder; with ``fit`` also the fitted clean-up's
    (``footfit.fit_clean``) cws, bone change, jerk beside the raw and pinned motions' and its
    seconds, then a summary of both over the folder."""
    from pathlib import Path

    from contactprep.cleanup import clean_feet_details, cleanup_effect, contact_weighted_speed, slide_floor

    if fit:
        from contactprep.footfit import fit_clean, fit_clean_many

    rows, motions = [], []  # motions: (raw, probs, fitted one at a time), for the batched fit
    for f in sorted(Path(folder).glob("*.raw_joints.npy")):
        raw = np.load(f).astype(np.float64)
        probs = np.load(str(f).replace(".raw_joints.npy", ".contacts.npy"))
        res = clean_feet_details(raw, probs, fps=FPS)
        clean = res.joints
        effect = cleanup_effect(raw, clean, probs, FPS, floor=True)
        ratio, bone, floor = effect["slide_ratio"], effect["bone_change"], effect["floor_ratio"]
        grounded = (slide_floor(raw, probs, fps=FPS, ceiling=True).sum()
                    / contact_weighted_speed(raw, probs, FPS).sum())
        moved = np.linalg.norm(clean - raw, axis=-1).mean()
        binary = _binary_ratio(raw, clean, probs)
        rows.append((f.name[:-len(".raw_joints.npy")], ratio, floor, bone, moved, res.pelvis_drop.max(),
                     grounded, binary))
        line = (f"{rows[-1][0]:<40} cws {ratio:6.3f}  binary {binary:6.3f}  floor {floor:6.3f}  "
                f"grounded {grounded:6.3f}  bone {bone:6.2%}  moved {moved:6.1f} mm  drop max "
                f"{rows[-1][5]:5.1f} mm  p>=0.5 on {np.mean(probs >= 0.5):4.0%} of frames  lift "
                f"{_lift(raw, clean, probs):5.1f} mm")
        if fit:
            t0 = time.perf_counter()
            fitted = fit_clean(raw, probs, fps=FPS)
            seconds = time.perf_counter() - t0
            motions.append((raw, probs, fitted))
            fx = cleanup_effect(raw, fitted, probs, FPS)
            rows[-1] += (fx["slide_ratio"], fx["bone_change"], _jerk(raw), _jerk(clean), _jerk(fitted), seconds)
            line += (f"  | fit cws {fx['slide_ratio']:6.3f}  bone {fx['bone_change']:6.2%}  lift "
                     f"{_lift(raw, fitted, probs):5.1f} mm  jerk raw/pin/fit "
                     f"{rows[-1][10]:4.1f}/{rows[-1][11]:4.1f}/{rows[-1][12]:4.1f}  {seconds:4.1f} s")
        print(line)
    if fit and rows:
        pin, fitted = np.array([r[1] for r in rows]), np.array([r[8] for r in rows])
        seconds = np.array([r[13] for r in rows])
        print(f"{len(rows)} motions: cws pinned median {np.median(pin):.3f} ({pin.min():.3f}-{pin.max():.3f}), "
              f"fitted {np.median(fitted):.3f} ({fitted.min():.3f}-{fitted.max():.3f}); fitted <= 0.2 on "
              f"{int((fitted <= 0.2).sum())}, pinned on {int((pin <= 0.2).sum())}; fit: {seconds.sum():.1f} s "
              f"in all, median {np.median(seconds):.2f} s ({seconds.min():.2f}-{seconds.max():.2f}) a motion")
        # The same fits solved together (what generate and evaluate run), timed right after.
        t0 = time.perf_counter()
        together = fit_clean_many([m[0] for m in motions], [m[1] for m in motions], fps=FPS)
        t_together = time.perf_counter() - t0
        diff = max(float(np.abs(m[2] - b).max()) for m, b in zip(motions, together))
        print(f"solved together (fit_clean_many): {t_together:.1f} s, {seconds.sum() / t_together:.1f}x "
              f"faster than one at a time; the same motions to {diff:.2g} mm")
    return rows


SHIFT_MM = (1000.0, 0.0, -700.0)


def shifted(folder):
    """Both clean-ups of every motion in ``folder`` and of the same motion moved by
    ``SHIFT_MM`` along the floor (module docstring, ``--shifted``); returns per motion
    (name, clean-up, largest joint difference mm, mean contact-frame foot difference mm,
    |cws change|)."""
    from pathlib import Path

    from contactprep.cleanup import clean_feet, contact_weighted_speed
    from contactprep.footfit import fit_clean_many
    from contactprep.skeletons import FOOT_MMM_INDICES

    files = sorted(Path(folder).glob("*.raw_joints.npy"))
    raws = [np.load(f) for f in files]
    probs = [np.load(str(f).replace(".raw_joints.npy", ".contacts.npy")) for f in files]
    shift = np.asarray(SHIFT_MM, dtype=np.float32)
    moved = [r + shift for r in raws]  # float32, as generate writes them
    answers = {"pinned": ([clean_feet(r, p, fps=FPS) for r, p in zip(raws, probs)],
                          [clean_feet(r, p, fps=FPS) for r, p in zip(moved, probs)]),
               "fitted": (fit_clean_many(raws, probs, fps=FPS), fit_clean_many(moved, probs, fps=FPS))}
    rows = []
    for kind, (here, there) in answers.items():
        for f, raw, p, a, b in zip(files, raws, probs, here, there):
            diff = (b.astype(np.float64) - shift) - a.astype(np.float64)
            feet = np.linalg.norm(diff[:, list(FOOT_MMM_INDICES)], axis=-1)[p >= 0.5]
            before = contact_weighted_speed(raw, p, FPS).sum()
            change = abs(contact_weighted_speed(b, p, FPS).sum() - contact_weighted_speed(a, p, FPS).sum())
            rows.append((f.name[:-len(".raw_joints.npy")], kind, float(np.linalg.norm(diff, axis=-1).max()),
                         float(feet.mean()) if len(feet) else 0.0, float(change / before) if before > 0 else 0.0))
            print(f"{rows[-1][0]:<40} {kind}: largest joint difference {rows[-1][2]:7.2f} mm, feet at "
                  f"p >= 0.5 {rows[-1][3]:6.2f} mm on average, cws changed by {rows[-1][4]:.2e} of the raw")
    for kind in answers:
        r = np.array([x[2:] for x in rows if x[1] == kind])
        print(f"{kind}, {len(r)} motions: largest joint difference median {np.median(r[:, 0]):.3g} mm "
              f"({r[:, 0].min():.3g}-{r[:, 0].max():.3g}); contact-frame feet median {np.median(r[:, 1]):.3g} mm "
              f"({r[:, 1].min():.3g}-{r[:, 1].max():.3g}); cws change at most {r[:, 2].max():.2e} of the raw")
    return rows


def _binary_ratio(raw, clean, probs, threshold=0.5):
    """``cws`` with every frame at ``probs >= threshold`` weighing 1 and the others 0 (the
    clean-up's segments, not the head's beliefs): cleaned / raw, nan where no frame is on."""
    from contactprep.cleanup import contact_weighted_speed

    on = (np.asarray(probs) >= threshold).astype(np.float64)
    before = contact_weighted_speed(raw, on, FPS).sum()
    return float(contact_weighted_speed(clean, on, FPS).sum() / before) if before > 0 else float("nan")


def _lift(raw, clean, probs, threshold=0.5):
    """The most a foot joint rose above its raw height (mm) on a frame where the head says
    contact (p >= threshold), over the four foot joints; nan where it says none. Until the
    pinned clean-up kept such feet on the floor, a pin out of the leg's reach lifted the
    foot with the stretched leg (up to ~30 cm, BENCHMARKS.md "Round 22"; "Round 23": at most
    2 cm)."""
    from contactprep.skeletons import FOOT_MMM_INDICES

    on = np.asarray(probs) >= threshold  # (T, 4), FOOT_JOINTS order
    feet = list(FOOT_MMM_INDICES)
    up = (clean[:, feet, 1] - raw[:, feet, 1])[on]
    return float(up.max()) if len(up) else float("nan")


def _floors(joints, probs):
    """(floor, grounded floor) of one motion, each over its raw contact-weighted speed:
    joints (T, 21, 3) MMM mm, probs (T, 4) -> two floats (nan where nothing is weighed)."""
    from contactprep.cleanup import contact_weighted_speed, slide_floor

    raw = contact_weighted_speed(joints, probs, FPS).sum()
    if raw <= 0:
        return float("nan"), float("nan")
    return tuple(float(slide_floor(joints, probs, fps=FPS, ceiling=c).sum() / raw) for c in (False, True))


def _path_m(joints):
    """Length of the root's ground path: (T, 21, 3) MMM mm -> metres (MMM units / 1000)."""
    return float(np.linalg.norm(np.diff(joints[:, 0, [0, 2]], axis=0), axis=-1).sum() / MM_PER_M)


def branch_motions(model, item):
    """One motion through both branches of ``model`` (contact head on): the decoder fed the
    motion encoder's mean (``Temos.reconstruct``), and one text draw seeded by the motion's
    id (crc32), as numpy ``(joints (T, 21, 3) MMM mm, contact probabilities (T, 4))`` per
    branch: a dict with keys "motion" and "text"."""
    import zlib

    import torch

    from contactprep.features import features_to_joints

    T = item.n_frames
    with torch.no_grad():
        feats, logits = model.reconstruct(item.feats[None])  # de-normalised
        out = {"motion": (features_to_joints(feats)[0], torch.sigmoid(logits[0]))}
        gen = torch.Generator().manual_seed(zlib.crc32(item.id.encode()))
        feats, logits = model.sample([item.texts[0]], [T], generator=gen)  # de-normalised
        out["text"] = (features_to_joints(feats)[0], torch.sigmoid(logits[0]))
    return {k: (j.numpy().astype(np.float64), p.numpy().astype(np.float64)) for k, (j, p) in out.items()}


def branches(checkpoint, shards, min_travel_m=1.0):
    """Per train/val motion of ``shards`` whose root travels ``min_travel_m`` or more: a dict
    with split, id, description, travel (m) and, per branch ("motion", "text", as
    :func:`branch_motions`), its travel, ``floors`` (:func:`_floors`) and ``contact`` (the
    share of frame-channel pairs at p >= 0.5); printed as it goes."""
    from contactprep.data import load_motions
    from contactprep.features import features_to_joints
    from contactprep.model.checkpoint import load_checkpoint

    model, _ = load_checkpoint(checkpoint)
    model.eval()
    if not model.cfg.n_contacts:
        raise SystemExit(f"{checkpoint}: a plain TEMOS model (no contact head) predicts no contacts")
    data = load_motions(shards, splits=("train", "val"))
    rows = []
    for split, items in data.splits.items():
        for it in items:
            travel = _path_m(features_to_joints(it.feats).numpy().astype(np.float64))
            if travel < min_travel_m:
                continue
            row = {"split": split, "id": it.id, "description": it.texts[0], "travel": travel}
            for name, (j, p) in branch_motions(model, it).items():
                row[name] = {"travel": _path_m(j), "floors": _floors(j, p), "contact": float(np.mean(p >= 0.5))}
            rows.append(row)
            print(f"{split:<5} {it.id:<8} {it.texts[0][:30]:<30} {travel:4.1f} m | " + " | ".join(
                f"{b} {row[b]['travel']:4.1f} m floor {row[b]['floors'][0]:5.2f} grounded "
                f"{row[b]['floors'][1]:5.2f} p>=0.5 {row[b]['contact']:4.0%}" for b in ("motion", "text")),
                flush=True)
    return rows


def batching(texts, samples, seed, repeats):
    """``footfit.fit_clean_many`` on ``texts`` x ``samples`` sliding motions (each text a length
    drawn from 25-125 frames, 2-10 s, as ``evaluate`` draws ``samples`` motions at each test
    motion's length), solved as this release does (sorted by length, padded batches of up to
    ``BATCH_FRAMES`` frames) beside the previous release's batches (one per length, at most 64
    motions: ``fit_clean_many(..., batch=64)`` called on each length's motions alone),
    alternately, ``repeats`` times."""
    from contactprep.footfit import BATCH_FRAMES, fit_clean_many

    rng = np.random.default_rng(seed)
    joints, probs = [], []
    for i in range(texts):
        T = int(rng.integers(25, 126))
        for k in range(samples):
            truth, contacts = truth_motion(KINDS[(i + k) % len(KINDS)], rng, seconds=T / FPS + 0.5)
            truth, contacts = truth[:T], contacts[:T]
            joints.append(inject_sliding(truth, contacts, rng))
            probs.append(predicted(contacts, rng))
    groups = {}
    for i, j in enumerate(joints):
        groups.setdefault(len(j), []).append(i)
    frames = sum(len(j) for j in joints)
    print(f"{len(joints)} motions ({texts} lengths x {samples}), {frames} frames; batches of up to {BATCH_FRAMES} "
          f"padded frames (before: one a length, up to 64 motions)")
    times = {"padded": [], "by length": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        padded = fit_clean_many(joints, probs, fps=FPS)
        times["padded"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        by_length = [None] * len(joints)
        for ids in groups.values():
            group = fit_clean_many([joints[i] for i in ids], [probs[i] for i in ids], fps=FPS, batch=64)
            for i, m in zip(ids, group):
                by_length[i] = m
        times["by length"].append(time.perf_counter() - t0)
    for name, ts in times.items():
        print(f"{name:>10}: median {np.median(ts):6.1f} s ({min(ts):.1f}-{max(ts):.1f}), "
              f"{1000 * np.median(ts) / len(joints):5.0f} ms a motion")
    diff = max(float(np.abs(a - b).max()) for a, b in zip(padded, by_length))
    ratio = np.median(times["by length"]) / np.median(times["padded"])
    print(f"padded batches {ratio:.2f}x faster than one batch a length; the same motions to {diff:.2g} mm")
    return times


def timing(n_motions, seed, repeats):
    """Seconds a motion of ``clean_feet``, ``fit_clean`` and ``cleanup_effect(floor=True)``,
    each motion alone on one thread (``torch.set_num_threads(1)``), ``repeats`` times each."""
    import torch

    from contactprep.cleanup import clean_feet, cleanup_effect
    from contactprep.footfit import fit_clean

    torch.set_num_threads(1)
    motions = []
    for i in range(n_motions):
        rng = np.random.default_rng([seed, i])
        truth, contacts = truth_motion(KINDS[i % len(KINDS)], rng)
        motions.append((inject_sliding(truth, contacts, rng), predicted(contacts, rng)))
    stages = {"clean_feet": lambda r, p: clean_feet(r, p, fps=FPS),
              "fit_clean": lambda r, p: fit_clean(r, p, fps=FPS),
              "floors": lambda r, p: cleanup_effect(r, r, p, FPS, floor=True)}
    fit_clean(*motions[0], fps=FPS)  # torch's first call pays for its set-up
    per = {name: [] for name in stages}
    for raw, probs in motions:
        for name, fn in stages.items():
            ts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                fn(raw, probs)
                ts.append(time.perf_counter() - t0)
            per[name].append(float(np.median(ts)))
    print(f"{n_motions} motions of {len(motions[0][0])} frames ({SECONDS:g} s at {FPS} fps), "
          f"one at a time, one thread, median of {repeats} runs each")
    for name, ts in per.items():
        print(f"{name:>10}: median {np.median(ts):7.3f} s a motion ({min(ts):.3f}-{max(ts):.3f}), "
              f"{sum(ts):.2f} s in all")
    return per


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--motions", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--generated", help="folder written by generate --clean-feet")
    ap.add_argument("--fit", action="store_true",
                    help="with --generated: the fitted clean-up (footfit.fit_clean) beside the pinned one")
    ap.add_argument("--shifted", action="store_true",
                    help="with --generated: both clean-ups of the motions moved 1.2 m along the floor")
    ap.add_argument("--batching", action="store_true",
                    help="time the fit's batches on motions of many lengths (--texts x --samples)")
    ap.add_argument("--texts", type=int, default=12)
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--timing", action="store_true",
                    help="seconds a motion of the clean-up, the fit and the floors, one thread")
    ap.add_argument("--branches", metavar="CKPT", help="checkpoint whose two branches to compare")
    ap.add_argument("--shards", help="with --branches: the shards it was trained on")
    args = ap.parse_args(argv)
    if (args.fit or args.shifted) and not args.generated:
        ap.error("--fit and --shifted go with --generated")
    if args.shifted:
        return shifted(args.generated)
    if args.generated:
        return generated(args.generated, fit=args.fit)
    if args.timing:
        return timing(args.motions, args.seed, args.repeats)
    if args.batching:
        return batching(args.texts, args.samples, args.seed, args.repeats)
    if args.branches:
        if not args.shards:
            ap.error("--branches needs --shards")
        return branches(args.branches, args.shards)
    rows = {k: [] for k in KINDS}
    for i in range(args.motions):
        kind = KINDS[i % len(KINDS)]
        rng = np.random.default_rng([args.seed, i])
        truth, contacts = truth_motion(kind, rng)
        rows[kind].append(measure(truth, inject_sliding(truth, contacts, rng), predicted(contacts, rng)))
    head = (f"{'kind':<15}{'n':>3} {'cws clean/raw':>14} {'truth/raw':>10} {'bone max':>9} "
            f"{'APE raw mm':>11} {'APE clean':>10} {'APE chg':>8} {'moved mm':>9} {'root':>5} "
            f"{'drop':>5} {'ms':>5}")
    print(head)
    print("-" * len(head))
    everything = [r for rs in rows.values() for r in rs]
    for name, rs in list(rows.items()) + [("all", everything)]:
        if not rs:
            continue
        m = {k: float(np.mean([r[k] for r in rs])) for k in rs[0]}
        worst_bone = max(r["bone"] for r in rs)
        print(f"{name:<15}{len(rs):>3} {m['cws']:>14.3f} {m['cws_truth']:>10.3f} {worst_bone:>8.2%} "
              f"{m['ape_raw']:>11.1f} {m['ape_clean']:>10.1f} {m['ape_change']:>+8.1%} "
              f"{m['moved']:>9.1f} {max(r['root'] for r in rs):>5.1f} {m['drop']:>5.1f} "
              f"{1000 * m['seconds']:>5.1f}")
    worst = {"cws": max(r["cws"] for r in everything), "bone": max(r["bone"] for r in everything),
             "ape_change": max(r["ape_change"] for r in everything)}
    print(f"worst motion: cws {worst['cws']:.3f} (target <= 0.2), bone {worst['bone']:.2%} "
          f"(<= 2 %), APE change {worst['ape_change']:+.1%} (<= +5 %)")
    return rows


if __name__ == "__main__":
    main()
