"""Reference policies: instruments that say how much of a success rate needs which input. Not paradigms of
the paper: a VLA's rate means little until it is read beside what a policy gets without seeing anything.

    blind    pose, gripper and task index only: what a rate is with no perception at all
    oracle   blind + the simulator's object positions and articulation angles (data/privileged.py): perfect
             perception, the ceiling of what seeing can add
    pixel    blind + per camera a small conv net with spatial-softmax keypoints: a plain pixel policy, the bar
             a VLA's vision has to clear at equal training

Each is one MLP (`hidden` x `layers`, ReLU) from the concatenated inputs to the whole action chunk; L1 on the
chunk steps that are not padding, as the VLAs' L1 head. `head="action_head"` (an instrument of bench learn's
bisection) reads the same inputs with the VLAs' action head instead: each input (the task one-hot, the oracle's
state, each camera's keypoints) becomes one token, handed to every head layer as the VLM's keys and values are,
so what differs from A-S is the VLM decoder alone. Same batches (data/dataset.py), targets, chunking,
norm stats and evaluator (`Policy`) as the VLAs: `build_run` builds one where it would build a VLA. The task
index is the instruction's position among the instructions the reference was trained on (a one-hot), so an
unknown instruction is refused rather than guessed. The oracle normalises its privileged vector with bounds
taken from its training data (q01 / q99, as the proprio), kept in its weights.
"""
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from vlaos_core.config import Config, number, one_of, positive, setting
from vlaos_core.model.action_head import ActionHead, ActionHeadConfig
from vlaos_core.model.backbone import DECODER_SHAPES
from vlaos_core.model.blocks import KeypointEncoder, chunk_loss, mlp
from vlaos_core.spec import REFERENCES, ConfigError, prompt

REFERENCE_HEADS = ("mlp", "action_head")


@dataclass
class ReferenceConfig(Config):
    paradigm: str = setting("blind", one_of(REFERENCES))
    chunk: int = setting(8, positive)
    n_hist: int = setting(1, positive)
    n_views: int = setting(2, positive)
    image_size: int = setting(64, positive)
    action_dim: int = setting(5, positive)   # the data's, filled in by build_reference
    proprio_dim: int = setting(5, positive)
    instructions: tuple = ()         # the task index of an instruction is its position here
    state_names: tuple = ()          # oracle: the privileged vector's entries (data/privileged.py)
    state_dim: int = 0               # oracle: their width
    hidden: int = setting(256, positive)
    layers: int = setting(2, positive)
    channels: int = setting(32, positive)    # pixel: conv channels, which are also the keypoints per camera
    dropout: float = setting(0.0, number(0.0, 1.0, high_open=True))
    # what reads the inputs: the MLP, or the VLAs' action head (its width, heads and layers, as A-S's)
    head: str = setting("mlp", one_of(REFERENCE_HEADS), absent="mlp")
    head_dim: int = setting(64, positive, absent=64)
    head_heads: int = setting(4, positive, absent=4)
    head_layers: int = setting(4, positive, absent=4)

    def __post_init__(self):
        super().__post_init__()
        for name in ("instructions", "state_names"):   # from JSON
            if isinstance(getattr(self, name), list):
                setattr(self, name, tuple(getattr(self, name)))

    @property
    def plans(self) -> tuple:
        """No planning heads (read by the trainer and batch builders, as VLAConfig.plans)."""
        return ()

    @property
    def reads_images(self) -> bool:
        return self.paradigm == "pixel"

    def validate(self) -> "ReferenceConfig":
        def fail(name, expected):
            raise ConfigError(f"ReferenceConfig.{name}={getattr(self, name)!r}: expected {expected}")

        super().__post_init__()   # the fields' own rules again: a field may have been set since the config was made
        if not self.instructions:
            fail("instructions", "the training tasks' instructions (build_reference fills them in)")
        if (self.paradigm == "oracle") != (self.state_dim > 0):
            fail("state_dim", "> 0 for the oracle (its privileged vector's width) and 0 otherwise")
        if self.paradigm == "oracle" and self.n_hist != 1:
            fail("n_hist", "1 for the oracle (it reads the current privileged state)")
        return self


