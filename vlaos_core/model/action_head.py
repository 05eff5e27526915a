"""The action head: a block-wise causal transformer conditioned on the VLM's per-layer keys/values.

Token blocks, in order: [flow-matching time (1)][extra observation tokens (M, optional)][proprio (n_hist)]
[action chunk (chunk)]. The extra tokens are what the head reads beside the VLM: point-cloud tokens, and
`FrameKeypoints`, the VLM's spatial-softmax keypoints of each frame (the plain pixel policy's input). A block sees
itself and every block before it, plus all context (VLM) tokens; the context never sees head tokens (HeadBlock
only lets information flow into the head). Layer l of the head attends to context list l, so the head has
exactly as many layers as the VLM decoder.

Two losses (paper appendix C):
- "l1": behaviour cloning. As in the official code the time token is t = 0 and the "noisy actions" fed to
  the action tokens are all zeros, so one forward pass predicts the chunk.
- "flow": flow matching on the linear path x_t = (1 - t) eps + t a with t ~ U(0, 1) (the paper's equation;
  t = 0 is pure noise, t = 1 the data), velocity target a - eps, MSE. Sampling integrates
  dx/dt = v(x, t) with `flow_steps` Euler steps from t = 0 to 1.
Padded chunk steps (action_is_pad) are left out of both losses.
"""
from dataclasses import dataclass

import torch
import torch.nn as nn

from vlaos_core.config import Config, integer, number, one_of, positive, setting
from vlaos_core.data.demos import KIT_ACTION_DIM, KIT_PROPRIO_DIM
from vlaos_core.spec import ACTION_LOSSES

from .blocks import HeadBlock, block_causal_mask, check_heads, chunk_loss, merge_heads, mlp, sinusoidal_embedding

ACTION_HEADS = ("transformer", "mlp")   # VLAConfig.action_head: the paper's head, or ReadoutHead


@dataclass
class ActionHeadConfig(Config):
    n_layers: int = setting(rule=positive)  # must equal the VLM decoder's layer count (one context list per layer)
    dim: int = setting(rule=positive)
    n_heads: int = setting(rule=positive)
    chunk: int = setting(8, positive)
    action_dim: int = setting(KIT_ACTION_DIM, positive)   # the data's (DemoDataset.action_dim), through VLAConfig
    proprio_dim: int = setting(KIT_PROPRIO_DIM, positive)
    n_hist: int = setting(1, positive)
    loss: str = setting("l1", one_of(ACTION_LOSSES))
    flow_steps: int = setting(10, positive)
    dropout: float = setting(0.1, number(0.0, 1.0))
    direct_tokens: int = setting(0, integer(0), absent=0)   # > 0: that many extra tokens and the proprio also
    # enter every action token's input through one linear map (VLAConfig.direct_inputs)

    def __post_init__(self):
        super().__post_init__()
        check_heads(self)


class FrameKeypoints(nn.Module):
    """The VLM's spatial-softmax keypoints of each image [B, N, 2K] -> one action-head token per image
    [B, N, dim]: where things are, handed to the head as a plain pixel policy reads them, beside the VLM's
    keys and values (which place things only to their 16 px patches)."""

    def __init__(self, keypoints: int, n_images: int, dim: int):
        super().__init__()
        self.project = nn.Linear(2 * keypoints, dim)
        self.position = nn.Parameter(torch.randn(n_images, dim) * 0.02)

    def forward(self, keypoints):
        return self.project(keypoints) + self.position


def check_contexts(contexts_per_layer, n_layers: int, n_contexts: int, who: str):
    """Fail early, with the numbers, when a head gets the wrong per-layer contexts."""
    if len(contexts_per_layer) != n_layers:
        raise ValueError(f"{who}: got contexts for {len(contexts_per_layer)} layers, expected {n_layers} "
                         "(one list of (k, v, mask) per head layer, i.e. per VLM decoder layer)")
    if len(contexts_per_layer[0]) != n_contexts:
        raise ValueError(f"{who}: got {len(contexts_per_layer[0])} contexts per layer, expected {n_contexts} "
                         "(as many as the context_dims the head was built with)")


