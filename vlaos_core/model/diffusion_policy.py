"""The from-scratch Diffusion Policy baseline of Table 1 (Chi et al. 2023), at VLA-OS-A-S's parameter count.

Transformer variant (DP-T): the action chunk is denoised by a small transformer whose action tokens attend
causally to each other and fully to the condition tokens [diffusion step][the prompt's words][per history
step: one token per view, one proprio token] (`blocks.HeadBlock`, whose context plays DP-T's cross-attention
memory). Each view has its own ResNet-ish CNN with GroupNorm and spatial-softmax keypoints, DP's two changes
to the robomimic encoder, and DP's random crop in training (centre crop at inference).

Diffusion: epsilon prediction, MSE over the chunk steps that are not padding (`action_is_pad`), `train_steps`
steps with DP's squared-cosine betas; inference runs deterministic DDIM (eta = 0) over `inference_steps`
evenly spaced steps from Gaussian noise, clipping the predicted clean chunk to the action range [-1, 1] as DP
does.

Instruction: conditioned on. Table 1 quotes DP's LIBERO numbers from the OpenVLA paper (its caption: baseline
results are from their papers), and OpenVLA trained the language-conditioned DP of the DROID policy-learning
code (openvla/openvla#162), which adds a frozen DistilBERT embedding of the instruction to the condition. Here
the cheap from-scratch stand-in is a learned embedding of each of the prompt's words, with its position, as
condition tokens the action tokens attend to (padding hidden). Without it a multitask DP cannot tell apart
tasks whose scenes look alike; mean-pooled into one token it did not either: two goal prompts differ in one
or two of about fifteen words, and told another task's instruction the pooled DP kept its rate (8.6% against
8.1% over Table 1's suites at quick).
"""
import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from vlaos_core.config import Config, number, one_of, positive, setting
from vlaos_core.data.demos import KIT_ACTION_DIM, KIT_PROPRIO_DIM
from vlaos_core.model.blocks import HeadBlock, chunk_loss, sinusoidal_embedding, spatial_softmax, split_heads
from vlaos_core.spec import ConfigError


@dataclass
class DPConfig(Config):
    paradigm: str = setting("DP", one_of(("DP",)))   # fixed; code that reads model.cfg.paradigm tells it apart
    chunk: int = setting(8, positive)
    n_hist: int = setting(1, positive)
    n_views: int = setting(2, positive)
    image_size: int = setting(64, positive)
    action_dim: int = setting(KIT_ACTION_DIM, positive)   # the data's, as VLAConfig's
    proprio_dim: int = setting(KIT_PROPRIO_DIM, positive)
    width: int = setting(128, positive)      # every token's width
    layers: int = setting(5, positive)       # denoiser layers (5: VLA-OS-A-S's parameter count)
    heads: int = setting(4, positive)
    channels: tuple = (32, 64, 128)          # per ResNet stage; multiples of 16 (GroupNorm of 16 channels per group)
    keypoints: int = setting(32, positive)   # spatial-softmax keypoints per view
    crop: float = 0.9                        # side of the random training crop, as a fraction of the image side
    train_steps: int = setting(100, positive)     # diffusion steps of training
    inference_steps: int = setting(10, positive)  # DDIM steps at inference
    dropout: float = setting(0.1, number(0.0, 1.0, high_open=True))
    max_prompt: int = setting(48, positive)  # longest prompt in tokens (its words are condition tokens)

    def __post_init__(self):
        super().__post_init__()
        if isinstance(self.channels, list):   # from JSON
            self.channels = tuple(self.channels)

    @property
    def plans(self) -> tuple:
        """No planning heads (read by the trainer and batch builders, as VLAConfig.plans)."""
        return ()

    def validate(self) -> "DPConfig":
        def fail(name, expected):
            raise ConfigError(f"DPConfig.{name}={getattr(self, name)!r}: expected {expected}")

        super().__post_init__()   # the fields' own rules again: a field may have been set since the config was made
        if self.width % (2 * self.heads):
            fail("width", f"a multiple of 2 * heads = {2 * self.heads} (even per-head width)")
        if not isinstance(self.channels, tuple) or not self.channels or \
                any(not isinstance(c, int) or c < 16 or c % 16 for c in self.channels):
            fail("channels", "a non-empty tuple of multiples of 16")
        if not 0.0 < self.crop <= 1.0 or round(self.crop * self.image_size) < 8:
            fail("crop", f"a fraction in (0, 1] leaving a crop of >= 8 pixels of image_size={self.image_size}")
        if self.inference_steps > self.train_steps:
            fail("inference_steps", f"<= train_steps={self.train_steps}")
        return self


