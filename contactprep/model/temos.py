"""TEMOS (Petrovich, Black, Varol, ECCV 2022) with the report's foot-contact head, in one file.

A text -> motion VAE (as TEMOS's code really runs):

- text path: frozen Hugging Face encoder's last hidden states (model/text.py) -> ReLU ->
  Linear(hidden, 256) -> a transformer encoder with two learned distribution tokens (mu,
  logvar) prepended, sinusoidal positions, padding masked -> Normal(mu, exp(logvar / 2)).
- motion path (training only): Linear(64, 256) -> the same kind of encoder.
- decoder: queries = positional encodings of T zero vectors, memory = the single latent
  vector, a transformer decoder, Linear(256, 64 + 4): 64 motion features and 4 foot-contact
  logits (FOOT_JOINTS order), or Linear(256, 64) when ``n_contacts == 0`` (plain TEMOS,
  ``--contact-weight 0``). Padded frames are zeroed.
- sizes: latent 256, feed-forward 1024, 6 layers, 4 heads (TEMOS's ``num_head: 6`` never
  reaches its constructors), dropout 0.1, GELU, post-norm layers (PyTorch's default).

Two implementations of the same network, chosen by ``TemosConfig.reference``; their
state dicts have identical keys and shapes, so weights load across (tests check that both
give the same outputs with dropout off):

- fast (default): our own layers, batch-first, self-attention through the fused
  ``F.scaled_dot_product_attention``; both decoder passes (text branch, motion branch) in
  ONE call over a doubled batch; text states come cached from the collate. Exact
  shortcuts and memory savings, none of which changes the function or its gradient:
  (1) cross-attention over a single memory vector is ``out_proj(W_v z + b_v)`` for every
  query (a softmax over one key is 1, so q/k never matter and get zero gradient, as in the
  stock layer); with attention dropout in training each (query, head) keeps or drops its
  one weight, computed as a small (T, heads) x (heads, 256) product.
  (2) the encoders' last layer computes only the two distribution-token rows, the only
  outputs used.
  (3) CPU training with dropout, where PyTorch has no fused attention kernel with dropout:
  attention and feed-forward are custom autograd functions (``_DropoutAttention``,
  ``_FeedForward``; gradients checked against autograd) that keep only their inputs and
  1-byte dropout masks and recompute the softmax / first linear layer in backward: 2.4x
  fewer bytes kept for backward than the stock layers (1.5 vs 3.7 GB at batch 32 x 200).
  (4) training: a stack fed more than ``recompute_above_tokens`` tokens (default 6144, e.g.
  2 branches x 32 x 96 frames in the decoder) recomputes just enough of its first layers in
  backward (``torch.utils.checkpoint``, dropout masks replayed) to keep the others within
  the budget: peak memory stays nearly flat for long batches (2.7 instead of 4.0 GB at
  32 x 200 frames) for ~25% more time on those batches only. None disables it. The
  trainer's CPU steps rarely reach it: they cut a batch into micro-batches of at most
  ``train.MICRO_BATCH_TOKENS`` (4096) decoder tokens, which keeps less and runs faster.
- reference (the TEMOS way, for the benchmark and the parity test): stock
  ``nn.TransformerEncoderLayer`` / ``nn.TransformerDecoderLayer`` in TEMOS's sequence-first
  layout, per-step tokenisation and language-model forward, two decoder calls.

Loss (:func:`temos_losses`), TEMOS's plus the contact terms:
  recon_text + recon_motion                    SmoothL1 on the 64 normalised features
  + 1e-5 (kl_text + kl_motion + kl_text_motion + kl_motion_text)
  + 1e-5 latent                                SmoothL1 between the two sampled latents
  + w_bce (bce_text + bce_motion) + w_vel (vel_text + vel_motion)
with bce = BCE on the contact logits and vel = sum_j sigmoid(c_j) s_j^power, s_j the speed
of decoded foot joint j by central differences; the weights, power and speed unit are a
``contact_loss.ContactLoss`` (presets ``normalised``, the default, ``report`` and ``humor``;
their definitions, derivation and measured effect are in that module's docstring).

TEMOS behaviour kept (the published numbers depend on it):
- KL terms are averaged over the 256 latent dimensions (and the batch), not summed.
- the latent loss compares the two *sampled* latents; nothing of TEMOS's is detached (the
  default contact loss uses its contact probabilities as constants: contact_loss.py).
- the decoders decode sampled latents in training (fact 1); encoders' layers are deep
  copies of one initialised layer, as ``nn.TransformerEncoder`` makes them.
- dropout also on the positional-encoding sums (TEMOS's PositionalEncoding has it).
Fixed (bugs, documented):
- reconstruction and contact means are over REAL frames only: TEMOS's mean includes the
  zero-padded frames, which scales the loss by the batch's fill ratio (about 0.55).
- the heading angular velocity feature is wrapped into (-pi, pi] (contactprep.features).

Generation API (evaluate / generate use it)::

    feats, contact_logits = model.sample(texts, lengths, fact=1.0, mean=False, generator=None)

``texts`` list[str] of B descriptions, ``lengths`` list[int] frames at 12.5 fps; returns
``feats (B, T, 64)`` de-normalised (MMM mm feature space, padded frames 0, T = max length;
``features_to_joints`` turns them into joints) and ``contact_logits (B, T, 4)`` (padded
frames 0; sigmoid -> contact probability) or None for a plain-TEMOS model. ``mean=True``
decodes the distribution mean; otherwise mu + fact * sigma * eps with eps drawn from
``generator`` (a torch.Generator) or the global RNG. The model is run in eval mode.
"""
from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, fields

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from contactprep.features import N_FEATURES
from contactprep.model.contact_loss import ContactLoss, _masked_mean, contact_terms, decoded_foot_speeds
from contactprep.model.text import DEFAULT_TEXT_ENCODER
from contactprep.skeletons import FOOT_JOINTS

