"""The accelerator path, exercised on the CPU: CUDA's bf16 autocast step, and device placement
(every tensor a step makes follows its inputs' device)."""
import io
import random
import sys
import warnings
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist

sys.path.insert(0, str(Path(__file__).parent))
from test_model import SMALL, FakeText, make_batch  # noqa: E402

from contactprep import runtime as R  # noqa: E402
from contactprep import train as T  # noqa: E402
from contactprep.model import temos as M  # noqa: E402
from contactprep.model.contact_loss import contact_loss_preset  # noqa: E402

LOSS = contact_loss_preset("normalised", reference_speed=0.5)
CPU = torch.device("cpu")


def _run(bf16, steps=30):
    torch.manual_seed(0)
    model = M.build_model(M.TemosConfig(**SMALL, dropout=0.0))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    batch = make_batch()
    return [float(T.train_step(model, batch, opt, contact_loss=LOSS, device=CPU, bf16=bf16)["total"])
            for _ in range(steps)]


def test_bf16_autocast_step_is_finite_and_learns_like_fp32():
    """The step CUDA runs (torch.autocast bf16), on the CPU: 30 AdamW steps from the same
    start. bf16 keeps 8 bits of mantissa, so the losses drift apart by a few 1e-4 relative
    over 30 steps (measured 1e-5 at the end); both must fall by the same amount within 2 %."""
    fp32, bf16 = _run(False), _run(True)
    assert all(torch.isfinite(torch.tensor(bf16)))
    assert bf16[0] == pytest.approx(fp32[0], rel=1e-2)
    assert fp32[-1] < 0.9 * fp32[0]
    assert (bf16[0] - bf16[-1]) == pytest.approx(fp32[0] - fp32[-1], rel=0.02)


def test_bf16_autocast_runs_the_stock_layers():
    """The memory-lean CPU attention / feed-forward recompute in backward outside autocast;
    under CPU autocast they step aside so bf16 activations never meet float32 weights there."""
    x = torch.randn(2, 3, requires_grad=True)
    w = torch.randn(3, 3, requires_grad=True)
    assert M._memory_lean(x, w)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert not M._memory_lean(x, w)


def test_a_step_creates_no_tensor_on_the_default_device():
    """Run a training step and a sampling call with the model and batch on the CPU while the
    default device is "meta": a tensor made without ``device=`` (the usual CUDA placement
    bug) lands on meta and the first op that meets a CPU tensor raises."""
    torch.manual_seed(0)
    model = M.build_model(M.TemosConfig(**SMALL))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    batch = make_batch()
    with torch.device("meta"):
        losses = T.train_step(model, batch, opt, contact_loss=LOSS, device=CPU)
    assert all(v.device == CPU and torch.isfinite(v) for v in losses.values())
    model.attach_text_model(FakeText(batch["text_hidden"], batch["text_mask"]))
    with torch.device("meta"), torch.no_grad():
        feats, logits = model.sample(["a", "b"], [9, 5])
    assert feats.device == CPU and logits.device == CPU and feats.shape == (2, 9, 64)


def _step_grads(micro_tokens):
    torch.manual_seed(0)
    model = M.build_model(M.TemosConfig(**SMALL, dropout=0.0))
    opt = torch.optim.SGD(model.parameters(), lr=0.0)  # the step leaves the weights, keeps .grad
    losses = T.train_step(model, make_batch(), opt, contact_loss=LOSS, device=CPU,
                          micro_tokens=micro_tokens)
    return losses, {n: p.grad for n, p in model.named_parameters()}


def test_micro_batches_give_the_whole_batch_loss_and_gradient(monkeypatch):
    """A batch of 5 motions of 17, 3, 10, 12 and 5 frames (170 decoder tokens) in one pass, in
    3 micro-batches (budget 60 tokens: 17+3, 10+12, 5 frames, each trimmed to its longest)
    and one motion at a time: the same loss terms and gradients up to float32 summation
    order. The latent draw is made deterministic (mu + 0.3 logvar) so that the passes see
    the same latents; dropout is 0."""
    monkeypatch.setattr(M.Temos, "_draw", staticmethod(
        lambda mu, logvar, generator=None, fact=1.0, eps=None: mu + 0.3 * logvar))
    parts = T.micro_batches(make_batch(), 60)
    assert [p["mask"].shape for p, _ in parts] == [(2, 17), (2, 12), (1, 5)]
    assert sum(s["frames"] for _, s in parts) == pytest.approx(1.0)
    assert [s["samples"] for _, s in parts] == [0.4, 0.4, 0.2]
    whole, g_whole = _step_grads(None)
    assert set(whole) == set(M.LOSS_TERMS) | set(M.CONTACT_TERMS)
    for budget in (60, 1):
        split, g_split = _step_grads(budget)
        for k in whole:
            torch.testing.assert_close(split[k], whole[k], rtol=2e-6, atol=1e-9, msg=k)
        for n in g_whole:
            if g_whole[n] is None:
                assert g_split[n] is None, n
            else:
                torch.testing.assert_close(g_split[n], g_whole[n], rtol=1e-5, atol=1e-8, msg=n)