class ActionHead(nn.Module):
    def __init__(self, cfg: ActionHeadConfig, context_dims: list[int]):
        super().__init__()
        self.cfg = cfg
        self.context_dims = list(context_dims)
        d = cfg.dim
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.proprio_in = nn.Linear(cfg.proprio_dim, d)
        self.action_in = nn.Linear(cfg.action_dim, d)
        # Learned positions: HeadBlock has no RoPE, and history steps / chunk steps must be told apart.
        self.proprio_pos = nn.Parameter(torch.randn(cfg.n_hist, d) * 0.02)
        self.action_pos = nn.Parameter(torch.randn(cfg.chunk, d) * 0.02)
        # An instrument of bench learn's bisection: the action tokens also read the extra tokens and the proprio
        # directly, as the pixel reference's MLP does, not only through attention.
        self.direct_in = nn.Linear(cfg.direct_tokens * d + cfg.n_hist * cfg.proprio_dim, d) \
            if cfg.direct_tokens else None
        self.blocks = nn.ModuleList(HeadBlock(d, cfg.n_heads, self.context_dims, dropout=cfg.dropout)
                                    for _ in range(cfg.n_layers))
        self.norm = nn.LayerNorm(d)
        self.action_out = nn.Linear(d, cfg.action_dim)

    def project_contexts(self, contexts_per_layer):
        """Each layer's contexts projected to the head's width (reused across flow-matching steps)."""
        check_contexts(contexts_per_layer, self.cfg.n_layers, len(self.context_dims), "ActionHead")
        return [block.project_context(contexts) for block, contexts in zip(self.blocks, contexts_per_layer)]

    def hidden_states(self, projected, proprio, noisy_actions, t, extra_tokens=None):
        """Final hidden states of every head token [B, 1 + M + n_hist + chunk, dim], in block order.

        projected: the output of project_contexts.
        """
        cfg = self.cfg
        b = proprio.shape[0]
        if proprio.shape[1:] != (cfg.n_hist, cfg.proprio_dim):
            raise ValueError(f"ActionHead: proprio has shape {tuple(proprio.shape)}, "
                             f"expected [B, n_hist={cfg.n_hist}, proprio_dim={cfg.proprio_dim}]")
        if extra_tokens is None:
            extra_tokens = proprio.new_zeros(b, 0, cfg.dim)
        if extra_tokens.dim() != 3 or extra_tokens.shape[0] != b or extra_tokens.shape[2] != cfg.dim:
            raise ValueError(f"ActionHead: extra_tokens has shape {tuple(extra_tokens.shape)}, "
                             f"expected [B={b}, M, dim={cfg.dim}]")
        time_token = self.time_mlp(sinusoidal_embedding(t, cfg.dim))[:, None]
        proprio_tokens = self.proprio_in(proprio) + self.proprio_pos
        action_tokens = self.action_in(noisy_actions) + self.action_pos
        if self.direct_in is not None:
            if extra_tokens.shape[1] != cfg.direct_tokens:
                raise ValueError(f"ActionHead: {extra_tokens.shape[1]} extra tokens, expected direct_tokens="
                                 f"{cfg.direct_tokens}")
            direct = torch.cat([extra_tokens.flatten(1), proprio.flatten(1)], dim=1)
            action_tokens = action_tokens + self.direct_in(direct)[:, None]
        x = torch.cat([time_token, extra_tokens, proprio_tokens, action_tokens], dim=1)
        allowed = block_causal_mask([1, extra_tokens.shape[1], cfg.n_hist, cfg.chunk], device=x.device)
        for block, context in zip(self.blocks, projected):
            x, _ = block(x, context, allowed)
        return self.norm(x)

    def predict(self, projected, proprio, noisy_actions, t, extra_tokens=None):
        """Action-token outputs [B, chunk, action_dim]: the chunk (l1) or the velocity at (x_t, t) (flow)."""
        h = self.hidden_states(projected, proprio, noisy_actions, t, extra_tokens)
        return self.action_out(h[:, -self.cfg.chunk:])

    def loss(self, contexts_per_layer, proprio, actions, action_is_pad, extra_tokens=None):
        cfg = self.cfg
        if actions.shape[1:] != (cfg.chunk, cfg.action_dim):
            raise ValueError(f"ActionHead: actions have shape {tuple(actions.shape)}, "
                             f"expected [B, chunk={cfg.chunk}, action_dim={cfg.action_dim}]")
        b = actions.shape[0]
        projected = self.project_contexts(contexts_per_layer)
        if cfg.loss == "l1":
            t = actions.new_zeros(b)
            pred = self.predict(projected, proprio, torch.zeros_like(actions), t, extra_tokens)
            error = (pred - actions).abs()
        else:
            t = torch.rand(b, device=actions.device)
            eps = torch.randn_like(actions)
            x_t = (1 - t)[:, None, None] * eps + t[:, None, None] * actions
            pred = self.predict(projected, proprio, x_t, t, extra_tokens)
            error = (pred - (actions - eps)).pow(2)
        return chunk_loss(error, action_is_pad)

    @torch.no_grad()
    def sample(self, contexts_per_layer, proprio, extra_tokens=None, noise=None):
        """Actions [B, chunk, action_dim]. noise: the flow's starting point (default: fresh N(0, I))."""
        cfg = self.cfg
        b = proprio.shape[0]
        shape = (b, cfg.chunk, cfg.action_dim)
        projected = self.project_contexts(contexts_per_layer)
        if cfg.loss == "l1":
            return self.predict(projected, proprio, proprio.new_zeros(shape), proprio.new_zeros(b), extra_tokens)
        x = torch.randn(shape, device=proprio.device) if noise is None else noise
        dt = 1.0 / cfg.flow_steps
        for i in range(cfg.flow_steps):
            t = proprio.new_full((b,), i * dt)
            x = x + dt * self.predict(projected, proprio, x, t, extra_tokens)
        return x


