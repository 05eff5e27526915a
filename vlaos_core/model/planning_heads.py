"""Planning heads: language / visual plans as token sequences (TokenPlanHead) and image foresight
(ForesightHead). Each has one HeadBlock per VLM decoder layer, layer l conditioned on context list l.

TokenPlanHead serves both the language plan and the visual plan: the visual plan is the same next-token
model over a vocabulary that contains the `<loc_i>` tokens. It has its own embedding, learned positions and
LM head; causal self-attention; greedy generation with a per-layer KV cache.

ForesightHead predicts the goal image's bit labels from a frozen ImageTokenizer, coarse to fine (VAR /
Infinity): all scales form one sequence (1 + 4 + 16 + 64 = 85 tokens for scales (1, 2, 4, 8)) under a
block-causal scale mask, so a token of scale k sees every token of scales <= k. The input at scale 1 is a
start token pooled from the VLM's last-layer context (a masked mean of its values); the input at scale
k > 1 is the reconstruction of scales < k taken to scale k's grid. Every bit of every token of a scale is
predicted at once, 2 logits per bit. Loss: bitwise cross-entropy with each token weighted by
1 / sqrt(area of its scale), normalised, so a scale's total weight grows like sqrt(area) (Infinity's
reweighting by scale: coarse tokens, which shape the whole image, count more per token).
Bitwise Self-Correction (training mode only): the bits of the first `bsc_scales` scales are flipped with a
probability drawn per sample and scale from U(0, bsc_max_flip); later scales' labels are re-quantised from
the residual of the corrupted reconstruction (ImageTokenizer.residual_quantize), so the head learns to fix
earlier mistakes, as it must at inference where it conditions on its own predictions.
"""
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from vlaos_core.config import Config, number, positive, setting

from .action_head import check_contexts
from .blocks import HeadBlock, KVCache, block_causal_mask, check_heads, merge_heads
from .image_tokenizer import ImageTokenizer


@dataclass
class PlanHeadConfig(Config):
    n_layers: int = setting(rule=positive)   # must equal the VLM decoder's layer count
    dim: int = setting(rule=positive)
    n_heads: int = setting(rule=positive)
    vocab_size: int = setting(rule=positive)
    max_len: int = setting(128, positive)    # longest plan, BOS and EOS included
    dropout: float = setting(0.1, number(0.0, 1.0))

    def __post_init__(self):
        super().__post_init__()
        check_heads(self)


class TokenPlanHead(nn.Module):
    def __init__(self, cfg: PlanHeadConfig, context_dims: list[int]):
        super().__init__()
        self.cfg = cfg
        self.context_dims = list(context_dims)
        self.embed = nn.Embedding(cfg.vocab_size, cfg.dim)
        self.pos = nn.Parameter(torch.randn(cfg.max_len, cfg.dim) * 0.02)
        self.blocks = nn.ModuleList(HeadBlock(cfg.dim, cfg.n_heads, self.context_dims, dropout=cfg.dropout)
                                    for _ in range(cfg.n_layers))
        self.norm = nn.LayerNorm(cfg.dim)
        self.lm_head = nn.Linear(cfg.dim, cfg.vocab_size, bias=False)

    def project_contexts(self, contexts_per_layer):
        check_contexts(contexts_per_layer, self.cfg.n_layers, len(self.context_dims), "TokenPlanHead")
        return [block.project_context(contexts) for block, contexts in zip(self.blocks, contexts_per_layer)]

    def run(self, projected, ids, mask):
        """Teacher-forced pass over ids [B, L]: (logits [B, L, V], per-layer own (k, v))."""
        b, length = ids.shape
        if length > self.cfg.max_len:
            raise ValueError(f"TokenPlanHead: plan of {length} tokens exceeds max_len={self.cfg.max_len}")
        if mask.shape != ids.shape:
            raise ValueError(f"TokenPlanHead: mask has shape {tuple(mask.shape)}, expected ids' {tuple(ids.shape)}")
        if int(ids.max()) >= self.cfg.vocab_size or int(ids.min()) < 0:
            raise ValueError(f"TokenPlanHead: token ids must be in [0, vocab_size={self.cfg.vocab_size}), "
                             f"got range [{int(ids.min())}, {int(ids.max())}]")
        causal = torch.ones(length, length, dtype=torch.bool, device=ids.device).tril()
        # Padding keys are hidden; the diagonal stays allowed so a padding query never has an empty row.
        allowed = causal & (mask[:, None, :] | torch.eye(length, dtype=torch.bool, device=ids.device))
        x = self.embed(ids) + self.pos[:length]
        kv = []
        for block, context in zip(self.blocks, projected):
            x, layer_kv = block(x, context, allowed)
            kv.append(layer_kv)
        return self.lm_head(self.norm(x)), kv

    def logits(self, contexts_per_layer, ids, mask):
        return self.run(self.project_contexts(contexts_per_layer), ids, mask)[0]

    def loss_and_plan_contexts(self, contexts_per_layer, ids, mask):
        """One pass giving both the next-token loss and the per-layer (k, v, mask) for explicit planning."""
        logits, kv = self.run(self.project_contexts(contexts_per_layer), ids, mask)
        targets = ids[:, 1:].masked_fill(~mask[:, 1:], -100)
        loss = F.cross_entropy(logits[:, :-1].reshape(-1, logits.shape[-1]), targets.reshape(-1), ignore_index=-100)
        return loss, [(k, v, mask) for k, v in kv]

    def loss(self, contexts_per_layer, ids, mask):
        """Next-token cross-entropy; ids start with BOS, padding (mask False) is not scored."""
        return self.loss_and_plan_contexts(contexts_per_layer, ids, mask)[0]

    def plan_contexts(self, contexts_per_layer, ids, mask):
        """This head's own per-layer (k [B, H, L, dim/H], v, mask [B, L]) for the given plan ids."""
        return self.loss_and_plan_contexts(contexts_per_layer, ids, mask)[1]

    @torch.no_grad()
    def generate(self, contexts_per_layer, bos_id: int, eos_id: int, max_len: int, pad_id: int = 0):
        """Greedy decoding with a KV cache. Returns (ids [B, L'] starting with BOS, mask [B, L'] True up to
        and including each sample's EOS); positions after a sample's EOS hold pad_id. Stops when every
        sample has produced EOS or at max_len tokens (BOS included, capped at cfg.max_len)."""
        projected = self.project_contexts(contexts_per_layer)
        b = projected[0][0].shape[0]
        device = projected[0][0].device
        max_len = min(max_len, self.cfg.max_len)
        ids = torch.full((b, 1), bos_id, dtype=torch.long, device=device)
        done = torch.zeros(b, dtype=torch.bool, device=device)
        mask = torch.ones(b, 1, dtype=torch.bool, device=device)
        caches = [KVCache(context, max_len) for context in projected]
        while ids.shape[1] < max_len and not bool(done.all()):
            x = self.embed(ids[:, -1:]) + self.pos[ids.shape[1] - 1]
            for block, cache in zip(self.blocks, caches):
                x = block.step(x, cache)
            next_id = self.lm_head(self.norm(x))[:, -1].argmax(-1)
            next_id = next_id.masked_fill(done, pad_id)
            mask = torch.cat([mask, ~done[:, None]], dim=1)
            ids = torch.cat([ids, next_id[:, None]], dim=1)
            done = done | (next_id == eos_id)
        return ids, mask


