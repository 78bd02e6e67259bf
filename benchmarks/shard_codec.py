"""Does the shard coder earn its lines? Our plane-by-plane deflate against HDF5's own filters.

    python benchmarks/shard_codec.py                 # 200 motions, seed 3, 3 repeats (minutes)
    python benchmarks/shard_codec.py --quick         # 12 motions, 4 coders, 1 worker, 1 repeat

Builds a synthetic universe (``synth`` -> ``match`` -> ``label``, ``--motions``, ``--seed``)
and reads its shards' records back. The coders compared:

- ``ours``: ``io.shard_codec``, byte-shuffled chunks whose float byte planes are deflated
  (level 1) or stored, made by the writer and copied into the file;
- ``zlib1+shuffle@workers``: the same writer-made chunks, but every plane deflated as one
  standard zlib level-1 stream (what the file declares: the bytes HDF5's gzip 1 + shuffle
  filters make), i.e. our coder without ``deflate_planes``;
- h5py's filters (what a plain ``create_dataset(data=...)`` writer
  does): gzip levels 1/4/6 with and without byte shuffle, lzf with and without, and none.

Measured, on the same records, shards and 2048-frame chunks:

- **size**: the shard files' bytes;
- **write**: every shard written with ``shards.write_shard_file`` (encode + HDF5 + fsync);
- **read**: ``open_shards`` and every record read in id order, as ``data.load_motions`` reads
  them (warm page cache);
- **label**: ``contactprep label`` end to end (``label.label_all`` in a fresh process, with 1
  and 2 workers; ``--label`` coders only);
- **load_motions**: the trainer's whole data load (read + features), ours and the best
  standard filter.

Another coder is run through the very same writer (the patches are in ``use_coder``), so
the figures differ by the coding only. Times are CPU seconds (the machine may be shared;
``label`` counts its worker processes too) and wall seconds, medians of ``--repeat`` runs.
The last line is ``codec_label_gain_pct=...``: how much more CPU ``label`` (1 worker) spends
with the best standard filter than with ours, in per cent.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

from contactprep import data, label, match, synth
from contactprep.io import shard_codec, shards

# name -> h5py create_dataset filter arguments; "ours" and the worker-side zlib are special
FILTERS = {"none": {}}
for _level in (1, 4, 6):
    for _shuffle in (True, False):
        FILTERS[f"gzip{_level}{'+shuffle' if _shuffle else ''}"] = {
            "compression": "gzip", "compression_opts": _level, "shuffle": _shuffle}
FILTERS["lzf+shuffle"] = {"compression": "lzf", "shuffle": True}
FILTERS["lzf"] = {"compression": "lzf", "shuffle": False}
WORKER_ZLIB = "zlib1+shuffle@workers"
CODERS = ["ours", WORKER_ZLIB, *FILTERS]
CODER_ENV = "SHARD_CODEC_BENCH_CODER"  # set: label's spawned workers patch themselves too


def use_coder(name: str) -> None:
    """Make ``shards`` write with coder ``name`` from now on (in this process)."""
    if name == "ours":
        return
    if name == WORKER_ZLIB:  # each shuffled chunk as one standard zlib level-1 stream
        shard_codec.deflate_planes = lambda raw, size: zlib.compress(raw, 1)
        return
    filters, write_column = FILTERS[name], shards._write_column

    def write_with_filters(f, column, data):
        if column in ("mmm_joints", "joints", "contacts", "foot_heights"):
            chunks = (min(len(data), shard_codec.CHUNK_FRAMES),) + data.shape[1:]
            f.create_dataset(column, data=data, chunks=chunks, track_times=False, **filters)
        else:  # the record table: as the writer stores it
            write_column(f, column, data)

    shards._write_column = write_with_filters


if os.environ.get(CODER_ENV):  # a label run's process, or one of its spawned workers
    use_coder(os.environ[CODER_ENV])


def timed(fn, repeat: int):
    """(median CPU s, median wall s, last result) of ``repeat`` calls."""
    cpu, wall, out = [], [], None
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        out = fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return statistics.median(cpu), statistics.median(wall), out


def write_all(out: Path, groups: dict, config: dict) -> None:
    """Write every shard (name -> records) and the index into ``out``."""
    entries = {name: shards.write_shard_file(out / name, recs, config, feet=label.SHARD_FEET)
               for name, recs in groups.items()}
    shards.write_index(out, config, entries)


def read_all(folder: Path) -> int:
    """Every record of a folder, read as data.load_motions reads them; frames read."""
    with shards.open_shards(folder) as ss:
        return sum(ss[rid].n_frames for rid in sorted(ss))  # every array and the texts


def write_and_read(root: Path, groups: dict, config: dict, coders, repeat: int) -> dict:
    """{coder: {size_mb, write_cpu_s, write_wall_s, read_cpu_s}}, each coder in a fresh
    process (a coder's patches stay in the process that uses it)."""
    rows = {}
    for name in coders:
        job = {"groups": {n: [str(root / "shards"), [r.id for r in g]] for n, g in groups.items()},
               "out": str(root / f"w-{name}"), "config": config, "repeat": repeat}
        rows[name] = _in_process(name, "--write-job", job)
    return rows


def _in_process(coder: str, flag: str, job: dict) -> dict:
    env = dict(os.environ, **{CODER_ENV: coder})
    res = subprocess.run([sys.executable, __file__, flag, json.dumps(job)], env=env,
                         capture_output=True, text=True, check=False)
    if res.returncode:
        raise RuntimeError(f"{coder} {flag} failed:\n{res.stdout}{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def write_job(job: dict) -> dict:
    out = Path(job["out"])
    out.mkdir(parents=True, exist_ok=True)
    with shards.open_shards(next(iter(job["groups"].values()))[0]) as ref:
        groups = {n: [ref[i] for i in ids] for n, (_, ids) in job["groups"].items()}
    wcpu, wwall, _ = timed(lambda: write_all(out, groups, job["config"]), job["repeat"])
    rcpu, _, frames = timed(lambda: read_all(out), job["repeat"])
    size = sum(p.stat().st_size for p in shards.shard_files(out))
    return {"size_mb": size / 1e6, "write_cpu_s": wcpu, "write_wall_s": wwall,
            "read_cpu_s": rcpu, "frames": frames}


def label_job(job: dict) -> dict:
    """``label_all`` ``repeat`` times into an emptied folder: median CPU (with workers) and wall."""
    u, out = Path(job["u"]), Path(job["out"])
    cpu, wall = [], []
    for _ in range(job["repeat"]):
        for p in out.glob("*"):
            p.unlink()
        r0 = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        w0 = time.perf_counter()
        label.label_all(job["matches"], u / "kitml", u / "amass", u / "body_models", out,
                        workers=job["workers"], progress=False, quiet=True)
        wall.append(time.perf_counter() - w0)
        r1 = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        cpu.append(sum(b.ru_utime + b.ru_stime - a.ru_utime - a.ru_stime for a, b in zip(r0, r1)))
    return {"cpu_s": statistics.median(cpu), "wall_s": statistics.median(wall)}


def measure(root: Path, a) -> tuple[dict, dict]:
    """{coder: row of figures} and facts about the data."""
    u = root / "u"
    synth.make_universe(u, n_motions=a.motions, seed=a.seed, progress=False)
    matches = match.match_all(u / "kitml", u / "amass", progress=False)
    label.label_all(matches, u / "kitml", u / "amass", u / "body_models", root / "shards",
                    workers=1, progress=False, quiet=True)
    with shards.open_shards(root / "shards") as ref:
        groups = {}
        for rid in ref.ids:
            groups.setdefault(ref.info(rid)["shard"], []).append(ref[rid])
        config, frames = ref.config, ref.n_frames
    facts = {"records": sum(map(len, groups.values())), "frames": frames, "shards": len(groups),
             "raw_mb": sum(r.mmm_joints.nbytes + r.contacts.nbytes + r.foot_heights.nbytes
                           for g in groups.values() for r in g) / 1e6}
    rows = write_and_read(root, groups, config, a.coders, a.repeat)
    assert all(r["frames"] == frames for r in rows.values())
    facts["ours_equals_label"] = all(
        (root / "shards" / n).read_bytes() == (root / "w-ours" / n).read_bytes() for n in groups)
    standard = [n for n in a.coders if n in FILTERS and n != "none"]
    best = min(standard, key=lambda n: rows[n]["write_cpu_s"] + rows[n]["read_cpu_s"])
    smallest = min(standard, key=lambda n: rows[n]["size_mb"])
    facts.update(best=best, smallest=smallest)
    for name in dict.fromkeys(["ours", WORKER_ZLIB, best, smallest, "gzip1+shuffle"]):
        for workers in a.label_workers:
            job = {"u": str(u), "matches": matches, "out": str(root / f"l-{name}-{workers}"),
                   "workers": workers, "repeat": a.repeat}
            rows[name][f"label{workers}"] = _in_process(name, "--label-job", job)
    for name in dict.fromkeys(["ours", best]):
        rows[name]["load_cpu_s"] = timed(lambda: data.load_motions(root / f"w-{name}"),
                                         a.repeat)[0]
    return rows, facts


def _label_cells(r: dict) -> list[str]:
    return [f"{r[k]['cpu_s']:.2f} / {r[k]['wall_s']:.2f}" if k in r else "-"
            for k in ("label1", "label2")]


def report(rows: dict, facts: dict) -> None:
    ours = rows["ours"]
    print(f"{facts['records']} records, {facts['frames']} frames in {facts['shards']} shards, "
          f"{facts['raw_mb']:.1f} MB of arrays uncompressed; our rewrite equals label's "
          f"bytes: {facts['ours_equals_label']}")
    print("| coder | size MB | size / ours | write CPU s | write wall s | read CPU s | "
          "label 1 worker CPU / wall s | label 2 workers CPU / wall s | load_motions CPU s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, r in rows.items():
        cells = [f"{r['size_mb']:.2f}", f"{r['size_mb'] / ours['size_mb']:.3f}",
                 f"{r['write_cpu_s']:.3f}", f"{r['write_wall_s']:.3f}", f"{r['read_cpu_s']:.3f}",
                 *_label_cells(r), f"{r['load_cpu_s']:.2f}" if "load_cpu_s" in r else "-"]
        print(f"| {name} | " + " | ".join(cells) + " |")
    best, b = facts["best"], rows[facts["best"]]
    print(f"best standard filter (least write + read CPU): {best}; smallest: {facts['smallest']}")
    print(f"{best} against ours: write {b['write_cpu_s'] - ours['write_cpu_s']:+.3f} s, read "
          f"{b['read_cpu_s'] - ours['read_cpu_s']:+.3f} s, size x{b['size_mb'] / ours['size_mb']:.3f}, "
          f"label (1 worker) {b['label1']['cpu_s'] - ours['label1']['cpu_s']:+.2f} s, "
          f"load_motions {b['load_cpu_s'] - ours['load_cpu_s']:+.2f} s (CPU; + means ours is cheaper)")
    gain = 100.0 * (b["label1"]["cpu_s"] - ours["label1"]["cpu_s"]) / ours["label1"]["cpu_s"]
    print(f"codec_label_gain_pct={gain:.1f}")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--motions", type=int, default=200)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--work", type=Path, default=None, help="folder to work in (default: a temporary one)")
    p.add_argument("--label-workers", default="1,2", help="label runs with these worker counts")
    p.add_argument("--quick", action="store_true", help="12 motions, 4 coders, 1 worker, 1 repeat")
    p.add_argument("--write-job", help=argparse.SUPPRESS)  # one coder's run, in its own process
    p.add_argument("--label-job", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.write_job or a.label_job:
        out = write_job(json.loads(a.write_job)) if a.write_job else label_job(json.loads(a.label_job))
        print(json.dumps(out))
        return
    a.coders, a.label_workers = CODERS, [int(w) for w in a.label_workers.split(",")]
    if a.quick:
        a.motions, a.repeat, a.label_workers = 12, 1, [1]
        a.coders = ["ours", WORKER_ZLIB, "gzip1+shuffle", "lzf+shuffle"]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=a.work) as tmp:
        rows, facts = measure(Path(tmp), a)
    print(f"--motions {a.motions} --seed {a.seed} --repeat {a.repeat}: "
          f"{time.perf_counter() - t0:.0f} s in all")
    report(rows, facts)


if __name__ == "__main__":
    main()
