"""A small multi-scale bitwise image tokenizer (BSQ-style), the kit's stand-in for Infinity's frozen VAE.

A conv encoder maps an image to a latent grid F [B, bits, latent, latent]. F is quantised coarse to fine
over `scales` (VAR / Infinity): at scale k the residual F - F_hat_{<k} is area-downsampled to s_k x s_k,
BSQ-quantised (l2-normalise each token's d = bits vector, take sign / sqrt(d), straight-through gradient),
bilinearly upsampled back and added to F_hat. Bit labels are (code > 0). A conv decoder maps F_hat to
the image.

Choices of ours, beyond BSQ / Infinity:
- Every scale's code is multiplied by a learned positive gain (one scalar per scale, initialised to a
  halving schedule). A unit-norm code at every scale could not express the shrinking residuals of the finer
  scales; the gains keep the tokens purely binary (the decoder knows the gains) while letting each scale
  refine the previous ones.
- No entropy penalty on code usage (BSQ has one); reconstruction MSE + commitment was enough at this size.
- GroupNorm (no batch statistics), so a frozen tokenizer behaves the same in train and eval mode.
Trained once on agentview frames by the IF tokenizer stage (train/image_tokenizer.py), then frozen.
"""
import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from vlaos_core.atomic import atomic_write
from vlaos_core.config import Config


@dataclass
class ImageTokenizerConfig(Config):
    image_size: int = 64
    latent: int = 8  # latent grid side; image_size / latent must be a power of two (stride-2 convs)
    bits: int = 16  # d, bits per token
    scales: tuple = (1, 2, 4, 8)  # token grid side per scale, coarse to fine; the last equals latent
    channels: int = 64  # conv width
    commit_weight: float = 0.25
    lr: float = 2e-3
    batch_size: int = 32

    def __post_init__(self):
        super().__post_init__()
        self.scales = tuple(int(s) for s in self.scales)
        ratio = self.image_size // self.latent if self.latent > 0 else 0
        if self.latent < 1 or self.image_size % self.latent or ratio & (ratio - 1):
            raise ValueError(f"ImageTokenizerConfig: image_size={self.image_size} / latent={self.latent} must be "
                             "a whole power of two (the encoder downsamples with stride-2 convs)")
        if not self.scales or list(self.scales) != sorted(set(self.scales)) or self.scales[-1] != self.latent:
            raise ValueError(f"ImageTokenizerConfig.scales={self.scales}: expected strictly increasing grid sides "
                             f"ending at latent={self.latent}, e.g. (1, 2, 4, {self.latent})")
        if self.bits < 1 or self.channels < 8 or self.channels % 8:
            raise ValueError(f"ImageTokenizerConfig: bits={self.bits} must be >= 1 and channels={self.channels} "
                             "a positive multiple of 8 (GroupNorm with 8 groups)")

    @property
    def tokens_per_scale(self) -> list[int]:
        return [s * s for s in self.scales]


def conv_stage(c_in: int, c_out: int, conv) -> nn.Sequential:
    return nn.Sequential(nn.GroupNorm(8, c_in), nn.SiLU(), conv(c_in, c_out))


def to_tokens(x: torch.Tensor) -> torch.Tensor:
    """[B, d, s, s] -> [B, s*s, d] (row-major over the grid)."""
    return x.flatten(2).transpose(1, 2)


def from_tokens(t: torch.Tensor, side: int) -> torch.Tensor:
    """[B, s*s, d] -> [B, d, s, s]."""
    return t.transpose(1, 2).reshape(t.shape[0], t.shape[2], side, side)


