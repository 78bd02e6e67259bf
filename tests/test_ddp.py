"""Two processes on CPU (gloo) train with DistributedDataParallel: they agree with each other
and with one process that trains on the same global batches."""
import json
import socket

import torch
import torch.multiprocessing as mp

from test_train import TINY, make_records, tiny_text_encoder

# 30 motions, all 200 frames (25 at 12.5 fps): 24 train, 6 val. With equal lengths a rank's
# loss (a mean over its 3 motions' frames) averaged over 2 ranks is the mean over the global
# batch of 6, so DDP's gradient is the one-process gradient up to summation order.
N_RECORDS, FRAMES = 30, 200
# No dropout and no sampling noise (the reparameterised latent is its mean): the only
# randomness left would differ between 1 process and 2 (per-rank streams), not the algorithm.
EXACT = {**TINY, "dropout": 0.0}
STEPS, PER_RANK = 6, 3


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _no_noise():
    from contactprep.model import temos

    temos.Temos._draw = staticmethod(lambda mu, logvar, generator=None, fact=1.0, eps=None: mu)


def _records():
    return make_records(N_RECORDS, min_frames=FRAMES, max_frames=FRAMES + 1)


def _worker(rank, world, port, text_dir, out_dir, weights_dir):
    import os

    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(1)
    import torch.distributed as dist

    from contactprep import train as T

    _no_noise()
    try:
        summary = T.train(_records(), out_dir, text_encoder=text_dir, model_config=EXACT,
                          batch_size=PER_RANK, max_steps=STEPS, device="cpu", quiet=True,
                          seed=7, lr=1e-3, contact_weight=0.1)
        state = summary["model"].state_dict()
        torch.save({"state": state, "steps": summary["steps"], "n_train": summary["n_train"]},
                   f"{weights_dir}/rank{rank}.pt")
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


def _one_process(text_dir, out_dir, batch_size):
    from contactprep import train as T
    from contactprep.model import temos

    real = temos.Temos.__dict__["_draw"]
    _no_noise()
    try:
        s = T.train(_records(), out_dir, text_encoder=text_dir, model_config=EXACT,
                    batch_size=batch_size, max_steps=STEPS, device="cpu", quiet=True, seed=7,
                    lr=1e-3, contact_weight=0.1)
    finally:
        temos.Temos._draw = real
    return {k: v.detach().clone() for k, v in s["model"].state_dict().items()}


def _max_diff(a, b):
    return max(float((a[k].float() - b[k].float()).abs().max()) for k in a)


def test_two_gloo_ranks_equal_one_process_with_the_global_batch(tmp_path):
    """2 ranks x batch 3 == 1 process x batch 6, 6 AdamW steps at lr 1e-3.

    The ranks must end bit-identical to each other (DDP broadcasts and averages). Against one
    process the gradients differ only by float32 summation order (~1e-7 relative), but Adam
    divides each gradient component by its running RMS, so a component whose gradient is
    near zero can move by up to ~lr per step on rounding alone: no bound follows from the
    float epsilon. Measured: max |w| difference 4.3e-5 (DDP vs 1 process), 9.3e-3 for one
    process with batch 3 (what ranks that did not average, or saw only their half, follow).
    The tolerance 3e-4 is 5% of the most a weight can move in 6 steps (6 x lr) and 30x
    below that control, which is asserted too, so the test separates the two."""
    text_dir = tiny_text_encoder(tmp_path / "tinybert")
    port = _free_port()
    mp.spawn(_worker, args=(2, port, text_dir, str(tmp_path / "run"), str(tmp_path)), nprocs=2,
             join=True)
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert r0["steps"] == r1["steps"] == STEPS and r0["n_train"] == 24
    for k, v in r0["state"].items():
        assert torch.equal(v, r1["state"][k]), k
    torch.set_num_threads(1)
    one = _one_process(text_dir, tmp_path / "one", 2 * PER_RANK)
    local = _one_process(text_dir, tmp_path / "local", PER_RANK)
    assert set(one) == set(r0["state"])
    d_ddp, d_local = _max_diff(r0["state"], one), _max_diff(local, one)
    print(f"\nmax |w| difference: DDP vs 1 process {d_ddp:.2e}; batch 3 vs 6 {d_local:.2e}")
    assert d_ddp <= 3e-4, d_ddp
    assert d_local >= 3e-3, d_local
    # The checkpoint (written by rank 0) holds the same weights and both ranks' RNG states.
    ck = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    for k, v in ck["model"].items():
        assert torch.equal(v, r0["state"][k]), k
    assert len(ck["rng_ranks"]) == 2 and ck["train_config"]["world_size"] == 2
    # 24 train motions, global batches of 6: one epoch = 4 steps; step 6 is batch 2 of epoch 2.
    assert (ck["step"], ck["epoch"], ck["batch_in_epoch"]) == (STEPS, 1, 2)
    # Only rank 0 logs: one line per logged step, none twice.
    lines = [json.loads(ln) for ln in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    train_steps = [r["step"] for r in lines if r["split"] == "train"]
    assert train_steps == sorted(set(train_steps)) and train_steps[-1] == STEPS


def test_19_motions_pad_to_20_for_two_ranks(tmp_path):
    """An odd training set is padded by repeating its start (DistributedSampler's rule)."""
    from contactprep.data import BucketBatchSampler

    lengths = [it for it in range(19)]
    ranks = [BucketBatchSampler(lengths, 3, seed=7, num_replicas=2, rank=r) for r in (0, 1)]
    seen = [i for s in ranks for b in s for i, _ in b]
    assert len(seen) == 20 and sorted(set(seen)) == list(range(19))
    assert [s.batches_per_epoch() for s in ranks] == [4, 4]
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
