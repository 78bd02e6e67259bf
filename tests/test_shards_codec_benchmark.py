"""benchmarks/shard_codec.py runs in its smallest setting and prints its table and last line
(the figures themselves are BENCHMARKS.md's business, from a full run on a stated machine)."""
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_shard_codec_benchmark_quick():
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "shard_codec.py"), "--quick"],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    out = res.stdout
    assert "our rewrite equals label's bytes: True" in out
    rows = dict(re.findall(r"^\| ([\w+@]+) \| ([0-9.]+) \|", out, re.M))
    assert set(rows) == {"ours", "zlib1+shuffle@workers", "gzip1+shuffle", "lzf+shuffle"}
    # the worker-side zlib chunks are what HDF5's gzip 1 + shuffle filters make: same size
    assert rows["zlib1+shuffle@workers"] == rows["gzip1+shuffle"]
    assert re.search(r"^codec_label_gain_pct=-?[0-9.]+$", out.strip().splitlines()[-1])