class ReferencePolicy(nn.Module):
    def __init__(self, cfg: ReferenceConfig, tokenizer):
        super().__init__()
        self.cfg = cfg.validate()
        self.reads_images = cfg.reads_images
        prompts = [tokenizer.encode(prompt(i), bos=True, eos=False) for i in cfg.instructions]
        width = max(len(p) for p in prompts)
        # The instructions' prompt ids, padded with -1 (no token): the table the task index is looked up in.
        self.register_buffer("prompt_ids", torch.tensor([p + [-1] * (width - len(p)) for p in prompts]),
                             persistent=False)
        self.encoders = nn.ModuleList(KeypointEncoder(cfg.channels) for _ in range(cfg.n_views)) \
            if cfg.reads_images else nn.ModuleList()
        # The oracle's q01 / q99 bounds of its privileged vector, set from its training data (set_state_bounds).
        self.register_buffer("state_low", torch.zeros(cfg.state_dim))
        self.register_buffer("state_high", torch.ones(cfg.state_dim))
        widths = [len(cfg.instructions)] + [cfg.state_dim] * bool(cfg.state_dim) \
            + [cfg.n_hist * 2 * cfg.channels] * (cfg.n_views * cfg.reads_images)   # of each input (inputs())
        if cfg.head == "action_head":
            self.tokens = nn.ModuleList(nn.Linear(w, cfg.head_dim) for w in widths)
            self.head = ActionHead(ActionHeadConfig(
                n_layers=cfg.head_layers, dim=cfg.head_dim, n_heads=cfg.head_heads, chunk=cfg.chunk,
                action_dim=cfg.action_dim, proprio_dim=cfg.proprio_dim, n_hist=cfg.n_hist, dropout=cfg.dropout),
                context_dims=[cfg.head_dim])
            return
        self.mlp = mlp(cfg.n_hist * cfg.proprio_dim + sum(widths), cfg.hidden, cfg.layers, cfg.chunk * cfg.action_dim,
                       dropout=cfg.dropout)

    def set_state_bounds(self, privileged: np.ndarray) -> None:
        """The oracle's normalisation from its training vectors [N, state_dim]: q01 / q99 per entry."""
        low, high = np.quantile(privileged.astype(np.float64), (0.01, 0.99), axis=0)
        self.state_low.copy_(torch.as_tensor(low, dtype=torch.float32))
        self.state_high.copy_(torch.as_tensor(high, dtype=torch.float32))

    def task_onehot(self, text_ids, text_mask) -> torch.Tensor:
        """[B, tasks]: which training instruction each row's prompt is; an unknown one is a ValueError."""
        table = self.prompt_ids
        width = max(table.shape[1], text_ids.shape[1])
        ids = F.pad(text_ids.masked_fill(~text_mask, -1), (0, width - text_ids.shape[1]), value=-1)
        match = (ids[:, None, :] == F.pad(table, (0, width - table.shape[1]), value=-1)[None]).all(-1)
        if not match.any(-1).all():
            raise ValueError(f"reference policy ({self.cfg.paradigm}): an instruction is not among the "
                             f"{len(self.cfg.instructions)} it was trained on; expected one of "
                             f"{list(self.cfg.instructions)}")
        return match.float()

    def inputs(self, batch) -> list[torch.Tensor]:
        """What the reference reads beside the proprio, one [B, width] tensor each: the task one-hot, (oracle)
        the normalised privileged state, (pixel) each camera's keypoints over the history."""
        cfg = self.cfg
        parts = [self.task_onehot(batch["text_ids"], batch["text_mask"])]
        if cfg.state_dim:
            if "privileged" not in batch:
                raise ValueError("the oracle reads batch['privileged'] (the objects' positions); expected a dataset "
                                 "with privileged=True, or a Policy bound to its environments")
            span = (self.state_high - self.state_low).clamp(min=1e-6)
            parts.append((2 * (batch["privileged"][:, -1] - self.state_low) / span - 1).clamp(-1, 1))
        if cfg.reads_images:
            images = batch["images"]   # [B, n_hist, n_views, 3, H, W]
            parts += [encoder(images[:, :, v].flatten(0, 1)).view(images.shape[0], -1)
                      for v, encoder in enumerate(self.encoders)]
        return parts

    def contexts(self, batch) -> list:
        """head="action_head": the inputs as tokens [B, 1, T, head_dim], the same (k, v, mask) for every head
        layer (a VLM hands each layer its own)."""
        tokens = torch.stack([proj(x) for proj, x in zip(self.tokens, self.inputs(batch), strict=True)], dim=1)
        mask = torch.ones(tokens.shape[:2], dtype=torch.bool, device=tokens.device)
        return [[(tokens[:, None], tokens[:, None], mask)]] * self.cfg.head_layers

    @torch.no_grad()
    def predict_chunk(self, batch, **_) -> torch.Tensor:
        """Normalised actions [B, chunk, action_dim]."""
        if self.cfg.head == "action_head":
            return self.head.sample(self.contexts(batch), batch["proprio"])
        return self.chunk(batch)

    def chunk(self, batch) -> torch.Tensor:
        features = torch.cat([batch["proprio"].flatten(1), *self.inputs(batch)], dim=1)
        return self.mlp(features).view(-1, self.cfg.chunk, self.cfg.action_dim)

    def forward(self, batch) -> dict:
        if self.cfg.head == "action_head":   # the action head's own L1 over the chunk steps that are not padding
            loss = self.head.loss(self.contexts(batch), batch["proprio"], batch["actions"], batch["action_is_pad"])
            return {"loss": loss, "action": loss}
        loss = chunk_loss((self.chunk(batch) - batch["actions"]).abs(), batch["action_is_pad"])
        return {"loss": loss, "action": loss}


