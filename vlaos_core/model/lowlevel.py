"""H's low-level policy: an encoder-decoder action head fed the plans and the high-level backbone's keys/values.

Paper sec. 3.4 and appendix C. With n = the VLM's number of layers, the encoder has n // 2 layers and the
decoder the rest, so the low level is as deep as the other paradigms' action heads. Low-level layer l (encoder
first, then decoder) attends to the high-level VLM's layer-l keys/values, which arrive detached: the action
loss never reaches the high-level model.

Encoder tokens, all mutually visible; each plan enters by its kind (spec.REPRESENTATIONS), at most one per kind:
  - each view of the current image through a small CNN; the agentview image is stacked with the drawn spatial
    plan (the visual plan, "V": 6 channels) when one is planned, other views get black plan channels;
  - an image plan (the goal image of image foresight, "IF") through a second CNN (3 channels);
  - a text plan (the language plan, "L") as frozen text features (the high-level decoder's token embeddings:
    the stand-in for the paper's frozen Qwen sentence features), projected to the head width;
  - with `point_cloud`, the newest point cloud's tokens (point_encoder.py), as the 3D action head of A and I.
Decoder: the standard `ActionHead` ([time][proprio][actions], block-causal), whose layers attend to
[VLM kv of their layer ; the encoder's output].
"""
from dataclasses import dataclass

import torch
import torch.nn as nn

from vlaos_core.data.demos import KIT_ACTION_DIM, KIT_PROPRIO_DIM
from vlaos_core.model.action_head import ActionHead, ActionHeadConfig
from vlaos_core.model.blocks import HeadBlock, split_heads
from vlaos_core.model.point_encoder import PointEncoder
from vlaos_core.spec import plans_of_kind


@dataclass
class LowLevelConfig:
    n_layers: int                  # encoder + decoder layers (= the VLM's layers)
    dim: int = 64
    n_heads: int = 4
    chunk: int = 8
    action_dim: int = KIT_ACTION_DIM   # the data's, as VLAConfig's
    proprio_dim: int = KIT_PROPRIO_DIM
    n_hist: int = 1
    n_views: int = 2
    loss: str = "l1"
    flow_steps: int = 10
    dropout: float = 0.1
    image_size: int = 64
    plans: tuple = ()              # the planning set: which plan inputs the encoder takes
    grid: int = 4                  # CNN tokens per image side (grid * grid tokens per image)
    max_text_len: int = 256
    point_cloud: bool = False      # the encoder also takes point-cloud tokens

    @property
    def n_encoder(self) -> int:
        return self.n_layers // 2


class ImageEncoderCNN(nn.Module):
    """[B, C, H, W] in [0, 1] -> [B, grid*grid, dim] tokens: three stride-2 convs and an average pool."""

    def __init__(self, in_channels: int, dim: int, grid: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, 32, 5, stride=2, padding=2), nn.GELU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.GELU(),
            nn.Conv2d(64, dim, 3, stride=2, padding=1), nn.AdaptiveAvgPool2d(grid))
        self.position = nn.Parameter(torch.zeros(1, grid * grid, dim))

    def forward(self, x):
        return self.net(x).flatten(2).transpose(1, 2) + self.position