def squared_cosine_alphas_cumprod(steps: int, max_beta: float = 0.999) -> torch.Tensor:
    """DP's schedule (diffusers' squaredcos_cap_v2): betas from alpha_bar(t) = cos^2((t + 0.008) / 1.008 * pi/2)."""
    t = torch.arange(steps + 1, dtype=torch.float64) / steps
    alpha_bar = torch.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = (1 - alpha_bar[1:] / alpha_bar[:-1]).clamp(max=max_beta)
    return torch.cumprod(1 - betas, dim=0).float()


def group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(channels // 16, channels)


class ResidualBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int):
        super().__init__()
        self.body = nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), group_norm(c_out), nn.ReLU(),
                                  nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False), group_norm(c_out))
        self.skip = (nn.Identity() if stride == 1 and c_in == c_out else
                     nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), group_norm(c_out)))

    def forward(self, x):
        return F.relu(self.body(x) + self.skip(x))


class ViewEncoder(nn.Module):
    """[N, 3, h, w] in [0, 1] -> [N, width]: a strided stem, one residual block per stage (all but the first
    halve the resolution), then spatial softmax: each keypoint map's expected (y, x) position."""

    def __init__(self, cfg: DPConfig):
        super().__init__()
        c = cfg.channels
        self.stem = nn.Sequential(nn.Conv2d(3, c[0], 3, 2, 1, bias=False), group_norm(c[0]), nn.ReLU())
        self.stages = nn.Sequential(*(ResidualBlock(c_in, c_out, 1 if i == 0 else 2)
                                      for i, (c_in, c_out) in enumerate(zip((c[0],) + c[:-1], c))))
        self.keypoint_maps = nn.Conv2d(c[-1], cfg.keypoints, 1)
        self.out = nn.Linear(2 * cfg.keypoints, cfg.width)

    def forward(self, x):
        return self.out(spatial_softmax(self.keypoint_maps(self.stages(self.stem(x)))).flatten(1))


