"""What the contact loss does to generated motion: plain TEMOS against the contact-loss presets
on synthetic shards (the report's Table 2, TEMOS, against its Table 3, TEMOS + contact loss).

One synthetic universe (``contactprep synth``, ``--motions`` motions, ``--universe-seed``)
goes through match and label once. Then, for each configuration and seed, a small model
(``--latent-dim 64 --ff-size 128 --num-layers 2 --num-heads 4``, dropout 0.1, the MiniLM
text encoder, lr 1e-3 and batch 16 so that 60 epochs, 240 steps, train it within the CPU
budget; ``--lr 1e-4 --batch-size 32`` are the trainer's defaults) trains on one thread, two
runs side by side, and is measured:

- motion: CWV (mean of its 4 columns, m/s), APE and AVE of the root joint (m) under the
  protocols (i), (ii), (iii) of ``contactprep evaluate`` on the test split (10 samples),
- contact head, motion branch: F1 of its contacts (probability >= 0.5) against the labels
  of the validation split (every frame and foot channel pooled), the motion encoded by the
  motion encoder and decoded from its distribution mean,
- contact head, generation: for "A person walks forward" and "A person is running" (5
  samples of 62 frames each), the mean foot speed (m/s) on frames and channels with
  predicted contact (>= 0.5) divided by the mean on the others (``speed_ratio``; lower =
  the model plants the feet it says are planted; pooled over both texts, so for a model
  whose motions are still constant in time it compares slow walks with fast runs); and the
  pinned foot clean-up of each
  sample with its own contacts (``generate --clean-feet --pinned``; the fit, ``--clean-feet``'s
  default, would take most of the budget): the worst sample's contact-weighted
  foot speed cleaned / raw (``clean``) and largest change of a bone's median length
  (``clean_bone``),
- ``travel``: the mean ground distance the generated root covers on the test split (first to
  last frame, 3 samples per text) over the references' own; ``travel_loco`` the same over
  the walks, backward walks and runs only (the universe's ``truth/expected.json`` kinds),
  and ``drift`` the mean ground distance (m) the generated root covers on the other kinds
  (stand, crouch, turn, kick, jump: feet planted most of the time), whose references move
  a few centimetres. ``travel`` mixes the two: a loss that stops standing bodies gliding
  lowers it without slowing any walk;
- CWV by kind: ``cwv_loco`` and ``cwv_inplace``, protocol (ii)'s CWV averaged over the test
  motions of each group (the same samples). On locomotion at an unknown phase CWV tracks the
  distance the feet cover, so a cut there that comes with a lower ``travel_loco`` is the
  body slowing down; on the in-place kinds it is sliding (or a gliding body) removed;
- after the clean-up: ``cwv_clean`` and ``ape_clean``, protocol (ii)'s CWV and APE root of
  the same samples cleaned with their own contacts by the pinned clean-up (``contactprep
  evaluate --clean-feet --pinned``).

Once per universe, before any training: the CWV of the test references' own joints with
their own labels, and with their labels at a random phase (``reference_cwv_floor``): what
a generator scores that moves like the data but ignores when the text's feet are planted.
The synthetic walks and runs start in step (``contactprep.synth.gaits``), so a model can
do better than that second figure by stepping in time; a model that does not step can only
go below it by covering less ground (``travel``), which AVE root sees.

Configurations: ``plain`` (``--contact-weight 0``) or a preset name of ``contactprep train
--contact-loss``, optionally with overrides, e.g. ``normalised:velocity_weight=3,power=1``
(any ContactLoss field; the calibration sweep of BENCHMARKS.md is such a list).

Printed: one line per run, a table of medians over the seeds (with min-max of CWV and APE
root), the ratios to plain, and last ``cwv_ratio=<median CWV (ii) of the default / of
plain>``.

    python benchmarks/contact_effect.py            # plain, normalised, report, humor x 3 seeds
    python benchmarks/contact_effect.py --quick    # smoke run: 2 configs, 1 seed, 3 epochs
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from _shards import add_sweep_options, contact_speed_ratio, make_shards  # benchmarks/_shards.py, beside this script

MODEL = {"latent_dim": 64, "ff_size": 128, "num_layers": 2, "num_heads": 4}
LR, BATCH = 1e-3, 16
TEXTS = ("A person walks forward", "A person is running")
PROTOCOLS = ("i", "ii", "iii")
LOCOMOTION = ("walk", "walk_backwards", "run")  # synth kinds whose body travels


def universe_kinds(shards: str) -> dict:
    """id -> synth kind, from the universe ``make_shards`` wrote beside the shards."""
    import json

    return json.loads((Path(shards).parent / "u" / "truth" / "expected.json").read_text())["kinds"]


def parse_config(spec: str):
    """'plain' -> None; anything else as ``contactprep train --contact-loss`` takes it
    ('name' or 'name:field=value,...') -> a ContactLoss."""
    from contactprep.model.contact_loss import contact_loss_from_spec

    if spec == "plain":
        return None
    try:
        return contact_loss_from_spec(spec)
    except ValueError as err:
        raise SystemExit(str(err)) from None


def contact_f1(model, items) -> float:
    """F1 of the motion branch's contacts (``Temos.reconstruct``: decoded from the motion
    encoder's mean) on items."""
    import torch

    tp = fp = fn = 0
    for it in items:
        _, logits = model.reconstruct(it.feats[None])
        pred, truth = torch.sigmoid(logits[0]) >= 0.5, it.contacts.bool()
        tp += int((pred & truth).sum())
        fp += int((pred & ~truth).sum())
        fn += int((~pred & truth).sum())
    return 2 * tp / max(2 * tp + fp + fn, 1)