class ImageTokenizer(nn.Module):
    def __init__(self, cfg: ImageTokenizerConfig):
        super().__init__()
        self.cfg = cfg
        c, n_down = cfg.channels, int(math.log2(cfg.image_size // cfg.latent))
        down = lambda i, o: nn.Conv2d(i, o, 4, stride=2, padding=1)  # noqa: E731
        up = lambda i, o: nn.ConvTranspose2d(i, o, 4, stride=2, padding=1)  # noqa: E731
        self.encoder = nn.Sequential(nn.Conv2d(3, c, 3, padding=1), *[conv_stage(c, c, down) for _ in range(n_down)],
                                     conv_stage(c, cfg.bits, lambda i, o: nn.Conv2d(i, o, 1)))
        self.decoder = nn.Sequential(nn.Conv2d(cfg.bits, c, 3, padding=1),
                                     *[conv_stage(c, c, up) for _ in range(n_down)],
                                     conv_stage(c, 3, lambda i, o: nn.Conv2d(i, o, 3, padding=1)))
        self.log_gain = nn.Parameter(torch.log(0.5 ** torch.arange(len(cfg.scales)).float()))
        self.frozen = False

    # -- quantisation --------------------------------------------------------------------------------------
    def features(self, images: torch.Tensor) -> torch.Tensor:
        """images float [B, 3, H, W] in [0, 1] -> F [B, bits, latent, latent]."""
        expected = (3, self.cfg.image_size, self.cfg.image_size)
        if images.dim() != 4 or tuple(images.shape[1:]) != expected:
            raise ValueError(f"ImageTokenizer: images have shape {tuple(images.shape)}, expected [B, {expected}] "
                             "float in [0, 1]")
        x = images * 2 - 1
        if self.frozen:   # channels-last convolutions: the frozen encoder of every "IF" step, 1.6x faster on a CPU
            x = x.contiguous(memory_format=torch.channels_last)
        return self.encoder(x)

    def code(self, bits: torch.Tensor, scale_index: int) -> torch.Tensor:
        """Bit labels {0,1} [B, s*s, d] -> the scale's code grid [B, d, s, s] (signs x gain / sqrt(d))."""
        signs = bits.float() * 2 - 1
        side = self.cfg.scales[scale_index]
        return from_tokens(signs, side) * (self.log_gain[scale_index].exp() / math.sqrt(self.cfg.bits))

    def upsample(self, grid: torch.Tensor) -> torch.Tensor:
        return F.interpolate(grid, size=(self.cfg.latent, self.cfg.latent), mode="bilinear", align_corners=False)

    def downsample(self, grid: torch.Tensor, scale_index: int) -> torch.Tensor:
        side = self.cfg.scales[scale_index]
        return F.interpolate(grid, size=(side, side), mode="area")

    def residual_quantize(self, f: torch.Tensor, flip_prob: torch.Tensor | None = None):
        """Coarse-to-fine quantisation of F [B, d, h, w].

        flip_prob: None, or [B, K] per-sample, per-scale bit-flip probabilities (Bitwise Self-Correction).
        Scale k's labels come from the residual left by the *flipped* reconstruction of scales < k, so a
        model trained on them learns to correct earlier mistakes; the flipped codes feed the next scales.
        Returns (labels: list of long [B, s_k^2, d], the unflipped quantisation at each scale;
                 f_hat: [B, d, h, w] the (flipped) reconstruction with a straight-through gradient to F;
                 partial: list of [B, d, h, w], the reconstruction after each scale).
        """
        f_hat = torch.zeros_like(f)
        labels, partial = [], []
        gains = self.log_gain.exp()
        for k in range(len(self.cfg.scales)):
            residual = to_tokens(self.downsample(f - f_hat, k))
            unit = F.normalize(residual, dim=-1)
            bits = residual > 0
            labels.append(bits.long())
            if flip_prob is not None:
                flips = torch.rand(bits.shape, device=f.device) < flip_prob[:, k, None, None]
                bits = bits ^ flips
            signs = bits.float() * 2 - 1
            # Straight-through: forward uses the binary code, backward the l2-normalised residual.
            quantised = unit + (signs / math.sqrt(self.cfg.bits) - unit).detach()
            side = self.cfg.scales[k]
            f_hat = f_hat + self.upsample(from_tokens(quantised, side) * gains[k])
            partial.append(f_hat)
        return labels, f_hat, partial

    def next_scale_input(self, f_hat: torch.Tensor, scale_index: int) -> torch.Tensor:
        """What a coarse-to-fine model sees when predicting scale k: F_hat_{<k} at scale k's grid [B, s^2, d]."""
        return to_tokens(self.downsample(f_hat, scale_index))

    # -- public API -----------------------------------------------------------------------------------------
    @torch.no_grad()
    def encode(self, images: torch.Tensor) -> list[torch.Tensor]:
        """images [B, 3, H, W] in [0, 1] -> per-scale bit labels, long {0, 1} [B, s_k^2, bits]."""
        labels, _, _ = self.residual_quantize(self.features(images))
        return labels

    def labels_to_features(self, labels: list[torch.Tensor]) -> torch.Tensor:
        if len(labels) != len(self.cfg.scales):
            raise ValueError(f"ImageTokenizer: got labels for {len(labels)} scales, expected {len(self.cfg.scales)}")
        return sum(self.upsample(self.code(bits, k)) for k, bits in enumerate(labels))

    def decode_features(self, f_hat: torch.Tensor) -> torch.Tensor:
        return self.decoder(f_hat).add(1).div(2)

    @torch.no_grad()
    def decode(self, labels: list[torch.Tensor]) -> torch.Tensor:
        """Per-scale bit labels -> images [B, 3, H, W] clamped to [0, 1]."""
        return self.decode_features(self.labels_to_features(labels)).clamp(0, 1)

    def reconstruct(self, images: torch.Tensor):
        """Training forward: (reconstruction, commitment loss, per-scale partial reconstructions in latent)."""
        f = self.features(images)
        _, f_hat, partial = self.residual_quantize(f)
        commit = F.mse_loss(f, f_hat.detach())
        return self.decode_features(f_hat), commit, partial

    def freeze(self) -> "ImageTokenizer":
        self.frozen = True
        self.requires_grad_(False)
        return self.to(memory_format=torch.channels_last).eval()

    def train(self, mode: bool = True):
        # A frozen tokenizer inside a head stays in eval mode when the head is put in training mode.
        return super().train(mode and not self.frozen)

    def save(self, path: str):
        atomic_write(path, lambda f: torch.save({"config": self.cfg.to_dict(), "state_dict": self.state_dict(),
                                                 "frozen": self.frozen}, f))

    @classmethod
    def load(cls, path: str) -> "ImageTokenizer":
        blob = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(blob, dict) or "config" not in blob or "state_dict" not in blob:
            raise ValueError(f"{path}: not an image tokenizer file (expected keys 'config' and 'state_dict')")
        tok = cls(ImageTokenizerConfig(**blob["config"]))
        tok.load_state_dict(blob["state_dict"])
        return tok.freeze() if blob.get("frozen", True) else tok


def frames_to_tensor(frames: np.ndarray, image_size: int) -> torch.Tensor:
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[1:] != (image_size, image_size, 3):
        raise ValueError(f"frames: got {frames.dtype} {frames.shape}, expected uint8 "
                         f"[N, {image_size}, {image_size}, 3]")
    return torch.from_numpy(frames).permute(0, 3, 1, 2).float().div(255)