class LowLevelPolicy(nn.Module):
    def __init__(self, cfg: LowLevelConfig, vlm_kv_dim: int, text_dim: int):
        super().__init__()
        if cfg.n_layers < 2:
            raise ValueError(f"LowLevelConfig.n_layers={cfg.n_layers}: expected >= 2 (encoder and decoder)")
        self.cfg = cfg
        crowded = [kind for kind in ("drawn", "image", "text") if len(plans_of_kind(cfg.plans, kind)) > 1]
        if crowded:
            raise ValueError(f"LowLevelPolicy: plans {cfg.plans} hold more than one {crowded[0]} plan; the encoder "
                             "reads at most one plan of each kind (drawn, image, text)")
        plan_channels = 3 if plans_of_kind(cfg.plans, "drawn") else 0
        self.image_cnn = ImageEncoderCNN(3 + plan_channels, cfg.dim, cfg.grid)
        self.view_embedding = nn.Parameter(torch.zeros(cfg.n_views, 1, cfg.dim))
        if plans_of_kind(cfg.plans, "image"):
            self.goal_cnn = ImageEncoderCNN(3, cfg.dim, cfg.grid)
        if plans_of_kind(cfg.plans, "text"):
            self.text_proj = nn.Linear(text_dim, cfg.dim)
            self.text_position = nn.Parameter(torch.zeros(1, cfg.max_text_len, cfg.dim))
        self.point_encoder = PointEncoder(cfg.dim) if cfg.point_cloud else None
        self.encoder = nn.ModuleList(HeadBlock(cfg.dim, cfg.n_heads, [vlm_kv_dim], dropout=cfg.dropout)
                                     for _ in range(cfg.n_encoder))
        self.encoder_norm = nn.LayerNorm(cfg.dim)
        decoder_cfg = ActionHeadConfig(n_layers=cfg.n_layers - cfg.n_encoder, dim=cfg.dim, n_heads=cfg.n_heads,
                                       chunk=cfg.chunk, action_dim=cfg.action_dim, proprio_dim=cfg.proprio_dim,
                                       n_hist=cfg.n_hist, loss=cfg.loss, flow_steps=cfg.flow_steps,
                                       dropout=cfg.dropout)
        self.decoder = ActionHead(decoder_cfg, [vlm_kv_dim, cfg.dim])

    def _check(self, name, value):
        if value is None:
            raise ValueError(f"LowLevelPolicy planned with {self.cfg.plans} needs {name}, got None")
        return value

    def encode(self, images_now, vlm_contexts, visual_plan_image=None, goal_image=None, text_features=None,
               text_mask=None, points=None):
        """images_now [B, V, 3, H, W] -> encoder output as one context (k, v, mask) for the decoder."""
        b, n_views = images_now.shape[:2]
        views = list(images_now.unbind(1))
        if plans_of_kind(self.cfg.plans, "drawn"):
            plan = self._check("visual_plan_image", visual_plan_image)
            views = [torch.cat([view, plan if i == 0 else torch.zeros_like(plan)], dim=1)
                     for i, view in enumerate(views)]
        tokens = self.image_cnn(torch.cat(views)).view(n_views, b, -1, self.cfg.dim) + self.view_embedding[:, None]
        tokens = [tokens.transpose(0, 1).reshape(b, -1, self.cfg.dim)]
        if plans_of_kind(self.cfg.plans, "image"):
            tokens.append(self.goal_cnn(self._check("goal_image", goal_image)))
        if self.point_encoder is not None:
            tokens.append(self.point_encoder(self._check("points", points)))
        masks = [torch.ones(b, sum(t.shape[1] for t in tokens), dtype=torch.bool, device=images_now.device)]
        if plans_of_kind(self.cfg.plans, "text"):
            text = self._check("text_features", text_features)[:, :self.cfg.max_text_len]
            tokens.append(self.text_proj(text) + self.text_position[:, :text.shape[1]])
            masks.append(self._check("text_mask", text_mask)[:, :self.cfg.max_text_len])
        x, mask = torch.cat(tokens, dim=1), torch.cat(masks, dim=1)
        allowed = mask[:, None, :].expand(-1, x.shape[1], -1)   # every real token sees every real token
        for layer, block in enumerate(self.encoder):
            x, _ = block(x, block.project_context(vlm_contexts[layer]), allowed)
        x = self.encoder_norm(x)
        heads = split_heads(x, self.cfg.n_heads)
        return heads, heads, mask

    def _decoder_contexts(self, images_now, vlm_contexts, plan_inputs):
        encoded = self.encode(images_now, vlm_contexts, **plan_inputs)
        return [layer + [encoded] for layer in vlm_contexts[self.cfg.n_encoder:]]

    def loss(self, images_now, proprio, actions, action_is_pad, vlm_contexts, **plan_inputs):
        return self.decoder.loss(self._decoder_contexts(images_now, vlm_contexts, plan_inputs), proprio,
                                 actions, action_is_pad)

    def sample(self, images_now, proprio, vlm_contexts, **plan_inputs):
        return self.decoder.sample(self._decoder_contexts(images_now, vlm_contexts, plan_inputs), proprio)