def build_reference(cfg, tokenizer, dataset) -> ReferencePolicy:
    """The reference of cfg.paradigm (a VLAConfig) with the dataset's shapes, instructions and (oracle)
    privileged layout and bounds."""
    oracle = cfg.paradigm == "oracle"
    if oracle and not getattr(dataset, "state_names", ()):
        raise ConfigError("the oracle reads privileged state: expected a dataset built with privileged=True")
    ref_cfg = ReferenceConfig(paradigm=cfg.paradigm, chunk=cfg.chunk, n_hist=cfg.n_hist, n_views=cfg.n_views,
                              image_size=cfg.image_size, action_dim=dataset.action_dim,
                              proprio_dim=dataset.proprio_dim,
                              instructions=tuple(sorted(set(dataset.instructions.values()))),
                              state_names=tuple(dataset.state_names) if oracle else (),
                              state_dim=dataset.privileged.shape[1] if oracle else 0,
                              **_head_settings(cfg))
    model = ReferencePolicy(ref_cfg, tokenizer)
    if oracle:
        model.set_state_bounds(dataset.privileged)
    return model


def _head_settings(cfg) -> dict:
    """VLAConfig.reference_head="action_head": the VLAs' action head, with the VLA's head width, heads and
    dropout, and as many layers as its VLM decoder would have (its size's, or vlm={"n_layers": n}); {} for
    the MLP."""
    if cfg.reference_head == "mlp":
        return {}
    return {"head": cfg.reference_head, "head_dim": cfg.head_dim, "head_heads": cfg.head_heads,
            "head_layers": cfg.vlm.get("n_layers", DECODER_SHAPES[cfg.size][0]), "dropout": cfg.dropout}
