"""A training run's settings: `TrainConfig` (what the trainer reads) and the IF image tokenizer's steps.

Plain dataclasses with no torch, so the train command parses its flags, and answers `--help`, at once.
"""
from dataclasses import dataclass

IMAGE_TOKENIZER_STEPS = 300           # training steps of the frozen IF image tokenizer


@dataclass
class TrainConfig:
    steps: int = 1000
    batch_size: int = 32                  # per process; the global batch is batch_size * world size
    lr: float = 3e-4
    min_lr: float = 3e-5                  # the cosine decays to this
    warmup_steps: int = 50                # linear warmup from lr/warmup_steps to lr
    weight_decay: float = 0.01            # on matrices only (not biases, norms, embeddings of size 1-D)
    betas: tuple[float, float] = (0.9, 0.95)
    grad_clip: float | None = 1.0         # max global gradient norm; None disables
    ema: float | None = None              # EMA decay (e.g. 0.999), None disables
    bf16: bool = False                    # bf16 autocast; off by default: slower than fp32 on CPU for small widths
    device: str = "auto"                  # "auto": CUDA when available, else CPU
    seed: int = 0
    log_every: int = 10
    ckpt_every: int = 200
    out_dir: str = "runs/train"
    stop_at: int | None = None            # end this invocation at this step (checkpointed); the schedule still
                                          # spans `steps`
    progress: bool = True                 # tqdm bar on rank 0

    def validate(self) -> "TrainConfig":
        checks = [("steps", self.steps >= 1, ">= 1"), ("batch_size", self.batch_size >= 1, ">= 1"),
                  ("lr", self.lr > 0, "> 0"), ("min_lr", 0 <= self.min_lr <= self.lr, "in [0, lr]"),
                  ("warmup_steps", 0 <= self.warmup_steps <= self.steps, "in [0, steps]"),
                  ("weight_decay", self.weight_decay >= 0, ">= 0"),
                  ("grad_clip", self.grad_clip is None or self.grad_clip > 0, "None or > 0"),
                  ("ema", self.ema is None or 0 < self.ema < 1, "None or in (0, 1)"),
                  ("log_every", self.log_every >= 1, ">= 1"), ("ckpt_every", self.ckpt_every >= 1, ">= 1"),
                  ("stop_at", self.stop_at is None or 1 <= self.stop_at <= self.steps, "None or in [1, steps]"),
                  ("device", self.device == "auto" or self.device.split(":")[0] in ("cpu", "cuda"),
                   "'auto', 'cpu' or 'cuda[:i]'")]
        for name, ok, expected in checks:
            if not ok:
                raise ValueError(f"TrainConfig.{name}={getattr(self, name)!r}; expected {expected}")
        return self