def generated_contact_figures(model, seed: int) -> dict:
    """On generated motions (``TEXTS``, 5 samples of 62 frames each): ``speed_ratio``, the mean
    foot speed on predicted-contact frames (>= 0.5) over the mean on the others; and what
    ``cleanup.clean_feet`` does to each sample with its own predicted contacts: ``clean``, the
    largest (worst sample's) contact-weighted foot speed cleaned / raw, ``clean_bone``, the
    largest change of any bone's median length (as ``contactprep generate --clean-feet
    --pinned``)."""
    import numpy as np

    from contactprep.cleanup import clean_feet, cleanup_effect
    from contactprep.evaluate import foot_speeds
    from contactprep.generate import generate_motions

    speeds, probs, clean, bone = [], [], [], []
    for r in generate_motions(model, list(TEXTS), samples=5, frames=62, seed=seed, progress=False):
        raw, p = np.asarray(r["joints"], dtype=np.float64), np.asarray(r["contact_prob"])
        speeds.append(foot_speeds(raw[None], [len(raw)])[0])
        probs.append(p)
        effect = cleanup_effect(raw, clean_feet(raw, p), p)
        clean.append(effect["slide_ratio"])
        bone.append(effect["bone_change"])
    return {"speed_ratio": contact_speed_ratio(speeds, probs), "clean": float(max(clean)),
            "clean_bone": float(max(bone))}


def reference_cwv_floor(shards: str, draws: int = 20, seed: int = 0) -> tuple[float, float]:
    """CWV (m/s, mean of the 4 channels) of the test references' own joints: with their own
    labels, and with their labels at a random phase (circularly shifted by a random number of
    frames, ``draws`` times each). The second is what a generator that walks exactly like
    the data, but out of step with it, scores."""
    import numpy as np

    from contactprep.data import open_records
    from contactprep.evaluate import foot_speeds, load_eval_set

    es = load_eval_set(open_records(shards), "test", labelled_only=True)
    rng = np.random.default_rng(seed)
    own, shifted = [], []
    for j, c in zip(es["joints"], es["contacts"]):
        j12, c12 = np.asarray(j)[::8], np.asarray(c)[::8].astype(np.float64)
        s = foot_speeds(j12[None], [len(j12)])[0]
        own.append((c12 * s).mean())
        shifted += [(np.roll(c12, int(rng.integers(1, len(c12))), axis=0) * s).mean()
                    for _ in range(draws)]
    return float(np.mean(own)), float(np.mean(shifted))


def travel_figures(checkpoint: str, shards: str, seed: int, kinds: dict, samples: int = 3) -> dict:
    """Ground distance the generated root covers on the test split (first to last model
    frame, ``samples`` per text): ``travel`` (all motions) and ``travel_loco`` (LOCOMOTION
    kinds) as ratios of the mean to the references' mean, ``drift`` the mean over the other
    kinds in metres."""
    import numpy as np

    from contactprep import evaluate

    model, _, es, _ = evaluate.load_split_model(checkpoint, shards, split="test")
    drawn = evaluate.sample_split(model, es, split="test", samples=samples, seed=seed, progress=False)
    dist = {True: ([], []), False: ([], [])}  # locomotion? -> (generated, reference) in mm
    for kid, j in zip(es["ids"], es["joints"]):
        r = np.asarray(j)[::8][:, 0]
        gen, ref = dist[kinds.get(kid) in LOCOMOTION]
        for g in drawn["samples"][kid]:
            g = np.asarray(g)[::8][:, 0]
            n = min(len(g), len(r))
            gen.append(np.linalg.norm(g[n - 1, [0, 2]] - g[0, [0, 2]]))
            ref.append(np.linalg.norm(r[n - 1, [0, 2]] - r[0, [0, 2]]))
    every_gen, every_ref = dist[True][0] + dist[False][0], dist[True][1] + dist[False][1]
    loco = (float(np.mean(dist[True][0]) / np.mean(dist[True][1])) if dist[True][0]
            else float("nan"))
    drift = float(np.mean(dist[False][0])) / 1000 if dist[False][0] else float("nan")
    return {"travel": float(np.mean(every_gen) / np.mean(every_ref)), "travel_loco": loco,
            "drift": drift}