class ReadoutHead(nn.Module):
    """An instrument of bench learn's bisection (VLAConfig.action_head="mlp"), not the paper's head: the pixel
    reference's MLP (256 x 2, ReLU) in the action head's place. It reads the last VLM layer's value at the last
    real token (the causal decoder's summary: that token has seen every image and the instruction), the extra
    tokens (each image's keypoints, with action_keypoints) and the proprio, and regresses the chunk, L1 on the
    steps that are not padding, as the action head's "l1" loss. Same calls as ActionHead."""

    def __init__(self, cfg: ActionHeadConfig, context_dim: int, n_extra: int, hidden: int = 256, layers: int = 2):
        super().__init__()
        self.cfg = cfg
        self.context_dims = [context_dim]   # what it reads, as ActionHead's (the wiring summary reads it)
        self.mlp = mlp(context_dim + n_extra * cfg.dim + cfg.n_hist * cfg.proprio_dim, hidden, layers,
                       cfg.chunk * cfg.action_dim)

    def chunk(self, contexts_per_layer, proprio, extra_tokens=None):
        _, v, mask = contexts_per_layer[-1][0]                       # the last layer's VLM keys / values
        last = mask.shape[1] - 1 - mask.flip(1).int().argmax(1)      # each row's last real token
        summary = merge_heads(v)[torch.arange(v.shape[0], device=v.device), last]
        parts = [summary, proprio.flatten(1)] + ([extra_tokens.flatten(1)] if extra_tokens is not None else [])
        return self.mlp(torch.cat(parts, dim=1)).view(-1, self.cfg.chunk, self.cfg.action_dim)

    def loss(self, contexts_per_layer, proprio, actions, action_is_pad, extra_tokens=None):
        return chunk_loss((self.chunk(contexts_per_layer, proprio, extra_tokens) - actions).abs(), action_is_pad)

    @torch.no_grad()
    def sample(self, contexts_per_layer, proprio, extra_tokens=None, noise=None):
        return self.chunk(contexts_per_layer, proprio, extra_tokens)