class DiffusionPolicy(nn.Module):
    def __init__(self, cfg: DPConfig, tokenizer):
        super().__init__()
        self.cfg = cfg.validate()
        d = cfg.width
        self.view_encoders = nn.ModuleList(ViewEncoder(cfg) for _ in range(cfg.n_views))   # one per camera, as DP
        self.proprio_mlp = nn.Sequential(nn.Linear(cfg.proprio_dim, d), nn.Mish(), nn.Linear(d, d))
        self.text_embedding = nn.Embedding(tokenizer.vocab_size, d)
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.Mish(), nn.Linear(d, d))
        # positions of the diffusion step and the observation tokens; the prompt's words have their own
        self.cond_pos = nn.Parameter(torch.randn(1, 1 + cfg.n_hist * (cfg.n_views + 1), d) * 0.02)
        self.text_pos = nn.Parameter(torch.randn(1, cfg.max_prompt, d) * 0.02)
        self.cond_mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d))   # DP-T's cond encoder
        self.action_in = nn.Linear(cfg.action_dim, d)
        self.action_pos = nn.Parameter(torch.randn(1, cfg.chunk, d) * 0.02)
        self.blocks = nn.ModuleList(HeadBlock(d, cfg.heads, [d], dropout=cfg.dropout) for _ in range(cfg.layers))
        self.norm = nn.LayerNorm(d)
        self.action_out = nn.Linear(d, cfg.action_dim)
        # Not saved: both follow from cfg.
        self.register_buffer("alphas_cumprod", squared_cosine_alphas_cumprod(cfg.train_steps), persistent=False)
        self.register_buffer("causal", torch.ones(cfg.chunk, cfg.chunk).tril().bool(), persistent=False)

    def crop(self, x):
        """[N, 3, H, W] -> [N, 3, s, s]: a random crop per image in training, the centre crop otherwise."""
        n, _, h, w = x.shape
        side = round(self.cfg.crop * h)
        if side == h:
            return x
        if not self.training:
            top = (h - side) // 2
            return x[:, :, top:top + side, top:top + side]
        offsets = torch.arange(side, device=x.device)
        rows = torch.randint(0, h - side + 1, (n, 1), device=x.device) + offsets
        cols = torch.randint(0, w - side + 1, (n, 1), device=x.device) + offsets
        picked = x.permute(0, 2, 3, 1)[torch.arange(n, device=x.device)[:, None, None], rows[:, :, None],
                                       cols[:, None, :]]
        return picked.permute(0, 3, 1, 2)

    def observation_tokens(self, batch) -> tuple[torch.Tensor, torch.Tensor]:
        """(tokens [B, T + n_hist * (n_views + 1), width], mask [B, same]): the prompt's T words (padding masked),
        then per history step the views and proprio, each with its position."""
        cfg, images = self.cfg, batch["images"]
        expected = (cfg.n_hist, cfg.n_views, 3, cfg.image_size, cfg.image_size)
        if images.shape[1:] != expected:
            raise ValueError(f"DiffusionPolicy: images have shape {tuple(images.shape)}, expected [B, n_hist, "
                             f"n_views, 3, image_size, image_size] = [B, {', '.join(map(str, expected))}]")
        if batch["proprio"].shape[1:] != (cfg.n_hist, cfg.proprio_dim):
            raise ValueError(f"DiffusionPolicy: proprio has shape {tuple(batch['proprio'].shape)}, "
                             f"expected [B, n_hist={cfg.n_hist}, proprio_dim={cfg.proprio_dim}]")
        b = images.shape[0]
        views = [encoder(self.crop(images[:, :, i].flatten(0, 1))).view(b, cfg.n_hist, -1)
                 for i, encoder in enumerate(self.view_encoders)]
        steps = torch.stack(views + [self.proprio_mlp(batch["proprio"])], dim=2).flatten(1, 2) + self.cond_pos[:, 1:]
        ids, text_mask = batch["text_ids"], batch["text_mask"]
        if ids.shape[1] > cfg.max_prompt:
            raise ValueError(f"DiffusionPolicy: a prompt of {ids.shape[1]} tokens; expected at most "
                             f"DPConfig.max_prompt={cfg.max_prompt}")
        text = self.text_embedding(ids) + self.text_pos[:, :ids.shape[1]]
        mask = torch.cat([text_mask.bool(), text_mask.new_ones(b, steps.shape[1], dtype=torch.bool)], dim=1)
        return torch.cat([text, steps], dim=1), mask

    def denoise(self, observation, noisy_actions, step) -> torch.Tensor:
        """The predicted noise [B, chunk, action_dim] of noisy_actions at integer diffusion steps `step` [B];
        `observation` is observation_tokens' (tokens, mask)."""
        tokens, mask = observation
        time = self.time_mlp(sinusoidal_embedding(step / self.cfg.train_steps, self.cfg.width))[:, None]
        cond = self.cond_mlp(torch.cat([time + self.cond_pos[:, :1], tokens], dim=1))
        heads = split_heads(cond, self.cfg.heads)
        context = [(heads, heads, torch.cat([mask.new_ones(mask.shape[0], 1), mask], dim=1))]
        x = self.action_in(noisy_actions) + self.action_pos
        for block in self.blocks:
            x, _ = block(x, block.project_context(context), self.causal)
        return self.action_out(self.norm(x))

    def forward(self, batch) -> dict:
        cfg, actions = self.cfg, batch["actions"]
        if actions.shape[1:] != (cfg.chunk, cfg.action_dim):
            raise ValueError(f"DiffusionPolicy: actions have shape {tuple(actions.shape)}, "
                             f"expected [B, chunk={cfg.chunk}, action_dim={cfg.action_dim}]")
        step = torch.randint(0, cfg.train_steps, (actions.shape[0],), device=actions.device)
        noise = torch.randn_like(actions)
        alpha_bar = self.alphas_cumprod[step][:, None, None]
        noisy = alpha_bar.sqrt() * actions + (1 - alpha_bar).sqrt() * noise
        error = (self.denoise(self.observation_tokens(batch), noisy, step) - noise).pow(2)
        loss = chunk_loss(error, batch["action_is_pad"])
        return {"loss": loss, "action": loss}

    @torch.no_grad()
    def predict_chunk(self, batch, noise=None) -> torch.Tensor:
        """Normalised actions [B, chunk, action_dim] by DDIM from `noise` (default: fresh N(0, I))."""
        cfg = self.cfg
        observation = self.observation_tokens(batch)
        b, device = observation[0].shape[0], observation[0].device
        x = torch.randn(b, cfg.chunk, cfg.action_dim, device=device) if noise is None else noise
        steps = list(range(0, cfg.train_steps, cfg.train_steps // cfg.inference_steps))[:cfg.inference_steps][::-1]
        for i, step in enumerate(steps):
            alpha_bar = self.alphas_cumprod[step]
            alpha_bar_next = self.alphas_cumprod[steps[i + 1]] if i + 1 < len(steps) else alpha_bar.new_ones(())
            eps = self.denoise(observation, x, torch.full((b,), step, device=x.device))
            clean = ((x - (1 - alpha_bar).sqrt() * eps) / alpha_bar.sqrt()).clamp(-1, 1)
            eps = (x - alpha_bar.sqrt() * clean) / (1 - alpha_bar).sqrt()   # the noise consistent with the clip
            x = alpha_bar_next.sqrt() * clean + (1 - alpha_bar_next).sqrt() * eps
        return x
