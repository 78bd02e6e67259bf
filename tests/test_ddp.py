"""Two processes on CPU (gloo) train with DistributedDataParallel and agree on the weights."""
import socket

import torch
import torch.multiprocessing as mp

from test_train import TINY, make_records, tiny_text_encoder


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank, world, port, text_dir, out_dir, weights_dir):
    import os

    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(1)
    import torch.distributed as dist

    from contactprep import train as T

    try:
        summary = T.train(make_records(24), out_dir, text_encoder=text_dir, model_config=TINY,
                          batch_size=3, max_steps=4, device="cpu", quiet=True, seed=7)
        state = summary["model"].state_dict()
        torch.save({"state": state, "steps": summary["steps"], "n_train": summary["n_train"]},
                   f"{weights_dir}/rank{rank}.pt")
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


def test_two_gloo_ranks_end_with_identical_weights(tmp_path):
    text_dir = tiny_text_encoder(tmp_path / "tinybert")
    port = _free_port()
    mp.spawn(_worker, args=(2, port, text_dir, str(tmp_path / "run"), str(tmp_path)), nprocs=2, join=True)
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert r0["steps"] == r1["steps"] == 4
    for k, v in r0["state"].items():
        assert torch.equal(v, r1["state"][k]), k
    # The checkpoint (written by rank 0) holds the same weights and both ranks' RNG states.
    ck = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    for k, v in ck["model"].items():
        assert torch.equal(v, r0["state"][k]), k
    assert len(ck["rng_ranks"]) == 2 and ck["train_config"]["world_size"] == 2
    # 19 train motions, padded to 20 for 2 ranks, global batches of 6: one epoch = 4 steps.
    assert r0["n_train"] == 19 and (ck["step"], ck["epoch"], ck["batch_in_epoch"]) == (4, 1, 0)
    # Only rank 0 logs: one line per logged step, none twice.
    import json

    lines = [json.loads(ln) for ln in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    train_steps = [r["step"] for r in lines if r["split"] == "train"]
    assert train_steps == sorted(set(train_steps)) and train_steps[-1] == 4


def test_torchrun_console_path(tmp_path):
    """The README's `torchrun --nproc-per-node N -m contactprep train ...`, as written (through
    torch's launcher module, 2 CPU processes), on shards made by synth -> match -> label."""
    import json
    import os
    import subprocess
    import sys

    from contactprep import label, match, synth

    u = tmp_path / "u"
    synth.make_universe(u, n_motions=16, seed=1, progress=False)
    label.label_all(match.match_all(u / "kitml", u / "amass", progress=False), u / "kitml",
                    u / "amass", u / "body_models", tmp_path / "shards", progress=False, quiet=True)
    text_dir = tiny_text_encoder(tmp_path / "tinybert")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2",
           "--master-port", str(_free_port()), "-m", "contactprep", "train",
           "--shards", str(tmp_path / "shards"), "--out", str(tmp_path / "run"),
           "--max-steps", "2", "--batch-size", "2", "--device", "cpu", "--text-encoder", text_dir,
           "--latent-dim", "16", "--ff-size", "32", "--num-layers", "1", "--num-heads", "2",
           "--quiet"]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    ckpt = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    assert ckpt["step"] == 2
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert lines, "rank 0 wrote no metrics"