@dataclass
class ForesightHeadConfig(Config):
    n_layers: int = setting(rule=positive)   # must equal the VLM decoder's layer count
    dim: int = setting(rule=positive)
    n_heads: int = setting(rule=positive)
    bsc_max_flip: float = setting(0.3, number(0.0, 0.5))   # a flip probability (Infinity uses up to 0.3)
    bsc_scales: int | None = None  # leading scales whose bits are flipped; None: every scale but the last
    dropout: float = setting(0.1, number(0.0, 1.0))

    def __post_init__(self):
        super().__post_init__()
        check_heads(self)


class ForesightHead(nn.Module):
    def __init__(self, cfg: ForesightHeadConfig, context_dims: list[int], image_tokenizer: ImageTokenizer):
        super().__init__()
        if not image_tokenizer.frozen:
            raise ValueError("ForesightHead: the image tokenizer must be trained and frozen first "
                             "(train_image_tokenizer / ImageTokenizer.load return it frozen)")
        self.cfg = cfg
        self.context_dims = list(context_dims)
        self.tokenizer = image_tokenizer
        tcfg = image_tokenizer.cfg
        self.scales = tcfg.scales
        self.sizes = tcfg.tokens_per_scale
        n_bsc = len(self.scales) - 1 if cfg.bsc_scales is None else cfg.bsc_scales
        if not 0 <= n_bsc <= len(self.scales):
            raise ValueError(f"ForesightHeadConfig.bsc_scales={cfg.bsc_scales}: expected 0..{len(self.scales)}")
        self.n_bsc = n_bsc
        d, n_tokens = cfg.dim, sum(self.sizes)
        self.start = nn.Linear(self.context_dims[0], d)
        self.bits_in = nn.Linear(tcfg.bits, d)
        self.pos = nn.Parameter(torch.randn(n_tokens, d) * 0.02)
        self.scale_embed = nn.Parameter(torch.randn(len(self.scales), d) * 0.02)
        self.register_buffer("scale_of_token", torch.repeat_interleave(
            torch.arange(len(self.scales)), torch.tensor(self.sizes)), persistent=False)
        self.blocks = nn.ModuleList(HeadBlock(d, cfg.n_heads, self.context_dims, dropout=cfg.dropout)
                                    for _ in range(cfg.n_layers))
        self.norm = nn.LayerNorm(d)
        self.bits_out = nn.Linear(d, tcfg.bits * 2)
        area_weight = 1.0 / torch.tensor([float(s) for s in self.scales])[self.scale_of_token]
        self.register_buffer("token_weight", area_weight / area_weight.sum(), persistent=False)

    def project_contexts(self, contexts_per_layer):
        check_contexts(contexts_per_layer, self.cfg.n_layers, len(self.context_dims), "ForesightHead")
        return [block.project_context(contexts) for block, contexts in zip(self.blocks, contexts_per_layer)]

    def start_token(self, contexts_per_layer) -> torch.Tensor:
        """[B, 1, dim]: masked mean over the VLM's last-layer values (the first context of the last layer)."""
        _, v, mask = contexts_per_layer[-1][0]
        values = merge_heads(v)
        weights = mask.to(values.dtype)[:, :, None]
        pooled = (values * weights).sum(1) / weights.sum(1).clamp(min=1.0)
        return self.start(pooled)[:, None]

    def embed(self, start, scale_inputs: list[torch.Tensor], first_scale: int = 0) -> torch.Tensor:
        """Token embeddings for scales first_scale.. : start token (scale 0) and/or bit-grid inputs."""
        parts = ([start] if first_scale == 0 else []) + [self.bits_in(x) for x in scale_inputs]
        x = torch.cat(parts, dim=1)
        offset = sum(self.sizes[:first_scale])
        index = torch.arange(offset, offset + x.shape[1], device=x.device)
        return x + self.pos[index] + self.scale_embed[self.scale_of_token[index]]

    def run(self, projected, start, scale_inputs):
        """One pass over every scale: (logits [B, N, bits, 2], per-layer own (k, v)).

        start [B, 1, dim] (start_token); scale_inputs: for scales 2..K, F_hat_{<k} on scale k's grid."""
        x = self.embed(start, scale_inputs)
        allowed = block_causal_mask(self.sizes, device=x.device)
        kv = []
        for block, context in zip(self.blocks, projected):
            x, layer_kv = block(x, context, allowed)
            kv.append(layer_kv)
        return self.bits_out(self.norm(x)).unflatten(-1, (self.tokenizer.cfg.bits, 2)), kv

    def teacher_forced(self, contexts_per_layer, goal_image):
        """Labels of the goal image (with BSC when training) and the pass over them: (logits, labels, kv)."""
        tok = self.tokenizer
        with torch.no_grad():
            f = tok.features(goal_image)
            flip_prob = None
            if self.training and self.n_bsc > 0 and self.cfg.bsc_max_flip > 0:
                flip_prob = torch.rand(f.shape[0], len(self.scales), device=f.device) * self.cfg.bsc_max_flip
                flip_prob[:, self.n_bsc:] = 0.0
            labels, _, partial = tok.residual_quantize(f, flip_prob)
            scale_inputs = [tok.next_scale_input(partial[k - 1], k) for k in range(1, len(self.scales))]
        logits, kv = self.run(self.project_contexts(contexts_per_layer), self.start_token(contexts_per_layer),
                              scale_inputs)
        return logits, labels, kv

    def loss_and_plan_contexts(self, contexts_per_layer, goal_image):
        logits, labels, kv = self.teacher_forced(contexts_per_layer, goal_image)
        target = torch.cat(labels, dim=1)  # [B, N, bits]
        ce = F.cross_entropy(logits.flatten(0, 2), target.flatten(), reduction="none").view_as(target)
        loss = (ce.mean(-1) * self.token_weight).sum(-1).mean()
        mask = torch.ones(target.shape[:2], dtype=torch.bool, device=target.device)
        return loss, [(k, v, mask) for k, v in kv]

    def loss(self, contexts_per_layer, goal_image):
        """Scale-weighted bitwise cross-entropy of the goal image's labels (goal_image [B, 3, H, W] in [0, 1])."""
        return self.loss_and_plan_contexts(contexts_per_layer, goal_image)[0]

    def plan_contexts(self, contexts_per_layer, goal_image):
        """This head's own per-layer (k, v, mask [B, N]) over the goal image's token sequence."""
        return self.loss_and_plan_contexts(contexts_per_layer, goal_image)[1]

    @torch.no_grad()
    def generate(self, contexts_per_layer, temperature: float = 0.0):
        """Scale by scale with a KV cache: (bit labels per scale [B, s_k^2, bits], image [B, 3, H, W]).

        temperature 0: each bit is its most likely value; > 0: bits are sampled from the tempered logits.
        """
        tok = self.tokenizer
        projected = self.project_contexts(contexts_per_layer)
        x = self.embed(self.start_token(contexts_per_layer), [])
        f_hat = None
        labels, caches = [], [KVCache(context, sum(self.sizes)) for context in projected]
        for k in range(len(self.sizes)):
            if k > 0:
                x = self.embed(None, [tok.next_scale_input(f_hat, k)], first_scale=k)
            for block, cache in zip(self.blocks, caches):   # a scale sees itself and every earlier scale
                x = block.step(x, cache)
            logits = self.bits_out(self.norm(x)).unflatten(-1, (tok.cfg.bits, 2))
            if temperature > 0:
                bits = torch.distributions.Categorical(logits=logits / temperature).sample()
            else:
                bits = logits.argmax(-1)
            labels.append(bits)
            step = tok.upsample(tok.code(bits, k))
            f_hat = step if f_hat is None else f_hat + step
        return labels, tok.decode_features(f_hat).clamp(0, 1)
