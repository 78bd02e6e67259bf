"""The accelerator path, exercised on the CPU: CUDA's bf16 autocast step, and device placement
(every tensor a step makes follows its inputs' device)."""
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from test_model import SMALL, FakeText, make_batch  # noqa: E402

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