def cwv_by_kind(checkpoint: str, shards: str, seed: int, kinds: dict, samples: int = 10) -> dict:
    """Protocol (ii)'s CWV (mean of the 4 columns, m/s) over the labelled test motions of the
    LOCOMOTION kinds (``cwv_loco``) and of the others (``cwv_inplace``): each group scored by
    ``metrics.score_samples``, as ``evaluate`` scores the whole split, on the same samples
    (same seed)."""
    from contactprep import evaluate
    from contactprep.metrics import score_samples

    model, _, es, _ = evaluate.load_split_model(checkpoint, shards, split="test", labelled_only=True)
    drawn = evaluate.sample_split(model, es, split="test", samples=samples, seed=seed, progress=False)
    refs, labels = dict(zip(es["ids"], es["joints"])), dict(zip(es["ids"], es["contacts"]))
    out = {}
    for key, loco in (("cwv_loco", True), ("cwv_inplace", False)):
        ids = [k for k in es["ids"] if (kinds.get(k) in LOCOMOTION) == loco]
        res = score_samples({k: drawn["samples"][k] for k in ids}, refs, labels,
                            step=es["steps"][0]) if ids else None
        out[key] = statistics.fmean(res["ii"]["CWV"]) if res and res["ii"]["CWV"] else float("nan")
    return out