# ---------------------------------------------------------------- edges a wrong version passed (runtime)
def test_auto_is_cuda_exactly_when_cuda_is_available(monkeypatch):
    """'auto' follows torch.cuda.is_available (not always the CPU); 'cuda' without CUDA is
    an error, not a device that fails later."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert R.resolve_device("auto") == torch.device("cuda")
    assert R.resolve_device("cuda:1") == torch.device("cuda", 1)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert R.resolve_device("auto") == torch.device("cpu")
    with pytest.raises(ValueError, match="no CUDA device"):
        R.resolve_device("cuda")


def test_autocast_is_bf16_on_cuda_by_default_and_on_the_cpu_when_asked():
    """bf16=None: autocast on CUDA only; True turns it on on the CPU (in bfloat16, not
    float16), False turns it off on CUDA too."""
    cpu = torch.device("cpu")
    assert isinstance(R.autocast(cpu), nullcontext)
    assert isinstance(R.autocast(cpu, False), nullcontext)
    a = torch.ones(4, 4)
    with R.autocast(cpu, True):
        assert torch.mm(a, a).dtype == torch.bfloat16
    with warnings.catch_warnings():  # a host without CUDA warns that it disables it
        warnings.simplefilter("ignore")
        assert isinstance(R.autocast(torch.device("cuda"), False), nullcontext)
        on = R.autocast(torch.device("cuda"))
    assert isinstance(on, torch.autocast) and on.device == "cuda"
    assert on.fast_dtype == torch.bfloat16


@pytest.fixture
def fake_group(monkeypatch):
    """torch.distributed and CUDA device selection recorded instead of done."""
    calls = {"init": [], "set_device": []}
    monkeypatch.setattr(dist, "is_initialized", lambda: bool(calls["init"]))
    monkeypatch.setattr(dist, "init_process_group", lambda backend: calls["init"].append(backend))
    monkeypatch.setattr(torch.cuda, "set_device", lambda d: calls["set_device"].append(d))
    return calls


def test_a_second_node_s_rank_is_global_and_its_device_local(monkeypatch, fake_group):
    """Under torchrun on the second of two 2-GPU nodes (RANK 3, LOCAL_RANK 1): the rank is
    3 and the device cuda:1 (not the other way round); the group is joined once (NCCL on
    CUDA), not again when it already exists."""
    monkeypatch.setenv("WORLD_SIZE", "4")
    monkeypatch.setenv("RANK", "3")
    monkeypatch.setenv("LOCAL_RANK", "1")
    assert R.setup_distributed(torch.device("cuda")) == (3, 4, torch.device("cuda", 1))
    assert fake_group["set_device"] == [torch.device("cuda", 1)]
    assert fake_group["init"] == ["nccl"]
    assert R.setup_distributed(torch.device("cpu")) == (3, 4, torch.device("cpu"))
    assert fake_group["init"] == ["nccl"]  # already initialised: not joined twice


def test_one_process_is_rank_0_of_1_without_a_group(monkeypatch, fake_group):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert R.setup_distributed(torch.device("cpu")) == (0, 1, torch.device("cpu"))
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.delenv("LOCAL_RANK", raising=False)
    assert R.setup_distributed(torch.device("cpu")) == (1, 2, torch.device("cpu"))
    assert fake_group["init"] == ["gloo"]


def test_seed_everything_seeds_all_three_and_takes_seeds_beyond_32_bits():
    """Each library's own generator seeded alike gives the same draws; NumPy's legacy seed
    takes 32 bits, so 2**32 + 5 seeds it as 5 (instead of a ValueError)."""
    R.seed_everything(2**32 + 5)
    assert random.random() == random.Random(2**32 + 5).random()
    assert np.random.random() == np.random.RandomState(5).random_sample()
    assert torch.equal(torch.rand(3), torch.rand(3, generator=torch.Generator().manual_seed(2**32 + 5)))


def _draws():
    return (random.gauss(0, 1), random.random(), float(np.random.standard_normal()),
            float(np.random.random()), torch.rand(3))


def test_rng_state_comes_back_exactly_through_a_weights_only_load():
    """A state taken mid-stream (a Gaussian cached by Python's and NumPy's generators, NumPy
    part-way through its key) and read back with torch.load(weights_only=True) restores
    every next draw: the cached Gaussians and NumPy's position included."""
    R.seed_everything(11)
    random.gauss(0, 1)           # leaves Python's second Gaussian cached
    np.random.standard_normal()  # leaves NumPy's second Gaussian cached
    np.random.random()
    buf = io.BytesIO()
    torch.save(R.rng_state(), buf)
    want = _draws()
    _draws()
    buf.seek(0)
    R.set_rng_state(torch.load(buf, weights_only=True))
    got = _draws()
    assert got[:4] == want[:4] and torch.equal(got[4], want[4])


def test_a_gpu_checkpoint_s_rng_resumes_on_a_cpu_host(monkeypatch):
    """CUDA states are restored only where CUDA is available: a checkpoint from a GPU run
    resumes on a CPU-only host."""
    def refuse(states):
        raise RuntimeError("no CUDA here")

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "set_rng_state_all", refuse)
    state = R.rng_state()
    state["cuda"] = [torch.zeros(16, dtype=torch.uint8)]
    R.set_rng_state(state)
    assert torch.equal(torch.get_rng_state(), state["torch"])


def test_gather_rng_states_returns_what_every_rank_sent(monkeypatch):
    """Several ranks: the collective's list, in rank order (not this rank's state copied)."""
    sent = []

    def all_gather_object(out, obj):
        sent.append(obj)
        out[:] = [{"rank": r} for r in range(len(out))]

    monkeypatch.setattr(dist, "all_gather_object", all_gather_object)
    assert R.gather_rng_states(3) == [{"rank": 0}, {"rank": 1}, {"rank": 2}]
    assert len(sent) == 1 and set(sent[0]) == {"torch", "cuda", "numpy", "python"}
    assert len(R.gather_rng_states(1)) == 1 and len(sent) == 1  # one process: no collective
