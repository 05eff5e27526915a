"""Transformer building blocks shared by the VLM decoder and every head.

Shapes follow one convention: hidden states [B, T, D]; per-head tensors [B, H, T, head_dim];
boolean masks are True where attention is *allowed*.
"""
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from vlaos_core.config import ConfigError


class RMSNorm(nn.Module):
    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x):
        x_float = x.float()
        normed = x_float * torch.rsqrt(x_float.pow(2).mean(-1, keepdim=True) + self.eps)
        return normed.type_as(x) * self.weight


def check_heads(cfg) -> None:
    """A head config's attention shape: its width splits evenly into its heads."""
    if cfg.dim % cfg.n_heads:
        raise ConfigError(f"{type(cfg).__name__}.dim={cfg.dim}: expected a multiple of n_heads={cfg.n_heads}")


def chunk_loss(error: torch.Tensor, action_is_pad: torch.Tensor) -> torch.Tensor:
    """The mean of a per-entry error [B, chunk, A] over the chunk steps that are not padding."""
    valid = (~action_is_pad).to(error.dtype)[:, :, None]
    return (error * valid).sum() / (valid.sum() * error.shape[-1]).clamp(min=1.0)


def mlp(width: int, hidden: int, layers: int, out: int, dropout: float | None = None) -> nn.Sequential:
    """`layers` x (Linear, ReLU[, Dropout]) then a Linear to `out`: the reference policies' and ReadoutHead's
    regressor."""
    parts = []
    for _ in range(layers):
        parts += [nn.Linear(width, hidden), nn.ReLU()] + ([nn.Dropout(dropout)] if dropout is not None else [])
        width = hidden
    return nn.Sequential(*parts, nn.Linear(width, out))


def rope_tables(positions: torch.Tensor, head_dim: int, base: float = 10000.0):
    """cos/sin tables [*, T, head_dim] for integer positions [*, T] (rotate-half convention, as Qwen2)."""
    inv_freq = 1.0 / (base ** (torch.arange(0, head_dim, 2, device=positions.device).float() / head_dim))
    angles = positions.float()[..., None] * inv_freq
    angles = torch.cat([angles, angles], dim=-1)
    return angles.cos(), angles.sin()


def apply_rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """x [B, H, T, D]; cos/sin [B, T, D] or [T, D]."""
    if cos.dim() == 3:
        cos, sin = cos[:, None], sin[:, None]
    half = x.shape[-1] // 2
    rotated = torch.cat([-x[..., half:], x[..., :half]], dim=-1)
    return (x * cos + rotated * sin).type_as(x)