def one_run(shards: str, out: str, spec: str, seed: int, epochs: int, model_cfg: dict, lr: float,
            batch_size: int, kinds: dict) -> dict:
    """Train and measure one (configuration, seed); ``kinds`` id -> synth kind."""
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
    from contactprep import evaluate, train
    from contactprep.data import load_motions

    loss = parse_config(spec)
    t0 = time.perf_counter()
    # plain: the default preset scaled by 0 (no contact head), as --contact-weight 0 does.
    res = train.train(shards, out, epochs=epochs, lr=lr, batch_size=batch_size,
                      contact_loss=loss if loss is not None else "normalised",
                      contact_weight=0.0 if loss is None else 1.0, seed=seed, device="cpu",
                      quiet=True, log_every=1000, model_config=model_cfg)
    seconds = time.perf_counter() - t0
    ev = evaluate.evaluate_checkpoint(res["last"], shards, split="test", samples=10, seed=seed,
                                      progress=False)
    row = {"train_s": seconds, **travel_figures(res["last"], shards, seed, kinds),
           **cwv_by_kind(res["last"], shards, seed, kinds)}
    for p in PROTOCOLS:
        row[f"cwv_{p}"] = statistics.fmean(ev[p]["CWV"])
        row[f"ape_{p}"] = ev[p]["APE_root"]
        row[f"ave_{p}"] = ev[p]["AVE_root"]
    row["f1"] = row["speed_ratio"] = row["clean"] = row["clean_bone"] = float("nan")
    row["cwv_clean"] = row["ape_clean"] = float("nan")
    if loss is not None:
        cleaned = evaluate.evaluate_checkpoint(res["last"], shards, split="test", samples=10,
                                               seed=seed, progress=False, clean_feet=True)
        row["cwv_clean"] = statistics.fmean(cleaned["ii"]["CWV"])
        row["ape_clean"] = cleaned["ii"]["APE_root"]
        model, _ = train.load_checkpoint(res["last"])
        row["f1"] = contact_f1(model, load_motions(shards).splits["val"])
        row.update(generated_contact_figures(model, seed))
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--configs", default="plain;normalised;report;humor",
                    help="';'-separated: plain, a preset, or preset:field=value,...")
    ap.add_argument("--default", default="normalised",
                    help="the configuration cwv_ratio compares with plain")
    add_sweep_options(ap, motions=100,
                      quick="a smoke run: plain and the default, seed 0, 3 epochs, 24 motions")
    ap.add_argument("--universe-seed", type=int, default=7)
    ap.add_argument("--num-layers", type=int, default=MODEL["num_layers"])
    ap.add_argument("--lr", type=float, default=LR)
    ap.add_argument("--batch-size", type=int, default=BATCH)
    a = ap.parse_args(argv)
    if a.quick:
        a.configs, a.seeds, a.epochs, a.motions = "plain;normalised", "0", 3, 24
    configs = [c.strip() for c in a.configs.split(";")]
    seeds = [int(s) for s in a.seeds.split(",")]
    for c in configs:
        parse_config(c)  # fail before any training
    model_cfg = dict(MODEL, num_layers=a.num_layers)

    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="contact_effect_") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        shards = make_shards(root, a.motions, a.universe_seed)
        print(f"synth (seed {a.universe_seed}) + match + label of {a.motions} motions: "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
        own, floor = reference_cwv_floor(str(shards))
        print(f"CWV of the test references (m/s, at 12.5 fps): {own:.4f} with their own labels, "
              f"{floor:.4f} with their labels at a random phase", flush=True)
        kinds = universe_kinds(str(shards))
        jobs = {(c, s): (str(shards), str(root / f"run_{i}_{s}"), c, s, a.epochs, model_cfg, a.lr,
                             a.batch_size, kinds)
                for i, c in enumerate(configs) for s in seeds}
        with ProcessPoolExecutor(a.workers, mp_context=get_context("spawn")) as pool:
            futures = {k: pool.submit(one_run, *args) for k, args in jobs.items()}
            rows = {}
            for k, f in futures.items():
                rows[k] = f.result()
                r = rows[k]
                print(f"  {k[0]} seed {k[1]}: cwv_ii {r['cwv_ii']:.4f} ape_ii {r['ape_ii']:.4f} "
                      f"ave_ii {r['ave_ii']:.4f} travel {r['travel']:.3f} (loco {r['travel_loco']:.3f}, "
                      f"drift {r['drift']:.3f} m) cwv loco / in place {r['cwv_loco']:.4f} / "
                      f"{r['cwv_inplace']:.4f} f1 {r['f1']:.3f} speed_ratio {r['speed_ratio']:.3f} "
                      f"clean {r['clean']:.3f} bone {r['clean_bone']:.2%} cleaned: cwv_ii "
                      f"{r['cwv_clean']:.4f} ape_ii {r['ape_clean']:.4f} ({r['train_s']:.0f} s)",
                      flush=True)

    def med(c, key):
        return statistics.median(rows[(c, s)][key] for s in seeds)

    def spread(c, key):
        v = [rows[(c, s)][key] for s in seeds]
        return f"{min(v):.3f}-{max(v):.3f}"

    print(f"\n{a.epochs} epochs, lr {a.lr:g}, batch {a.batch_size}, model {model_cfg}, "
          f"seeds {a.seeds}; medians over seeds "
          f"(CWV m/s, APE/AVE root m; protocols i / ii / iii)")
    cols = ["cwv_i", "cwv_ii", "cwv_iii", "ape_i", "ape_ii", "ape_iii", "ave_i", "ave_ii",
            "ave_iii", "travel", "travel_loco", "drift", "cwv_loco", "cwv_inplace", "f1",
            "speed_ratio", "clean", "clean_bone", "cwv_clean", "ape_clean"]
    print("| config | " + " | ".join(cols) + " | cwv_ii range | ape_ii range |")
    print("|---" * (len(cols) + 3) + "|")
    for c in configs:
        cells = [f"{med(c, k):.3f}" for k in cols]
        print(f"| {c} | " + " | ".join(cells) + f" | {spread(c, 'cwv_ii')} | {spread(c, 'ape_ii')} |")
    if "plain" in configs:
        print("\nratios to plain (medians, protocol ii): CWV / APE root / AVE root / CWV "
              "locomotion / CWV in place / travel locomotion; cleaned CWV / APE root")
        for c in configs:
            if c != "plain":
                keys = ("cwv_ii", "ape_ii", "ave_ii", "cwv_loco", "cwv_inplace", "travel_loco")
                print(f"  {c}: " + " / ".join(f"{med(c, k) / med('plain', k):.2f}" for k in keys)
                      + f"; {med(c, 'cwv_clean') / med('plain', 'cwv_ii'):.2f} / "
                        f"{med(c, 'ape_clean') / med('plain', 'ape_ii'):.2f}")
    print(f"wall time {time.perf_counter() - t_all:.0f} s")
    if "plain" in configs and a.default in configs:
        print(f"cwv_ratio={med(a.default, 'cwv_ii') / med('plain', 'cwv_ii'):.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
