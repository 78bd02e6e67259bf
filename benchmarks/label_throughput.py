"""Labelling throughput: end to end, per stage, against the straightforward smplx path, memory.

    python benchmarks/label_throughput.py            # full size (>= 500k frames; minutes)
    python benchmarks/label_throughput.py --small    # 60k frames, a quick look

Builds a synthetic universe (SMPL-H body models from ``synth.make_body_model``, AMASS
``*_poses.npz`` at 100/120 fps and KIT-ML CSVs of walking/standing motions, ids from the
bundled manifest), matches it, then measures:

1. end to end: ``label.label_all`` (read npz, FK, contacts, read KIT-ML, write shards) with
   ``--workers`` workers, and with 1 (in process), in AMASS frames per second of wall time;
2. per stage in one process: npz read, fast FK (``body.joints_from_poses`` of the joints the
   contacts read, as ``label`` poses them), contacts (``detect_contacts``), KIT-ML CSV read,
   the record check, shard writing (compression included);
3. the straightforward path on a subset: smplx's full forward pass with all 6890 vertices
   (``body.joints_smplx``, as HuMoR's script does) + the same contact detection;
4. peak memory (``ru_maxrss`` of a fresh subprocess) labelling one long sequence.

Targets: end to end >= 200k frames/s with 2 workers; FK + contacts >= 1M frames/s;
>= 100x the straightforward path; < 1 GB for a 200k-frame sequence.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from contactprep import body, label, match, synth
from contactprep.contacts import CONTACT_JOINTS, detect_contacts
from contactprep.io import amass, kitml, shards
from contactprep.manifest import load_manifest


def gait(t: int, fps: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """A walking-and-standing SMPL-H motion: poses (t, 156), trans (t, 3), z up."""
    poses = rng.normal(size=(t, 156)) * 0.02
    speed = np.repeat(rng.choice([0.0, 1.1, 1.4], size=t // 200 + 1), 200)[:t]  # m/s
    phase = np.cumsum(speed) / fps * 2 * np.pi / 1.1
    swing = np.sin(phase)
    poses[:, 3 + 0] += 0.45 * swing * (speed > 0)          # left hip flexion
    poses[:, 6 + 0] -= 0.45 * swing * (speed > 0)          # right hip
    poses[:, 12 + 0] += 0.5 * np.clip(-swing, 0, None)     # left knee
    poses[:, 15 + 0] += 0.5 * np.clip(swing, 0, None)      # right knee
    heading = np.cumsum(rng.normal(size=t) * 0.002)
    poses[:, 2] = heading
    step = speed / fps
    trans = np.stack([np.cumsum(step * np.cos(heading)), np.cumsum(step * np.sin(heading)),
                      0.92 + 0.015 * np.abs(swing) * (speed > 0)], axis=1)
    return poses, trans


def make_universe(root: Path, total_frames: int, seed: int = 0, lengths=None) -> list[str]:
    """AMASS + KIT-ML + body models totalling ``total_frames``; returns the ids."""
    rng = np.random.default_rng(seed)
    for g in ("male", "female", "neutral"):
        p = root / "body_models/smplh" / g / "model.npz"
        if not p.exists():
            synth.make_body_model(p, g, seed=1)
    man = load_manifest()
    ids, done = [], 0
    for kid, e in sorted(man.items()):
        if done >= total_frames:
            break
        t = int(lengths.pop(0)) if lengths else int(rng.integers(300, 2200))
        fps = 120.0 if e.identifier == "cmu" else 100.0
        sub = "CMU" if e.identifier == "cmu" else "KIT"
        poses, trans = gait(t, fps, rng)
        amass.write_sequence(root / "amass" / sub / e.amass_path, poses, trans,
                             rng.normal(size=16) * 0.5, ("male", "female")[len(ids) % 2], fps)
        # KIT-ML joints: smooth paths around a body's spread (as motion capture is), since
        # the shard coder's speed and size depend on it (white noise gives deflate's LZ77 no
        # repeats to find: 2.65 us a frame to code against 0.44 for smooth joints)
        walk = np.cumsum(rng.normal(size=(t, 21, 3)) * 3.0, axis=0)
        kitml.write_motion(root / "kitml", kid, (walk + rng.normal(size=(1, 21, 3)) * 500).round(2),
                           ["a person walks and stops."])
        ids.append(kid)
        done += t
    recs = match.match_all(root / "kitml", root / "amass", ids=ids, progress=False)
    match.write_matches(root / "matches.jsonl", recs)
    bad = [r for r in recs if r["status"] != "matched"]
    assert not bad, bad[:3]
    return ids


def timed(fn, *a, **k):
    t0 = time.perf_counter()
    out = fn(*a, **k)
    return out, time.perf_counter() - t0


def _cpu() -> float:
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def end_to_end(root: Path, workers: int, out: Path) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    load = os.getloadavg()[0]  # the machine is shared: what else was running matters
    cpu0 = _cpu()
    s, dt = timed(label.label_all, root / "matches.jsonl", root / "kitml", root / "amass",
                  root / "body_models", out, workers=workers, progress=False, quiet=True)
    cpu = _cpu() - cpu0  # parent + its (reaped) workers: what the run cost the machine
    assert not s.errors, s.errors
    return {"workers": workers, "motions": len(s.labelled), "amass_frames": s.amass_frames,
            "seconds": dt, "frames_per_s": s.amass_frames / dt, "cpu_seconds": cpu,
            "frames_per_cpu_s": s.amass_frames / cpu, "load_average_1min": load,
            "shard_mb": sum(p.stat().st_size for p in shards.shard_files(out)) / 1e6}


def stages(root: Path, out: Path) -> dict:
    """Each stage of the labeller in one process over the whole universe."""
    recs = [r for r in match.read_matches(root / "matches.jsonl")]
    models = {g: body.load_model(body.find_model_file(root / "body_models", g))
              for g in ("male", "female")}
    t = dict.fromkeys(("read_npz", "fk", "contacts", "read_kitml", "check", "write"), 0.0)
    frames = 0
    checked = []
    for r in recs:
        seq, dt = timed(amass.read_sequence, root / "amass" / r["amass_path"])
        t["read_npz"] += dt
        joints, dt = timed(body.joints_from_poses, models[seq.gender], seq.poses, seq.trans,
                           seq.betas, only=CONTACT_JOINTS)  # what label poses
        t["fk"] += dt
        c, dt = timed(detect_contacts, joints, seq.fps)
        t["contacts"] += dt
        m, dt = timed(kitml.read_motion, root / "kitml", r["id"])
        t["read_kitml"] += dt
        idx = label.timeline_indices(seq.n_frames, m.n_frames)
        rec = shards.ShardRecord(r["id"], m.joints_mm, c.contacts[idx].astype(np.uint8),
                                 c.foot_heights[idx], m.texts,
                                 dict(amass_path=r["amass_path"], amass_fps=seq.fps,
                                      amass_frames=seq.n_frames, n_frames=m.n_frames,
                                      floor_height=c.floor_height, discard=c.discard,
                                      split="-", gtest=False, status="matched"))
        e, dt = timed(shards.check_record, rec)
        t["check"] += dt
        checked.append(e)
        frames += seq.n_frames
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    t0 = time.perf_counter()
    for i in range(0, len(checked), 64):
        shards.write_shard_file(out / f"shard-{i // 64:05d}.h5", checked[i:i + 64], {"x": 1})
    t["write"] = time.perf_counter() - t0
    res = {"frames": frames, "seconds": t,
           "frames_per_s": {k: frames / v for k, v in t.items()}}
    res["fk_contacts_frames_per_s"] = frames / (t["fk"] + t["contacts"])
    res["one_process_frames_per_s"] = frames / sum(t.values())
    return res, recs, models


def reference(root: Path, recs: list, models: dict, max_frames: int) -> dict:
    """The straightforward path: smplx full forward (all vertices) + contacts, per sequence."""
    import torch

    layers = {g: body.smplx_layer(body.find_model_file(root / "body_models", g), g, 16)
              for g in ("male", "female")}
    frames, t_ref, t_fast = 0, 0.0, 0.0
    for r in recs:
        if frames >= max_frames:
            break
        seq = amass.read_sequence(root / "amass" / r["amass_path"])
        t0 = time.perf_counter()
        j_ref, _ = body.joints_smplx(layers[seq.gender], seq.poses, seq.trans, seq.betas)
        c_ref = detect_contacts(j_ref, seq.fps)
        t_ref += time.perf_counter() - t0
        t0 = time.perf_counter()
        j = body.joints_from_poses(models[seq.gender], seq.poses, seq.trans, seq.betas,
                                   only=CONTACT_JOINTS)
        c = detect_contacts(j, seq.fps)
        t_fast += time.perf_counter() - t0
        agree = float((c.contacts == c_ref.contacts).mean())
        frames += seq.n_frames
    return {"frames": frames, "torch_threads": torch.get_num_threads(),
            "smplx_frames_per_s": frames / t_ref, "fast_frames_per_s": frames / t_fast,
            "speedup": t_ref / t_fast, "label_agreement_last": agree}


MEMORY_CHILD = r"""
import sys, time
from pathlib import Path
from contactprep import label