class SwiGLU(nn.Module):
    """Qwen2.5's MLP: down(silu(gate(x)) * up(x))."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.gate = nn.Linear(dim, hidden, bias=False)
        self.up = nn.Linear(dim, hidden, bias=False)
        self.down = nn.Linear(hidden, dim, bias=False)

    def forward(self, x):
        return self.down(F.silu(self.gate(x)) * self.up(x))


def attention(q, k, v, allowed: torch.Tensor | None = None) -> torch.Tensor:
    """Scaled dot-product attention with grouped-query heads.

    q [B, Hq, Tq, D]; k, v [B, Hkv, Tk, D] with Hq a multiple of Hkv; allowed broadcastable to [B, Hq, Tq, Tk].
    A query row with no allowed key would produce NaN; callers always allow at least one key.
    """
    if k.shape[1] != q.shape[1]:
        repeats = q.shape[1] // k.shape[1]
        k = k.repeat_interleave(repeats, dim=1)
        v = v.repeat_interleave(repeats, dim=1)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=allowed)


def split_heads(x: torch.Tensor, n_heads: int) -> torch.Tensor:
    b, t, d = x.shape
    return x.view(b, t, n_heads, d // n_heads).transpose(1, 2)


def merge_heads(x: torch.Tensor) -> torch.Tensor:
    b, h, t, d = x.shape
    return x.transpose(1, 2).reshape(b, t, h * d)


def block_causal_mask(block_sizes: list[int], device=None) -> torch.Tensor:
    """[N, N] mask over consecutive token blocks: a token sees its own block and every block before it."""
    block_id = torch.cat([torch.full((n,), i, device=device) for i, n in enumerate(block_sizes)])
    return block_id[:, None] >= block_id[None, :]


class HeadBlock(nn.Module):
    """One layer of a head (action or planning head), conditioned on another model's per-layer keys/values.

    The head's own tokens attend to [context keys/values ; their own keys/values]. Context k/v come from the
    VLM decoder layer with the same index (and, for explicit planning, from a planning head's layer); each
    context gets its own linear projection into the head's width, because their widths differ. Contexts
    never attend to the head's tokens: information flows from the backbone into the head only.

    `dropout` acts on the residual branches, not on the attention weights (Qwen2's attention_dropout is 0 too):
    under a mask, dropout on the weights forces PyTorch's unfused CPU attention, and over a 194-token language
    plan that made a language-planning model's training step 2.2x slower (`bench model`).
    """

    def __init__(self, dim: int, n_heads: int, context_dims: list[int], mlp_ratio: int = 4, dropout: float = 0.0):
        super().__init__()
        self.n_heads = n_heads
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.ctx_k = nn.ModuleList(nn.Linear(c, dim) for c in context_dims)
        self.ctx_v = nn.ModuleList(nn.Linear(c, dim) for c in context_dims)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_ratio * dim), nn.GELU(), nn.Linear(mlp_ratio * dim, dim))
        self.drop = nn.Dropout(dropout)

    def project_context(self, contexts):
        """contexts: list of (k [B, Hc, Tc, Dc], v, mask [B, Tc]) -> (k [B, H, sumTc, d], v, mask [B, sumTc]).

        Done once per forward (or once per generation), not once per generated token.
        """
        ks, vs, masks = [], [], []
        for (k, v, mask), proj_k, proj_v in zip(contexts, self.ctx_k, self.ctx_v, strict=True):
            ks.append(split_heads(proj_k(merge_heads(k)), self.n_heads))
            vs.append(split_heads(proj_v(merge_heads(v)), self.n_heads))
            masks.append(mask)
        return torch.cat(ks, dim=2), torch.cat(vs, dim=2), torch.cat(masks, dim=1)

    def forward(self, x, context, self_allowed):
        """x [B, N, dim]; context from project_context; self_allowed [N, N] or [B, N, N] over x's own tokens.

        Returns (x, (k, v)) with (k, v) the layer's own keys/values: what explicit planning exposes."""
        ctx_k, ctx_v, ctx_mask = context
        b, n, _ = x.shape
        q, k, v = self.own_qkv(x)
        if self_allowed.dim() == 2:
            self_allowed = self_allowed.expand(b, -1, -1)
        allowed = torch.cat([ctx_mask[:, None, :].expand(b, n, -1), self_allowed], dim=2)[:, None]
        out = attention(q, torch.cat([ctx_k, k], dim=2), torch.cat([ctx_v, v], dim=2), allowed)
        return self.finish(x, out), (k, v)

    def step(self, x, cache: "KVCache"):
        """One generation step: x [B, n, dim] (one token, or one foresight scale) sees the cache's context and
        every own token so far, its own step's included. Appends its keys/values to the cache."""
        q, k, v = self.own_qkv(x)
        keys, values, allowed = cache.append(k, v)
        return self.finish(x, attention(q, keys, values, allowed))

    def own_qkv(self, x):
        return (split_heads(t, self.n_heads) for t in self.qkv(self.norm1(x)).chunk(3, dim=-1))

    def finish(self, x, attended):
        x = x + self.drop(self.proj(merge_heads(attended)))
        return x + self.drop(self.mlp(self.norm2(x)))


class KVCache:
    """One head layer's keys/values during generation, in buffers allocated once: the projected context, then
    each step's own keys/values written in place after it. (Concatenating the context and the cache at every
    step copied them all per token: a language plan decoded 1.15x slower at batch 8, 1.10x at batch 1.)"""

    def __init__(self, context, capacity: int):
        ctx_k, ctx_v, ctx_mask = context
        b, h, n_context, d = ctx_k.shape
        self.keys = ctx_k.new_empty(b, h, n_context + capacity, d)
        self.values = ctx_v.new_empty(b, h, n_context + capacity, d)
        self.keys[:, :, :n_context], self.values[:, :, :n_context] = ctx_k, ctx_v
        self.allowed = torch.ones(b, 1, 1, n_context + capacity, dtype=torch.bool, device=ctx_k.device)
        self.allowed[:, 0, 0, :n_context] = ctx_mask
        self.length = n_context

    def append(self, k, v):
        """Write k, v [B, H, n, d] after what is held; (keys, values, allowed) over everything held so far."""
        end = self.length + k.shape[2]
        if end > self.keys.shape[2]:
            raise ValueError(f"KVCache: {end - self.length} more tokens exceed its capacity "
                             f"({self.keys.shape[2]} keys with the context)")
        self.keys[:, :, self.length:end], self.values[:, :, self.length:end] = k, v
        self.length = end
        return self.keys[:, :, :end], self.values[:, :, :end], self.allowed[..., :end]


def sinusoidal_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """[B] scalars in [0, 1] (flow-matching time) -> [B, dim] features."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device).float() / half)
    # x1000: the 0..1000 step range these frequencies were designed for in diffusion models.
    angles = 1000.0 * t.float()[:, None] * freqs[None]
    return torch.cat([angles.cos(), angles.sin()], dim=-1)


def spatial_softmax(maps: torch.Tensor) -> torch.Tensor:
    """Keypoints of feature maps [N, K, H, W] -> [N, K, 2]: each map's softmax over its pixels, and the expected
    (y, x) position under it in [-1, 1] (robomimic's and Diffusion Policy's SpatialSoftmax, no temperature)."""
    n, k, h, w = maps.shape
    attention = maps.flatten(2).softmax(-1).view(n, k, h, w)
    ys = torch.linspace(-1, 1, h, device=maps.device, dtype=maps.dtype)
    xs = torch.linspace(-1, 1, w, device=maps.device, dtype=maps.dtype)
    return torch.stack([(attention.sum(3) * ys).sum(2), (attention.sum(2) * xs).sum(2)], dim=-1)


class KeypointEncoder(nn.Module):
    """One camera [N, 3, H, W] in [0, 1] -> [N, 2 * channels]: conv 5x5 stride 2, two 3x3, then each channel's
    spatial-softmax keypoint (y, x): where something is, which is what a policy needs from a frame."""

    def __init__(self, channels: int):
        super().__init__()
        self.convs = nn.Sequential(nn.Conv2d(3, channels, 5, stride=2, padding=2), nn.ReLU(),
                                   nn.Conv2d(channels, channels, 3, padding=1), nn.ReLU(),
                                   nn.Conv2d(channels, channels, 3, padding=1))

    def forward(self, x):
        return spatial_softmax(self.convs(x - 0.5)).flatten(1)