KL_WEIGHT = 1e-5
LATENT_WEIGHT = 1e-5


@dataclass
class TemosConfig:
    nfeats: int = N_FEATURES
    n_contacts: int = len(FOOT_JOINTS)  # 0: plain TEMOS
    latent_dim: int = 256
    ff_size: int = 1024
    num_layers: int = 6
    num_heads: int = 4
    dropout: float = 0.1
    activation: str = "gelu"
    text_hidden: int = 384  # the frozen text encoder's hidden size
    text_encoder: str = DEFAULT_TEXT_ENCODER
    reference: bool = False
    max_frames: int = 5000  # positional-encoding table size
    # Fast mode, training: a transformer stack fed more tokens than this (batch x frames;
    # the decoder sees both branches) keeps activations for only that many tokens' worth
    # of layers and recomputes the rest in backward (exact, RNG preserved). None: never.
    recompute_above_tokens: int | None = 6144

    def __post_init__(self):
        if self.latent_dim % self.num_heads:
            raise ValueError(f"latent_dim {self.latent_dim} is not divisible by num_heads {self.num_heads}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TemosConfig":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def sinusoidal_table(n: int, dim: int) -> torch.Tensor:
    """TEMOS/ACTOR sinusoidal positions: (n, dim), sin on even, cos on odd channels."""
    pos = torch.arange(n, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    pe = torch.zeros(n, dim)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div)
    return pe


class PositionalEncoding(nn.Module):
    """x + PE then dropout (TEMOS's). Works on (B, S, D) or, seq_first, on (S, B, D)."""

    def __init__(self, dim, dropout, max_len):
        super().__init__()
        self.dropout = nn.Dropout(dropout)
        self.register_buffer("pe", sinusoidal_table(max_len, dim), persistent=False)

    def forward(self, x, seq_first=False):
        n = x.shape[0] if seq_first else x.shape[1]
        pe = self.pe[:n, None, :] if seq_first else self.pe[None, :n, :]
        return self.dropout(x + pe.to(x.dtype))


# --------------------------------------------------------------------------------------
# Fast layers. Parameter names = those of nn.TransformerEncoderLayer / DecoderLayer.
# --------------------------------------------------------------------------------------
class _DropoutAttention(torch.autograd.Function):
    """softmax(q k^T / sqrt(d) + bias), dropout (weights where ``drop`` is True zeroed, the
    rest scaled by 1 / (1 - p)), times v.

    PyTorch has no fused CPU attention kernel with dropout: its SDPA falls back to plain math
    that keeps the probabilities and their dropped copy (8 bytes per weight) for backward.
    This keeps q, k, v and the dropout mask (1 byte per weight) and recomputes the softmax in
    backward. Same function, same gradient; used only for CPU training with dropout.
    q (B, H, T, d), k / v (B, H, S, d), bias (B, 1, 1, S) additive (-inf at padding) or None,
    drop (B, H, T, S) bool -> (B, H, T, d).
    """

    @staticmethod
    def _probs(q, k, bias):
        s = torch.matmul(q * (q.shape[-1] ** -0.5), k.transpose(-1, -2))
        return torch.softmax(s if bias is None else s.add_(bias), dim=-1)

    @staticmethod
    def forward(ctx, q, k, v, bias, drop, p):
        ctx.save_for_backward(q, k, v, bias, drop)
        ctx.scale = 1.0 / (1.0 - p)
        a = _DropoutAttention._probs(q, k, bias).masked_fill_(drop, 0.0)
        return torch.matmul(a, v * ctx.scale)

    @staticmethod
    def backward(ctx, g):
        q, k, v, bias, drop = ctx.saved_tensors
        a = _DropoutAttention._probs(q, k, bias)  # recomputed, (B, H, T, S)
        g = g * ctx.scale  # the dropout scale, applied on the small side
        gv = torch.matmul(a.masked_fill(drop, 0.0).transpose(-1, -2), g)
        ga = torch.matmul(g, v.transpose(-1, -2)).masked_fill_(drop, 0.0)
        gs = torch._softmax_backward_data(ga, a, -1, a.dtype)
        c = q.shape[-1] ** -0.5
        return torch.matmul(gs, k * c), torch.matmul(gs.transpose(-1, -2), q * c), gv, None, None, None


class _FeedForward(torch.autograd.Function):
    """linear2(dropout(act(linear1(x)))) keeping only x and the dropout mask for backward.

    Autograd would keep linear1's output, the activation and the dropped activation
    (12 bytes per hidden unit); this keeps the 1-byte mask and recomputes linear1 (one GEMM)
    in backward. Same function, same gradient. x (..., D), drop (..., F) bool or None."""

    @staticmethod
    def forward(ctx, x, w1, b1, w2, b2, drop, p, act):
        ctx.save_for_backward(x, w1, b1, w2, drop)
        ctx.scale, ctx.act = 1.0 / (1.0 - p), act
        h = _activation(act)(F.linear(x, w1, b1))
        if drop is not None:
            h.masked_fill_(drop, 0.0)
        return F.linear(h, w2 * ctx.scale, b2)  # the dropout scale folded into the weight

    @staticmethod
    def backward(ctx, g):
        x, w1, b1, w2, drop = ctx.saved_tensors
        x2, g2 = x.reshape(-1, x.shape[-1]), g.reshape(-1, g.shape[-1])
        pre = F.linear(x2, w1, b1)  # recomputed
        h = _activation(ctx.act)(pre)
        gh = g2 @ (w2 * ctx.scale)
        if drop is not None:
            d2 = drop.reshape(-1, drop.shape[-1])
            h.masked_fill_(d2, 0.0)
            gh.masked_fill_(d2, 0.0)
        gw2, gb2 = (g2.t() @ h).mul_(ctx.scale), g2.sum(0)
        if ctx.act == "gelu":
            gpre = torch.ops.aten.gelu_backward(gh, pre)
        else:
            gpre = gh.masked_fill_(pre <= 0, 0.0)
        gx = (gpre @ w1).reshape(x.shape)
        return gx, gpre.t() @ x2, gpre.sum(0), gw2, gb2, None, None, None


def _cpu_autocast() -> bool:
    try:
        return torch.is_autocast_enabled("cpu")
    except TypeError:  # torch < 2.4 takes no device type
        return torch.is_autocast_cpu_enabled()


def _memory_lean(x, weight) -> bool:
    """Use the mask-keeping attention / feed-forward above: CPU training with autograd on.
    (On CUDA the fused SDPA kernels handle dropout themselves and memory is less tight.) Not
    under CPU autocast: their backward recomputes outside autocast and would meet float32
    weights with bf16 activations; the stock layers run then, as they do on CUDA."""
    return (x.device.type == "cpu" and torch.is_grad_enabled() and not _cpu_autocast()
            and (x.requires_grad or weight.requires_grad))


def drop_mask(shape, p, device) -> torch.Tensor:
    """(shape) bool, each True (dropped) with probability p.

    Built from 16-bit random lanes: one 64-bit draw gives four elements, each dropped when
    its lane falls below a threshold t / 2^16. To make the probability p itself, not p
    rounded to 2^-16, t is floor(p 2^16) + 1 with probability frac(p 2^16) (one draw per
    mask) and floor(p 2^16) otherwise: each element's drop probability is exactly p, and the
    elements of one mask are independent given that draw (the shared draw moves the rate of
    the whole mask by at most 2^-16). On these CPUs that is ~3x faster than
    ``torch.rand(shape) < p`` and ~6x ``Tensor.bernoulli_`` (BENCHMARKS.md: the masks'
    random numbers were 14 % of a CPU training step)."""
    if p >= 1:
        return torch.ones(shape, dtype=torch.bool, device=device)
    n = math.prod(shape)
    whole = math.floor(p * 65536)
    # The one draw comes from the CPU generator on any device (no device sync; meta has none).
    t = whole + int(torch.rand((), device="cpu") < p * 65536 - whole)
    lanes = torch.empty((n + 3) // 4, dtype=torch.int64, device=device).random_(-2 ** 63, None)
    return (lanes.view(torch.int16)[:n] < t - 32768).view(shape)


class Dropout(nn.Dropout):
    """nn.Dropout (same math, no parameters) whose CPU training mask comes from
    :func:`drop_mask`; on other devices PyTorch's own (fused) dropout runs."""

    def forward(self, x):
        if not self.training or self.p == 0 or x.device.type != "cpu":
            return super().forward(x)
        return x * ~drop_mask(x.shape, self.p, x.device) * (1.0 / (1.0 - self.p))


def feed_forward(layer, x):
    """linear2(dropout(act(linear1(x)))) of an Encoder/DecoderLayer: (..., D) -> (..., D)."""
    p = layer.dropout.p if layer.training else 0.0
    if not _memory_lean(x, layer.linear1.weight):
        return layer.linear2(layer.dropout(_activation(layer.activation)(layer.linear1(x))))
    drop = None
    if p > 0:
        drop = drop_mask(x.shape[:-1] + (layer.linear1.out_features,), p, x.device)
    return _FeedForward.apply(x, layer.linear1.weight, layer.linear1.bias, layer.linear2.weight,
                              layer.linear2.bias, drop, p, layer.activation)


class SelfAttention(nn.Module):
    """Multi-head self-attention through F.scaled_dot_product_attention, batch first."""

    def __init__(self, dim, heads, dropout):
        super().__init__()
        self.heads, self.dropout = heads, dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * dim, dim))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * dim))
        self.out_proj = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.in_proj_weight)  # as nn.MultiheadAttention
        nn.init.zeros_(self.out_proj.bias)

    def forward(self, x, attn_mask=None, n_query=None):
        """x (B, S, D); attn_mask (B, 1, 1, S) bool True = attend, or None; only the first
        ``n_query`` query rows are computed when given -> (B, n_query or S, D)."""
        B, S, D = x.shape
        h = self.heads
        w, b = self.in_proj_weight, self.in_proj_bias
        if n_query is None:
            q, k, v = F.linear(x, w, b).chunk(3, dim=-1)
        else:
            q = F.linear(x[:, :n_query], w[:D], b[:D])
            k, v = F.linear(x, w[D:], b[D:]).chunk(2, dim=-1)
        q, k, v = (t.unflatten(-1, (h, D // h)).transpose(1, 2) for t in (q, k, v))
        p = self.dropout if self.training else 0.0
        if p > 0 and _memory_lean(x, w):
            bias = None if attn_mask is None else torch.zeros(
                attn_mask.shape, dtype=q.dtype, device=q.device).masked_fill_(~attn_mask, float("-inf"))
            drop = drop_mask((B, h, q.shape[2], S), p, x.device)
            out = _DropoutAttention.apply(q, k, v, bias, drop, p)
        else:
            out = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask, dropout_p=p)
        return self.out_proj(out.transpose(1, 2).flatten(2))


class SingleKeyCrossAttention(SelfAttention):
    """Cross-attention to ONE memory vector per sequence, exactly (see module docstring).
    Same parameters as SelfAttention (and nn.MultiheadAttention), another forward."""

    def forward(self, x, memory):
        """x (B, T, D) queries, memory (B, D) -> (B, T, D), or (B, 1, D) broadcastable when
        no attention dropout applies."""
        B, T, D = x.shape
        h = self.heads
        # Slicing keeps the whole in_proj_weight in the graph: its q/k rows get zero gradient
        # (as in nn.MultiheadAttention), so AdamW and DDP treat it the same.
        v = F.linear(memory, self.in_proj_weight[2 * D:], self.in_proj_bias[2 * D:])  # (B, D)
        if not (self.training and self.dropout > 0):
            return self.out_proj(v)[:, None, :]
        # Per (query, head) the single attention weight 1 is dropped or scaled by 1/(1-p).
        keep = (~drop_mask((B, T, h), self.dropout, x.device)).to(x.dtype) / (1 - self.dropout)
        w_o = self.out_proj.weight.unflatten(1, (h, D // h))  # (D, h, D/h)
        per_head = torch.einsum("bhe,dhe->bhd", v.unflatten(-1, (h, D // h)), w_o)  # (B, h, D)
        return torch.bmm(keep, per_head) + self.out_proj.bias


def _activation(name):
    return {"gelu": F.gelu, "relu": F.relu}[name]


class EncoderLayer(nn.Module):
    """Post-norm transformer encoder layer (nn.TransformerEncoderLayer's math)."""

    def __init__(self, dim, heads, ff, dropout, activation):
        super().__init__()
        self.self_attn = SelfAttention(dim, heads, dropout)
        self.linear1, self.linear2 = nn.Linear(dim, ff), nn.Linear(ff, dim)
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.dropout, self.dropout1, self.dropout2 = (Dropout(dropout) for _ in range(3))
        self.activation = activation

    def forward(self, x, attn_mask=None, n_query=None):
        """(B, S, D) -> (B, n_query or S, D)."""
        res = x if n_query is None else x[:, :n_query]
        x = self.norm1(res + self.dropout1(self.self_attn(x, attn_mask, n_query)))
        return self.norm2(x + self.dropout2(feed_forward(self, x)))


class DecoderLayer(nn.Module):
    """Post-norm transformer decoder layer (nn.TransformerDecoderLayer's math), memory = 1 vector."""

    def __init__(self, dim, heads, ff, dropout, activation):
        super().__init__()
        self.self_attn = SelfAttention(dim, heads, dropout)
        self.multihead_attn = SingleKeyCrossAttention(dim, heads, dropout)
        self.linear1, self.linear2 = nn.Linear(dim, ff), nn.Linear(ff, dim)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.dropout, self.dropout1, self.dropout2, self.dropout3 = (Dropout(dropout) for _ in range(4))
        self.activation = activation

    def forward(self, x, memory, attn_mask=None):
        """x (B, T, D), memory (B, D) -> (B, T, D)."""
        x = self.norm1(x + self.dropout1(self.self_attn(x, attn_mask)))
        x = self.norm2(x + self.dropout2(self.multihead_attn(x, memory)))
        return self.norm3(x + self.dropout3(feed_forward(self, x)))


class Stack(nn.Module):
    """num_layers deep copies of one layer (as nn.TransformerEncoder/Decoder build them)."""

    def __init__(self, layer, num_layers):
        super().__init__()
        self.layers = nn.ModuleList(copy.deepcopy(layer) for _ in range(num_layers))


def _layers_to_recompute(x, n_layers, budget) -> int:
    """How many of a stack's first layers recompute their activations in backward so that
    the rest keep at most ``budget`` tokens' worth: x (N, S, D) -> 0..n_layers."""
    if budget is None or not torch.is_grad_enabled():
        return 0
    tokens = x.shape[0] * x.shape[1]
    if tokens <= budget:
        return 0
    return n_layers - int(n_layers * budget // tokens)


def _attn_mask(mask):
    """(B, S) bool True = real -> (B, 1, 1, S) SDPA mask, or None when nothing is padded."""
    return None if bool(mask.all()) else mask[:, None, None, :]


def _transformer(cfg: TemosConfig, *, decoder: bool) -> nn.Module:
    """cfg.num_layers encoder or decoder layers: PyTorch's stock modules with cfg.reference
    (TEMOS's code), else this module's fast layers (same parameters, same initialisation)."""
    args = (cfg.latent_dim, cfg.num_heads, cfg.ff_size, cfg.dropout, cfg.activation)
    if cfg.reference and decoder:
        return nn.TransformerDecoder(nn.TransformerDecoderLayer(*args), cfg.num_layers)
    if cfg.reference:
        return nn.TransformerEncoder(nn.TransformerEncoderLayer(*args), cfg.num_layers,
                                     enable_nested_tensor=False)
    return Stack((DecoderLayer if decoder else EncoderLayer)(*args), cfg.num_layers)


# --------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------
class VAEEncoder(nn.Module):
    """ACTOR-style encoder: [mu_token, logvar_token, x_1..x_S] -> (mu, logvar) each (B, D)."""

    def __init__(self, cfg: TemosConfig):
        super().__init__()
        d = cfg.latent_dim
        self.reference = cfg.reference
        self.recompute_above_tokens = cfg.recompute_above_tokens
        self.mu_token = nn.Parameter(torch.randn(d))
        self.logvar_token = nn.Parameter(torch.randn(d))
        self.transformer = _transformer(cfg, decoder=False)

    def forward(self, x, mask, pos):
        """x (B, S, D) embedded inputs, mask (B, S) bool -> mu (B, D), logvar (B, D)."""
        B = x.shape[0]
        tokens = torch.stack((self.mu_token, self.logvar_token)).to(x.dtype).expand(B, 2, -1)
        aug_mask = torch.cat((torch.ones(B, 2, dtype=torch.bool, device=mask.device), mask), 1)
        if self.reference:  # TEMOS: sequence first, stock layers
            xseq = pos(torch.cat((tokens, x), 1).transpose(0, 1), seq_first=True)
            out = self.transformer(xseq, src_key_padding_mask=~aug_mask)
            return out[0], out[1]
        h = pos(torch.cat((tokens, x), 1))
        attn_mask = _attn_mask(aug_mask)
        layers = self.transformer.layers
        n_recompute = _layers_to_recompute(h, len(layers), self.recompute_above_tokens)
        for i, layer in enumerate(layers):
            n_query = 2 if i == len(layers) - 1 else None
            if i < n_recompute:
                h = checkpoint(layer, h, attn_mask, n_query, use_reentrant=False)
            else:
                h = layer(h, attn_mask, n_query)
        return h[:, 0], h[:, 1]


class MotionDecoder(nn.Module):
    """Latent (N, D) + lengths -> (N, T, nfeats + n_contacts), padded frames zeroed."""

    def __init__(self, cfg: TemosConfig):
        super().__init__()
        self.reference = cfg.reference
        self.recompute_above_tokens = cfg.recompute_above_tokens
        self.transformer = _transformer(cfg, decoder=True)
        self.final_layer = nn.Linear(cfg.latent_dim, cfg.nfeats + cfg.n_contacts)

    def forward(self, z, mask, pos):
        """z (N, D), mask (N, T) bool -> (N, T, nfeats + n_contacts)."""
        N, T = mask.shape
        queries = torch.zeros(N, T, z.shape[1], device=z.device, dtype=z.dtype)
        if self.reference:
            q = pos(queries.transpose(0, 1), seq_first=True)
            out = self.transformer(tgt=q, memory=z[None], tgt_key_padding_mask=~mask).transpose(0, 1)
        else:
            out = pos(queries)
            attn_mask = _attn_mask(mask)
            layers = self.transformer.layers
            n_recompute = _layers_to_recompute(out, len(layers), self.recompute_above_tokens)
            for i, layer in enumerate(layers):
                if i < n_recompute:
                    out = checkpoint(layer, out, z, attn_mask, use_reentrant=False)
                else:
                    out = layer(out, z, attn_mask)
        return self.final_layer(out) * mask[..., None].to(out.dtype)


class Temos(nn.Module):
    """TEMOS + contact head. ``forward(batch)`` is the training forward; ``sample`` generates.

    ``text_model`` (a model.text.FrozenTextEncoder, not a submodule: never in the weights)
    must be attached with :meth:`attach_text_model` before ``sample`` or a reference-mode
    forward. ``feature_mean`` / ``feature_std`` (64,) buffers hold the normalisation.
    """

    def __init__(self, cfg: TemosConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.latent_dim
        self.text_embed = nn.Sequential(nn.ReLU(), nn.Linear(cfg.text_hidden, d))
        self.motion_embed = nn.Linear(cfg.nfeats, d)
        self.text_encoder = VAEEncoder(cfg)
        self.motion_encoder = VAEEncoder(cfg)
        self.decoder = MotionDecoder(cfg)
        self.pos = PositionalEncoding(d, cfg.dropout, cfg.max_frames)
        self.register_buffer("feature_mean", torch.zeros(cfg.nfeats))
        self.register_buffer("feature_std", torch.ones(cfg.nfeats))
        self.text_model = None

    def attach_text_model(self, text_model):
        if text_model.hidden_size != self.cfg.text_hidden:
            raise ValueError(
                f"text encoder {text_model.name!r} has hidden size {text_model.hidden_size}, "
                f"the model was built for {self.cfg.text_encoder!r} ({self.cfg.text_hidden})")
        self.text_model = text_model
        return self

    def set_normalisation(self, mean, std):
        self.feature_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.feature_std.copy_(torch.as_tensor(std, dtype=torch.float32))

    # -- pieces --------------------------------------------------------------------------
    def encode_text(self, hidden, mask):
        """Frozen-encoder states (B, L, H) + mask (B, L) -> mu, logvar (B, D)."""
        return self.text_encoder(self.text_embed(hidden), mask, self.pos)

    def encode_motion(self, feats, mask):
        """Normalised features (B, T, 64) + mask (B, T) -> mu, logvar (B, D)."""
        return self.motion_encoder(self.motion_embed(feats), mask, self.pos)

    def decode(self, z, mask):
        """Latents (N, D), mask (N, T) -> (feats (N, T, 64) normalised, logits (N, T, 4) or None)."""
        out = self.decoder(z, mask, self.pos)
        nf = self.cfg.nfeats
        return out[..., :nf], (out[..., nf:] if self.cfg.n_contacts else None)

    @staticmethod
    def _draw(mu, logvar, generator=None, fact=1.0, eps=None):
        """mu + fact * sigma * eps (the reparameterised sample): (B, D). ``eps`` (B, D): given
        standard-normal draws; otherwise drawn from ``generator``."""
        if eps is None:
            dev = generator.device if generator is not None else mu.device
            eps = torch.randn(mu.shape, generator=generator, device=dev, dtype=mu.dtype)
        elif tuple(eps.shape) != tuple(mu.shape):
            raise ValueError(f"noise must be {tuple(mu.shape)}, got {tuple(eps.shape)}")
        return mu + fact * torch.exp(0.5 * logvar) * eps.to(mu.device, mu.dtype)

    # -- training forward ----------------------------------------------------------------
    def forward(self, batch, generator=None):
        """One training/validation forward. ``batch`` from data.collate (on this device):
        feats (B, T, 64) normalised, mask (B, T), text_hidden (B, L, H) + text_mask (B, L)
        (fast mode) or texts list[str] (reference mode).
        Returns a dict: feats_text / feats_motion (B, T, 64), contacts_text / contacts_motion
        (B, T, 4) or None, mu/logvar_text/motion (B, D), z_text / z_motion (B, D)."""
        mask = batch["mask"]
        if self.cfg.reference:  # TEMOS: tokenise and run the language model every step
            # In float32 like the fast mode's cache, even under the trainer's CUDA bf16 autocast.
            with torch.autocast(mask.device.type, enabled=False):
                hidden, tmask = self.text_model.encode_uncached(batch["texts"])
        else:
            hidden, tmask = batch["text_hidden"], batch["text_mask"]
        mu_t, lv_t = self.encode_text(hidden.to(mask.device), tmask.to(mask.device))
        mu_m, lv_m = self.encode_motion(batch["feats"], mask)
        z_t = self._draw(mu_t, lv_t, generator)
        z_m = self._draw(mu_m, lv_m, generator)
        if self.cfg.reference:  # two decoder calls, one per branch
            f_t, c_t = self.decode(z_t, mask)
            f_m, c_m = self.decode(z_m, mask)
        else:  # both branches in one call over a doubled batch
            f, c = self.decode(torch.cat((z_t, z_m)), torch.cat((mask, mask)))
            B = mask.shape[0]
            f_t, f_m = f[:B], f[B:]
            c_t, c_m = (c[:B], c[B:]) if c is not None else (None, None)
        return {"feats_text": f_t, "feats_motion": f_m, "contacts_text": c_t, "contacts_motion": c_m,
                "mu_text": mu_t, "logvar_text": lv_t, "mu_motion": mu_m, "logvar_motion": lv_m,
                "z_text": z_t, "z_motion": z_m}

    # -- generation ----------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, texts, lengths, *, fact=1.0, mean=False, generator=None, noise=None):
        """Generate motions; see the module docstring. -> (feats (B, T, 64) de-normalised,
        contact_logits (B, T, 4) or None), padded frames 0. ``noise`` (B, D): standard-normal
        draws to use instead of the generator's (evaluate seeds them per text and sample)."""
        if self.text_model is None:
            raise RuntimeError("attach a text encoder first (model.attach_text_model)")
        if len(texts) != len(lengths):
            raise ValueError(f"{len(texts)} texts but {len(lengths)} lengths")
        if len(texts) == 0 or min(lengths) < 1:
            raise ValueError("need at least one text and lengths >= 1")
        was_training = self.training
        self.eval()
        try:
            dev = self.feature_mean.device
            hidden, tmask = self.text_model.encode(list(texts))
            mu, logvar = self.encode_text(hidden.to(dev), tmask.to(dev))
            z = mu if mean else self._draw(mu, logvar, generator, fact, eps=noise)
            lengths = torch.as_tensor(list(lengths), device=dev)
            mask = torch.arange(int(lengths.max()), device=dev)[None, :] < lengths[:, None]
            return self._decode_out(z, mask)
        finally:
            self.train(was_training)

    def _decode_out(self, z, mask):
        """``decode`` as ``sample`` returns it: features de-normalised, padded frames 0."""
        feats, logits = self.decode(z, mask)
        m = mask[..., None].float()
        feats = (feats.float() * self.feature_std + self.feature_mean) * m
        return feats, (logits.float() * m if logits is not None else None)

    @torch.no_grad()
    def reconstruct(self, feats, mask=None):
        """The motion branch, as a diagnostic: de-normalised features (B, T, 64), mask (B, T)
        (None: every frame) -> the decoder fed the motion encoder's mean, as ``sample``
        returns it: (feats (B, T, 64) de-normalised, contact_logits (B, T, 4) or None), padded
        frames 0. What the decoder makes of a motion it is given, beside what it makes of
        the text alone."""
        dev = self.feature_mean.device
        feats = torch.as_tensor(feats, dtype=torch.float32, device=dev)
        if feats.ndim != 3 or feats.shape[-1] != self.cfg.nfeats:
            raise ValueError(f"feats must be (B, T, {self.cfg.nfeats}), got shape {tuple(feats.shape)}")
        if mask is None:
            mask = torch.ones(feats.shape[:2], dtype=torch.bool, device=dev)
        mask = torch.as_tensor(mask, dtype=torch.bool, device=dev)
        if tuple(mask.shape) != tuple(feats.shape[:2]):
            raise ValueError(f"mask must be {tuple(feats.shape[:2])}, got shape {tuple(mask.shape)}")
        was_training = self.training
        self.eval()
        try:
            mu, _ = self.encode_motion((feats - self.feature_mean) / self.feature_std, mask)
            return self._decode_out(mu, mask)
        finally:
            self.train(was_training)


# --------------------------------------------------------------------------------------
# Losses
# --------------------------------------------------------------------------------------
def kl_normal(mu_q, logvar_q, mu_p=None, logvar_p=None):
    """KL(N(mu_q, e^lv_q) || N(mu_p, e^lv_p)) per dimension, (B, D); p = N(0, I) if omitted."""
    if mu_p is None:
        mu_p, logvar_p = torch.zeros_like(mu_q), torch.zeros_like(logvar_q)
    return 0.5 * (torch.exp(logvar_q - logvar_p) + (mu_q - mu_p) ** 2 * torch.exp(-logvar_p)
                  - 1.0 - (logvar_q - logvar_p))


# The names of the terms temos_losses returns (CONTACT_TERMS only with a contact head).
LOSS_TERMS = ("recon_text", "recon_motion", "kl_text", "kl_motion", "kl_text_motion",
              "kl_motion_text", "latent", "total")
CONTACT_TERMS = ("bce_text", "vel_text", "bce_motion", "vel_motion")


def temos_losses(out, batch, *, contact_loss: ContactLoss | None, feature_mean, feature_std):
    """Every loss term (scalars) and their weighted sum ``total``; see the module docstring.
    ``out`` from Temos.forward, ``batch`` with feats (B, T, 64), mask (B, T), contacts (B, T, 4).
    ``contact_loss`` (contact_loss.ContactLoss) weighs the contact terms of a model with a
    contact head (required then; ignored for plain TEMOS)."""
    target, mask = batch["feats"].float(), batch["mask"]
    o = {k: (v.float() if torch.is_tensor(v) else v) for k, v in out.items()}
    L = {}
    for branch in ("text", "motion"):
        recon = F.smooth_l1_loss(o[f"feats_{branch}"], target, reduction="none")  # (B, T, 64)
        L[f"recon_{branch}"] = _masked_mean(recon, mask)
    L["kl_text"] = kl_normal(o["mu_text"], o["logvar_text"]).mean()
    L["kl_motion"] = kl_normal(o["mu_motion"], o["logvar_motion"]).mean()
    L["kl_text_motion"] = kl_normal(o["mu_text"], o["logvar_text"], o["mu_motion"], o["logvar_motion"]).mean()
    L["kl_motion_text"] = kl_normal(o["mu_motion"], o["logvar_motion"], o["mu_text"], o["logvar_text"]).mean()
    L["latent"] = F.smooth_l1_loss(o["z_text"], o["z_motion"])
    if o["contacts_text"] is not None:
        labels = batch["contacts"].float()
        if contact_loss is None:
            raise ValueError("a model with a contact head needs a contact_loss")
        for branch in ("text", "motion"):
            bce, vel = contact_terms(o[f"feats_{branch}"], o[f"contacts_{branch}"], labels, mask,
                                     feature_mean, feature_std, contact_loss)
            L[f"bce_{branch}"], L[f"vel_{branch}"] = bce, vel
    L["total"] = weighted_total(L, contact_loss)
    return L


def weighted_total(L: dict, contact_loss: ContactLoss | None):
    """The loss the optimiser sees, from the terms of :func:`temos_losses` (``total``
    ignored): linear in every term, so terms scaled by a micro-batch's share of their
    denominator sum, over the micro-batches, to the whole batch's total."""
    total = (L["recon_text"] + L["recon_motion"]
             + KL_WEIGHT * (L["kl_text"] + L["kl_motion"] + L["kl_text_motion"] + L["kl_motion_text"])
             + LATENT_WEIGHT * L["latent"])
    if "bce_text" in L:
        total = (total + contact_loss.bce_weight * (L["bce_text"] + L["bce_motion"])
                 + contact_loss.velocity_weight * (L["vel_text"] + L["vel_motion"]))
    return total


def build_model(cfg: TemosConfig | dict) -> Temos:
    """A fresh model from a config (dataclass or its dict)."""
    return Temos(cfg if isinstance(cfg, TemosConfig) else TemosConfig.from_dict(cfg))


__all__ = ["TemosConfig", "Temos", "build_model", "temos_losses", "weighted_total", "kl_normal", "decoded_foot_speeds",
           "contact_terms", "sinusoidal_table", "LOSS_TERMS", "CONTACT_TERMS", "KL_WEIGHT",
           "LATENT_WEIGHT"]