def hwm_mb():  # peak RSS of this process image (ru_maxrss would include the parent's at fork)
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024

root, out = Path(sys.argv[1]), Path(sys.argv[2])
base = hwm_mb()
t0 = time.perf_counter()
s = label.label_all(root / "matches.jsonl", root / "kitml", root / "amass", root / "body_models",
                    out, workers=1, progress=False, quiet=True)
assert not s.errors, s.errors
print(base, hwm_mb(), s.amass_frames, time.perf_counter() - t0)
"""


def _fk_contacts_worker(args):
    """Time FK + contacts only (npz read outside the clock), in a worker process."""
    root, paths = args
    models, frames, secs = {}, 0, 0.0
    for p in paths:
        seq = amass.read_sequence(root / "amass" / p)
        if seq.gender not in models:
            models[seq.gender] = body.load_model(body.find_model_file(root / "body_models",
                                                                      seq.gender))
        t0 = time.perf_counter()
        j = body.joints_from_poses(models[seq.gender], seq.poses, seq.trans, seq.betas,
                                   only=CONTACT_JOINTS)
        detect_contacts(j, seq.fps)
        secs += time.perf_counter() - t0
        frames += seq.n_frames
    return frames, secs


def fk_contacts_parallel(root: Path, recs: list, workers: int) -> dict:
    """FK + contacts in ``workers`` processes at once, each on its share of the sequences."""
    import multiprocessing as mp

    paths = [r["amass_path"] for r in recs]
    shares = [(root, paths[i::workers]) for i in range(workers)]
    with mp.get_context("spawn").Pool(workers) as pool:
        out = pool.map(_fk_contacts_worker, shares)
    frames = sum(f for f, _ in out)
    wall = max(s for _, s in out)  # the processes run side by side: the slower one bounds
    return {"workers": workers, "frames": frames, "frames_per_s": frames / wall}


def memory(root: Path, frames: int, work: Path) -> dict:
    mroot = work / "memory_universe"
    if not (mroot / "matches.jsonl").exists():
        make_universe(mroot, frames, seed=3, lengths=[frames])
    out = work / "memory_shards"
    shutil.rmtree(out, ignore_errors=True)
    proc = subprocess.run([sys.executable, "-c", MEMORY_CHILD, str(mroot), str(out)],
                          capture_output=True, text=True, check=True)
    base, peak, n, dt = proc.stdout.split()
    return {"frames": int(n), "peak_rss_mb": float(peak), "after_imports_mb": float(base),
            "seconds": float(dt)}


def machine() -> dict:
    model = "?"
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = next(ln.split(":", 1)[1].strip() for ln in out.splitlines()
                     if ln.startswith("Model name"))
    except Exception:
        pass
    return {"nproc": os.cpu_count(), "cpu": model, "load_average": os.getloadavg(), "python": platform.python_version(),
            "numpy": np.__version__, "date": time.strftime("%Y-%m-%d %H:%M")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--small", action="store_true", help="60k frames, 20k-frame memory case")
    ap.add_argument("--frames", type=int, default=None, help="total frames (default 520000)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ref-frames", type=int, default=None,
                    help="frames for the smplx path (default 4000, small 1500)")
    ap.add_argument("--memory-frames", type=int, default=None, help="default 200000")
    ap.add_argument("--work", type=Path, default=None,
                    help="keep the synthetic data here (reused when present)")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    ap.add_argument("--e2e-only", action="store_true", help="only the end-to-end runs")
    ap.add_argument("--prepare", action="store_true",
                    help="only make the synthetic data (into --work), measure nothing")
    args = ap.parse_args(argv)
    frames = args.frames or (60_000 if args.small else 520_000)
    ref_frames = args.ref_frames or (1500 if args.small else 4000)
    mem_frames = args.memory_frames or (20_000 if args.small else 200_000)
    work = args.work or Path(tempfile.mkdtemp(prefix="label_bench_"))
    work.mkdir(parents=True, exist_ok=True)
    root = work / f"universe_{frames}"
    res = {"machine": machine(), "total_frames_requested": frames}
    print(f"machine: {res['machine']}")

    if not (root / "matches.jsonl").exists():
        ids, dt = timed(make_universe, root, frames)
        print(f"made {len(ids)} motions ({frames} frames) in {dt:.0f} s under {root}")

    if args.prepare:
        mroot = work / "memory_universe"
        if not (mroot / "matches.jsonl").exists():
            make_universe(mroot, mem_frames, seed=3, lengths=[mem_frames])
        print(f"data ready under {work}")
        return res
    res["load_average_before"] = os.getloadavg()
    print(f"load average before: {res['load_average_before']}")
    res["end_to_end"] = [end_to_end(root, w, work / f"shards_w{w}")
                         for w in sorted({args.workers, 1}, reverse=True)]
    for e in res["end_to_end"]:
        print(f"end to end, {e['workers']} worker(s): {e['amass_frames']} frames of "
              f"{e['motions']} motions in {e['seconds']:.2f} s = {e['frames_per_s']:,.0f} "
              f"frames/s; {e['cpu_seconds']:.1f} CPU s = {e['frames_per_cpu_s']:,.0f} frames "
              f"per CPU second (shards {e['shard_mb']:.0f} MB; load average "
              f"{e['load_average_1min']:.2f} at the start)")
    if args.e2e_only:
        return _finish(res, args, work)
    st, recs, models = stages(root, work / "shards_stages")
    res["stages"] = st
    print("per stage, one process (frames/s): " + ", ".join(
        f"{k} {v:,.0f}" for k, v in st["frames_per_s"].items()))
    print(f"FK + contacts alone: {st['fk_contacts_frames_per_s']:,.0f} frames/s; all stages in "
          f"one process: {st['one_process_frames_per_s']:,.0f} frames/s")
    par = fk_contacts_parallel(root, recs, args.workers)
    res["fk_contacts_parallel"] = par
    print(f"FK + contacts alone, {par['workers']} processes side by side: "
          f"{par['frames_per_s']:,.0f} frames/s")
    t = st["seconds"]
    no_csv = st["frames"] / (sum(t.values()) - t["read_kitml"])
    res["one_process_without_kitml_csv_frames_per_s"] = no_csv
    print(f"one process, all stages but the KIT-ML CSV parse: {no_csv:,.0f} frames/s "
          f"(the CSV parse alone: {st['frames_per_s']['read_kitml']:,.0f} frames/s)")
    ref = reference(root, recs, models, ref_frames)
    res["reference"] = ref
    print(f"straightforward smplx path (all vertices, torch {ref['torch_threads']} threads) + "
          f"contacts on {ref['frames']} frames: {ref['smplx_frames_per_s']:,.0f} frames/s; fast "
          f"path on the same frames {ref['fast_frames_per_s']:,.0f} frames/s: "
          f"{ref['speedup']:.0f}x")
    mem = memory(root, mem_frames, work)
    res["memory"] = mem
    print(f"peak memory labelling one {mem['frames']}-frame sequence: {mem['peak_rss_mb']:.0f} MB "
          f"(after imports {mem['after_imports_mb']:.0f} MB; {mem['seconds']:.1f} s)")
    return _finish(res, args, work)


def _finish(res, args, work):
    res["load_average_after"] = os.getloadavg()
    print(f"load average after: {res['load_average_after']}")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return res


if __name__ == "__main__":
    main()
