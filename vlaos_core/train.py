"""One trainer for every paradigm: AdamW, warmup + cosine, gradient clipping, optional EMA and bf16 autocast,
exact resume, torchrun DDP.

The trainer needs only `model(batch)["loss"]` (other scalar entries of the output dict, e.g. "action",
"lang", are logged as loss parts) and `model.cfg` (recorded and compared on resume). Loss weights between
planning and action are the model's business.

Data order. Epoch e shuffles the sample indices with a generator seeded by `seed + e` (DistributedSampler
semantics); rank r of W takes positions r, r+W, r+2W, ... and each epoch has len // (W * batch_size)
steps, so W processes with per-process batch b see, step for step, exactly the samples one process sees
with batch W*b. The data position is therefore just (epoch, batch within the epoch).

Resume. `<out_dir>/checkpoint.pt` holds the model, optimiser, EMA, every rank's RNG states (python, numpy,
torch, CUDA), the `Position` (step, data position, the unlogged loss sums) and the run's signature (train
config without run-control fields, model config, data config, data files, dataset length, world size). The learning-rate schedule is a pure
function of the step (`lr_at`), so the step is the scheduler's whole state. Training 2N steps equals
training N, stopping (`stop_at`, a crash, SIGKILL) and resuming to 2N, bitwise on CPU. A checkpoint whose
signature differs refuses to load and names the differing fields. Checkpoints are written to a temp file
and renamed into place; only then does the one before become `checkpoint.prev.pt`. A latest checkpoint
that cannot be read (truncated, corrupt) falls back to the previous one with a warning naming both, or is
refused by name when there is none.

Guards. Norm stats must be finite before they are written; a non-finite loss or gradient norm stops the run
(FloatingPointError naming the step) before the optimiser step, so the checkpoint on disk is the last good
one.

Outputs in out_dir: checkpoint.pt (and checkpoint.prev.pt), config.json (resolved configs), norm_stats.json (the dataset's action
and proprio bounds, when it has them), metrics.jsonl (one JSON line per log step: step, epoch, loss and its
parts, lr, samples/s).
"""
import argparse
import json
import math
import os
import pickle
import random
import sys
import time
from dataclasses import asdict, dataclass, field, is_dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from vlaos_core import paths
from vlaos_core.atomic import atomic_write
from vlaos_core.diff import settings_diff

# Fields that say how a run is driven, not what it computes: they may differ between a run and its resume.
RUN_CONTROL_FIELDS = ("device", "log_every", "ckpt_every", "out_dir", "stop_at", "progress")
CHECKPOINT = "checkpoint.pt"
PREVIOUS_CHECKPOINT = "checkpoint.prev.pt"   # the one before, kept until the latest is fully written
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
    stop_at: int | None = None            # end this invocation at this step (checkpointed); the schedule still spans `steps`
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


@dataclass
class TrainResult:
    step: int                 # the step training ended at (== cfg.steps unless stop_at)
    start_step: int           # > 0 when this invocation resumed a checkpoint
    wall_time_s: float        # this invocation, setup included
    cpu_time_s: float         # this process's CPU time in this invocation (robust to a busy shared machine)
    samples_per_s: float      # global samples per second of training in this invocation
    final_loss: float         # mean loss over the last log window
    metrics: dict             # the last metrics.jsonl record
    checkpoint: str
    out_dir: str


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Learning rate of optimiser step `step` (0-based): linear warmup, then cosine from lr to min_lr."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.min_lr + 0.5 * (cfg.lr - cfg.min_lr) * (1 + math.cos(math.pi * min(progress, 1.0)))


def epoch_order(n: int, epoch: int, seed: int, rank: int = 0, world: int = 1) -> np.ndarray:
    """This rank's sample indices for one epoch (see the module docstring)."""
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed + epoch)).numpy()
    return perm[rank::world]


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW with weight decay on matrices only (nanoGPT's split): decaying gains and biases only hurts."""
    params = [p for p in model.parameters() if p.requires_grad]
    groups = [{"params": [p for p in params if p.dim() >= 2], "weight_decay": cfg.weight_decay},
              {"params": [p for p in params if p.dim() < 2], "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=cfg.betas)


class EMA:
    """Exponential moving average of the model's floating-point state (integer buffers are copied).

    The decay warms up as min(decay, (1 + step) / (10 + step)): a constant 0.999 over a run of a few thousand
    steps would keep a large share of the random initial weights (measured: 0/50 successes where the raw
    weights gave 3/50); warmed up, the average only spans the recent past early on."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    def decay_at(self, step: int) -> float:
        return min(self.decay, (1 + step) / (10 + step))

    @torch.no_grad()
    def update(self, model: torch.nn.Module, step: int):
        decay = self.decay_at(step)
        for key, value in model.state_dict().items():
            if value.dtype.is_floating_point:
                self.shadow[key].lerp_(value, 1.0 - decay)
            else:
                self.shadow[key].copy_(value)

    def state_dict(self) -> dict:
        return self.shadow


def as_plain(obj):
    """A config (dataclass, object with to_dict, dict, or None) as JSON-plain data (tuples become lists)."""
    if obj is None:
        return None
    if is_dataclass(obj):
        obj = asdict(obj)
    elif hasattr(obj, "to_dict"):
        obj = obj.to_dict()
    return json.loads(json.dumps(obj, default=str))


def save_checkpoint(path, payload: dict, keep_previous: bool = False) -> None:
    """Atomic; keep_previous: the checkpoint it replaces becomes PREVIOUS_CHECKPOINT beside it."""
    path = Path(path)
    atomic_write(path, lambda f: torch.save(payload, f),
                 keep_previous=path.with_name(PREVIOUS_CHECKPOINT) if keep_previous else None)


def load_checkpoint(path) -> tuple[dict, Path]:
    """(checkpoint, the path it came from): `path`, or PREVIOUS_CHECKPOINT beside it, with a warning naming
    both, when `path` is missing or unreadable (truncated, corrupt). Raises ValueError naming `path` when
    neither can be read."""
    path = Path(path)
    previous = path.with_name(PREVIOUS_CHECKPOINT)
    try:
        return torch.load(path, map_location="cpu", weights_only=False), path
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as error:
        problem = "is missing" if not path.exists() else f"is unreadable ({_one_line(error)})"
    if not previous.is_file():
        raise ValueError(f"checkpoint {path} {problem} and there is no {previous.name} to fall back to; "
                         f"expected a checkpoint written by the trainer (delete it to start the run over)")
    print(f"warning: checkpoint {path} {problem}; resuming from the previous checkpoint {previous}",
          file=sys.stderr)
    return torch.load(previous, map_location="cpu", weights_only=False), previous


def _one_line(error: BaseException) -> str:
    return str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__


def _write_json(path: Path, obj) -> None:
    atomic_write(path, lambda f: f.write((json.dumps(obj, indent=2) + "\n").encode()))


def evaluated_state(ckpt: dict, ema: bool = True) -> dict:
    """The weights a checkpoint is evaluated with: its EMA when it keeps one (and `ema`), else the model's."""
    return ckpt["ema"] if ema and ckpt.get("ema") is not None else ckpt["model"]


def load_weights(model: torch.nn.Module, checkpoint_path, ema: bool = True) -> dict:
    """Load a checkpoint's evaluated weights (`evaluated_state`) into `model` for inference, falling back to
    the previous checkpoint when the latest cannot be read (`load_checkpoint`). Returns the checkpoint (for
    its norm_stats, signature, step)."""
    ckpt, _ = load_checkpoint(checkpoint_path)
    model.load_state_dict(evaluated_state(ckpt, ema))
    return ckpt


def _rng_state() -> dict:
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None}


def _set_rng_state(state: dict) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if state["cuda"] is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _resolve_device(name: str) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and dist.is_initialized():
        name = f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"TrainConfig.device={name!r} but CUDA is not available; use 'auto' or 'cpu'")
    return torch.device(name)


def _fetcher(dataset):
    """indices -> batch dict: the dataset's vectorised get_batch when it has one, else stacked items."""
    if hasattr(dataset, "get_batch"):
        return dataset.get_batch
    from vlaos_core.dataset import collate
    return lambda indices: collate([dataset[int(i)] for i in indices])


def _scalar_parts(out: dict) -> dict[str, torch.Tensor]:
    """The loss and every other one-element tensor in the model's output (its loss parts), detached."""
    return {k: v.detach().float().reshape(()) for k, v in out.items()
            if isinstance(v, torch.Tensor) and v.numel() == 1}


def _trim_metrics(path: Path, last_step: int) -> None:
    """Drop metrics lines past the checkpoint being resumed: those steps are about to be redone."""
    if path.exists():
        keep = [line for line in path.read_text().splitlines() if line and json.loads(line)["step"] <= last_step]
        atomic_write(path, lambda f: f.write("".join(line + "\n" for line in keep).encode()))


@dataclass
class Position:
    """Where a run is, besides its modules: what a checkpoint restores along with weights and RNG states."""
    step: int = 0
    epoch: int = 0
    batch_in_epoch: int = 0
    loss_sums: dict = field(default_factory=dict)  # since the last log line, so resumed logs match too
    window_steps: int = 0


def run_signature(model, dataset, cfg: TrainConfig, world: int) -> dict:
    """What must match for a checkpoint to be resumed: everything that changes the computation."""
    paths = getattr(dataset, "paths", None)
    return {"train": {k: v for k, v in as_plain(cfg).items() if k not in RUN_CONTROL_FIELDS},
            "model": as_plain(getattr(model, "cfg", None)), "data": as_plain(getattr(dataset, "cfg", None)),
            "data_files": [str(Path(p).resolve()) for p in paths] if paths else None,
            "dataset_len": len(dataset), "world_size": world}


def _resume(ckpt_path: Path, signature: dict, model, optimizer, ema, rank: int, device) -> tuple[Position, Path]:
    """Restore a run from ckpt_path (or its previous checkpoint, see load_checkpoint) -> (position, source)."""
    ckpt, source = load_checkpoint(ckpt_path)
    diff = settings_diff(ckpt["signature"], signature)
    if diff:
        raise ValueError(f"{source} was written by another run configuration; differing fields: "
                         f"{'; '.join(diff)}. Use another out_dir or the original configuration.")
    model.load_state_dict(ckpt["model"])
    optimizer.load_state_dict(ckpt["optimizer"])
    if ema is not None:
        ema.shadow = {k: v.to(device) for k, v in ckpt["ema"].items()}
    _set_rng_state(ckpt["rng"][rank])
    position = Position(**ckpt["position"])
    position.loss_sums = {k: v.to(device) for k, v in position.loss_sums.items()}
    return position, source


def _save(ckpt_path: Path, model, optimizer, ema, position: Position, signature: dict, stats, cfg, rank, world,
          keep_previous: bool):
    """Collective under DDP (every rank's RNG state is gathered); rank 0 writes."""
    rng = [None] * world
    if world > 1:
        dist.all_gather_object(rng, _rng_state())
    else:
        rng = [_rng_state()]
    if rank == 0:
        save_checkpoint(ckpt_path, {
            "model": model.state_dict(), "optimizer": optimizer.state_dict(),
            "ema": ema.state_dict() if ema is not None else None, "rng": rng, "step": position.step,
            "position": {**asdict(position), "loss_sums": {k: v.cpu() for k, v in position.loss_sums.items()}},
            "schedule": {"step": position.step, "lr": lr_at(max(position.step - 1, 0), cfg)},
            "signature": signature, "norm_stats": as_plain(stats), "train_config": as_plain(cfg)},
            keep_previous=keep_previous)
    if world > 1:
        dist.barrier()


def _check_earlier_config(path: Path, signature: dict) -> None:
    """A run folder without a checkpoint may still hold another run's config.json (killed before its first
    checkpoint, or another tool's file): refuse to write over it unless it is this run's."""
    if not path.exists():
        return
    try:
        saved = json.loads(path.read_text())
        saved = {**saved, "train": {k: v for k, v in saved["train"].items() if k not in RUN_CONTROL_FIELDS}}
    except (ValueError, KeyError, TypeError, AttributeError):
        raise ValueError(f"{path} exists and is not a trainer's config.json; expected a new or empty out_dir "
                         "(or --overwrite)") from None
    diff = settings_diff({k: saved.get(k, "<absent>") for k in signature}, as_plain(signature))
    if diff:
        raise ValueError(f"{path} was written by another run configuration; differing fields: {'; '.join(diff)}. "
                         "Use another out_dir or the original configuration (or --overwrite).")


def check_finite_stats(stats) -> None:
    """Refuse non-finite normalisation bounds (they would make norm_stats.json invalid JSON and NaN actions)."""
    for key, values in (as_plain(stats) or {}).items():
        bad = [i for i, x in enumerate(values) if not math.isfinite(x)]
        if bad:
            raise ValueError(f"norm stats {key} are not finite at dimension(s) {bad} ({values}); expected finite "
                             "bounds from finite training data")


def _write_run_files(out_dir: Path, signature: dict, cfg: TrainConfig, stats, start_step: int) -> Path:
    _write_json(out_dir / "config.json", {**signature, "train": as_plain(cfg)})
    if stats is not None:
        _write_json(out_dir / "norm_stats.json", as_plain(stats))
    metrics_path = out_dir / "metrics.jsonl"
    if start_step:
        _trim_metrics(metrics_path, start_step)
    else:
        metrics_path.unlink(missing_ok=True)
    return metrics_path


def train(model: torch.nn.Module, dataset, cfg: TrainConfig) -> TrainResult:
    """Train `model` on `dataset` (len() and get_batch(indices) or items) until cfg.steps (or cfg.stop_at),
    resuming `<out_dir>/checkpoint.pt` when it exists. Under torchrun, call after init_distributed()."""
    started, cpu_started = time.perf_counter(), time.process_time()
    cfg.validate()
    rank, world = (dist.get_rank(), dist.get_world_size()) if dist.is_initialized() else (0, 1)
    device = _resolve_device(cfg.device)
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / CHECKPOINT
    steps_per_epoch = len(dataset) // (world * cfg.batch_size)
    if steps_per_epoch == 0:
        raise ValueError(f"the dataset has {len(dataset)} samples, fewer than one global batch "
                         f"(batch_size {cfg.batch_size} x {world} processes); lower batch_size")
    signature, stats = run_signature(model, dataset, cfg, world), getattr(dataset, "stats", None)
    check_finite_stats(stats)

    model.to(device)
    optimizer = make_optimizer(model, cfg)
    ema = EMA(model, cfg.ema) if cfg.ema is not None else None
    _seed_everything(cfg.seed + rank)  # per-rank streams: dropout and noise differ between ranks, as they should
    pos, source = Position(), None
    if ckpt_path.exists() or ckpt_path.with_name(PREVIOUS_CHECKPOINT).exists():
        pos, source = _resume(ckpt_path, signature, model, optimizer, ema, rank, device)
    else:
        _check_earlier_config(out_dir / "config.json", signature)
    # Rotate only a latest checkpoint known to be good: one resumed from the previous keeps that previous.
    keep_previous = source != ckpt_path.with_name(PREVIOUS_CHECKPOINT)
    start_step = pos.step
    metrics_path = _write_run_files(out_dir, signature, cfg, stats, start_step) if rank == 0 else None

    net = model
    if world > 1:
        # find_unused_parameters: a paradigm may leave some parameters out of a given loss (e.g. H's frozen parts).
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None, find_unused_parameters=True)
    fetch = _fetcher(dataset)
    end_step = cfg.stop_at or cfg.steps
    order = epoch_order(len(dataset), pos.epoch, cfg.seed, rank, world)
    bar = tqdm(total=cfg.steps, initial=pos.step, disable=not (cfg.progress and rank == 0), dynamic_ncols=True,
               desc="train")
    window_start = loop_start = time.perf_counter()
    record = {}
    model.train()
    while pos.step < end_step:
        if pos.batch_in_epoch == steps_per_epoch:
            pos.epoch, pos.batch_in_epoch = pos.epoch + 1, 0
            order = epoch_order(len(dataset), pos.epoch, cfg.seed, rank, world)
        indices = order[pos.batch_in_epoch * cfg.batch_size:(pos.batch_in_epoch + 1) * cfg.batch_size]
        batch = {k: v.to(device, non_blocking=True) for k, v in fetch(indices).items()}
        lr = lr_at(pos.step, cfg)
        for group in optimizer.param_groups:
            group["lr"] = lr
        out = train_step(net, model, batch, optimizer, ema, cfg, pos.step, ckpt_path)
        pos.step, pos.batch_in_epoch, pos.window_steps = pos.step + 1, pos.batch_in_epoch + 1, pos.window_steps + 1
        for key, value in _scalar_parts(out).items():
            pos.loss_sums[key] = pos.loss_sums.get(key, 0.0) + value
        bar.update(1)

        if pos.step % cfg.log_every == 0 or pos.step == cfg.steps:
            keys = sorted(pos.loss_sums)
            means = torch.stack([pos.loss_sums[k] for k in keys]) / pos.window_steps
            if world > 1:
                dist.all_reduce(means)
                means /= world
            elapsed = time.perf_counter() - window_start
            record = {"step": pos.step, "epoch": pos.epoch, **dict(zip(keys, means.tolist())), "lr": lr,
                      "samples_per_s": pos.window_steps * cfg.batch_size * world / max(elapsed, 1e-9)}
            if rank == 0:
                with open(metrics_path, "a") as f:
                    f.write(json.dumps(record) + "\n")
                bar.set_postfix(loss=f"{record['loss']:.4f}", sps=f"{record['samples_per_s']:.0f}")
            pos.loss_sums, pos.window_steps, window_start = {}, 0, time.perf_counter()
        if pos.step % cfg.ckpt_every == 0 or pos.step == end_step:
            _save(ckpt_path, model, optimizer, ema, pos, signature, stats, cfg, rank, world, keep_previous)
            keep_previous = True
    bar.close()
    trained = (pos.step - start_step) * cfg.batch_size * world
    return TrainResult(step=pos.step, start_step=start_step, wall_time_s=time.perf_counter() - started,
                       cpu_time_s=time.process_time() - cpu_started,
                       samples_per_s=trained / max(time.perf_counter() - loop_start, 1e-9),
                       final_loss=record.get("loss", float("nan")), metrics=record, checkpoint=str(ckpt_path),
                       out_dir=str(out_dir))


def train_step(net, model, batch: dict, optimizer, ema, cfg: TrainConfig, step: int, ckpt_path: Path | None = None):
    """One optimiser step of `train` (its learning rate already set): forward (bf16 autocast when cfg.bf16),
    backward, clipping, AdamW, EMA. A non-finite loss or gradient norm stops before the optimiser step.
    `net` is `model` or its DDP wrapper. Returns the model's output dict."""
    device_type = next(model.parameters()).device.type
    with torch.autocast(device_type, dtype=torch.bfloat16, enabled=cfg.bf16):
        out = net(batch)
    loss = out["loss"]
    if not torch.isfinite(loss):
        _diverged(f"loss is {loss.item()}", step, ckpt_path)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    params = [p for p in model.parameters() if p.grad is not None]
    norm = (torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip) if cfg.grad_clip is not None
            else torch.nn.utils.get_total_norm([p.grad for p in params]))
    if not torch.isfinite(norm):
        _diverged(f"the gradient norm is {norm.item()} (loss {loss.item():.4g})", step, ckpt_path)
    optimizer.step()
    if ema is not None:
        ema.update(model, step)
    return out


def _diverged(what: str, step: int, ckpt_path: Path | None):
    last = (f"the last good checkpoint {ckpt_path} is kept" if ckpt_path and ckpt_path.exists()
            else "no checkpoint written yet")
    raise FloatingPointError(f"training diverged: {what} at step {step}; stopped before the optimiser step, "
                             f"{last}; expected finite values (lower --lr, or check the data)")


def init_distributed(device: str = "auto") -> tuple[int, int]:
    """Join torchrun's process group when launched by torchrun (WORLD_SIZE > 1): NCCL for CUDA, gloo for CPU.
    Returns (rank, world size); (0, 1) for a plain single process."""
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not dist.is_initialized():
        cuda = device.startswith("cuda") or (device == "auto" and torch.cuda.is_available())
        if cuda:
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", 0)))
        dist.init_process_group("nccl" if cuda else "gloo")
    return (dist.get_rank(), dist.get_world_size()) if dist.is_initialized() else (0, 1)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m vlaos_core train", description="Train a VLA-OS model on demo files. "
                                "Under `torchrun --nproc_per_node N -m vlaos_core train ...` it trains with DDP.")
    p.add_argument("--data", nargs="+", required=True, help="demo HDF5 file(s) (contract 2)")
    p.add_argument("--out", required=True, help="output folder: checkpoint, metrics.jsonl, config.json, tokenizer; "
                   "a folder with this run's checkpoint resumes, another run's is refused")
    p.add_argument("--overwrite", action="store_true", help="delete the run files already in --out and start over")
    model = p.add_argument_group("model (VLAConfig)")
    model.add_argument("--paradigm", default="A", help="A, I-I, I-E or H")
    model.add_argument("--plan", default="", help="planning heads, comma separated: L,V,IF, or none (A, DP)")
    model.add_argument("--size", default="S", help="VLM size S, B, M or L")
    model.add_argument("--action-loss", default="l1", help="l1 or flow")
    model.add_argument("--chunk", type=int, default=8)
    model.add_argument("--n-hist", type=int, default=1)
    model.add_argument("--dropout", type=float, default=0.1)
    model.add_argument("--plan-weight", type=float, default=1.0)
    model.add_argument("--action-weight", type=float, default=1.0)
    model.add_argument("--lang-max-len", type=int, help="language plan budget in tokens (default: longest label)")
    model.add_argument("--visual-max-len", type=int, help="visual plan budget in tokens (default: longest label)")
    model.add_argument("--vlm", default="{}", help='JSON overrides of VLMConfig, e.g. \'{"n_layers": 2}\'')
    model.add_argument("--init-from", help="checkpoint whose weights initialise the model (H: its high level, "
                                           "from an integrated model trained with the same plans and size)")
    model.add_argument("--vlm-pretrain", help="demo file with annotations (e.g. the pretrain suite's): start the "
                                              "VLM from the caption-pretrained VLM of its size, trained once, cached")
    model.add_argument("--vlm-pretrain-steps", type=int, help="pretraining steps (default: PretrainConfig.steps)")
    model.add_argument("--vlm-pretrain-cache", help="cache folder of pretrained VLMs (default: cache/vlm)")
    model.add_argument("--image-tokenizer-steps", type=int, default=IMAGE_TOKENIZER_STEPS,
                       help="training steps of the IF tokenizer")
    data = p.add_argument_group("data (DatasetConfig)")
    data.add_argument("--views", default="agentview,eye_in_hand")
    data.add_argument("--image-size", type=int, help="resize frames to this size (default: the file's)")
    data.add_argument("--action-key", default="actions", help="actions (deltas) or abs_actions")
    data.add_argument("--tasks", help="comma-separated task names (default: every task in the files)")
    data.add_argument("--data-fraction", type=float, default=1.0)
    run = p.add_argument_group("training (TrainConfig)")
    d = TrainConfig()
    run.add_argument("--steps", type=int, default=d.steps)
    run.add_argument("--batch-size", type=int, default=d.batch_size, help="per process")
    run.add_argument("--lr", type=float, default=d.lr)
    run.add_argument("--min-lr", type=float, default=d.min_lr)
    run.add_argument("--warmup-steps", type=int, default=d.warmup_steps)
    run.add_argument("--weight-decay", type=float, default=d.weight_decay)
    run.add_argument("--grad-clip", type=float, default=d.grad_clip, help="max gradient norm; 0 disables")
    run.add_argument("--ema", type=float, help="EMA decay, e.g. 0.999 (default: no EMA)")
    run.add_argument("--bf16", action="store_true", help="bf16 autocast (measure first: slower on CPU at small width)")
    run.add_argument("--device", default=d.device)
    run.add_argument("--seed", type=int, default=d.seed)
    run.add_argument("--log-every", type=int, default=d.log_every)
    run.add_argument("--ckpt-every", type=int, default=d.ckpt_every)
    run.add_argument("--stop-at", type=int, help="end this run at this step (checkpointed); rerun to resume")
    run.add_argument("--no-progress", action="store_true")
    return p


def _first_image_size(path: str, view: str) -> int:
    from vlaos_core.demos import DemoFile
    with DemoFile(path) as demos:
        obs = demos.demo(demos.demo_names[0])["obs"]
    if f"{view}_rgb" not in obs:
        raise ValueError(f"--views {view}: {path} has no obs/{view}_rgb; expected views among "
                         f"{sorted(k[:-4] for k in obs if k.endswith('_rgb'))}")
    return int(obs[f"{view}_rgb"].shape[1])


# What a training run writes into its folder: what --overwrite deletes (nothing else in the folder).
RUN_FILES = (CHECKPOINT, PREVIOUS_CHECKPOINT, "config.json", "norm_stats.json", "metrics.jsonl", "tokenizer.json",
             "image_tokenizer.pt", "image_tokenizer.pt.json")


def _check_paths(args) -> None:
    """Every path the command reads or writes, checked before any work (PathError names flag and path)."""
    for path in args.data:
        paths.input_file("--data", path)
    for flag, path in (("--init-from", args.init_from), ("--vlm-pretrain", args.vlm_pretrain)):
        if path:
            paths.input_file(flag, path)
    paths.output_dir("--out", args.out)
    if args.vlm_pretrain_cache:
        paths.output_dir("--vlm-pretrain-cache", args.vlm_pretrain_cache)


def _json_object(flag: str, text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"{flag} {text!r} is not valid JSON ({error}); expected an object like "
                         "'{\"n_layers\": 2}'") from None
    if not isinstance(value, dict):
        raise ValueError(f"{flag} {text!r} is a JSON {type(value).__name__}; expected an object like "
                         "'{\"n_layers\": 2}'")
    return value


@dataclass
class BuiltRun:
    """What `build_run` returns: a fresh model, its dataset and the configs as resolved from the data."""
    model: torch.nn.Module
    dataset: object          # DemoDataset
    tokenizer: object        # Tokenizer
    model_cfg: object        # VLAConfig: loc grid, number of views and plan budgets filled in
    data_cfg: object         # DatasetConfig: the model's chunk, history, image size and plans


def one_rank_at_a_time(make):
    """make() on rank 0 first, then on each other rank in turn: rank 0 trains and caches what the others then
    load (the IF tokenizer, the pretrained VLM). A plain call outside torchrun."""
    rank, world = (dist.get_rank(), dist.get_world_size()) if dist.is_initialized() else (0, 1)
    result = None
    for turn in range(world):
        if turn == rank:
            result = make()
        if world > 1:
            dist.barrier()
    return result


def build_run(data, model_cfg, data_cfg, out_dir, seed: int = 0, lang_max_len: int | None = None,
              visual_max_len: int | None = None, tokenizer=None,
              image_tokenizer_steps: int = IMAGE_TOKENIZER_STEPS,
              image_tokenizer_path=None, vlm_pretrain: dict | None = None) -> BuiltRun:
    """The model and dataset of one training run on demo file(s) `data` (what `python -m vlaos_core train`
    and `experiment.run_spec` both train).

    The model config is the authority on chunk, n_hist, image_size and plans (copied into the dataset
    config); the dataset config on views (n_views) and which demos; the annotations on the loc grid. Plan
    budgets default to the longest label, so a head can emit its own labels. `tokenizer`: reuse one (e.g.
    the tokenizer of the model an H run initialises from), else one is fitted on the data's texts. The IF
    image tokenizer is trained once on the training frames and cached at `image_tokenizer_path` (default
    out_dir/image_tokenizer.pt; runs that pass one path share it while their frames, steps and seed match;
    under torchrun rank 0 trains it, the others then read its cache). Weights are seeded by `seed`,
    identical on every rank and every resume. `vlm_pretrain` = {"source": demo file(s) with annotations,
    "steps": N, "cache_dir": folder}: the VLM (H: the high level's) starts from the caption-pretrained VLM of
    its size (the paper's LLaVA stage, `model/pretrain.py`), trained once and cached. Rank 0 writes
    out_dir/tokenizer.json. Raises ValueError (ConfigError, DatasetError, DemoFormatError) naming the bad field.
    """
    from vlaos_core.dataset import DemoDataset, text_corpus
    from vlaos_core.model.image_tokenizer import ImageTokenizerConfig, cached_image_tokenizer
    from vlaos_core.model.tokenizer import Tokenizer
    from vlaos_core.model.vla import build_vla

    rank = dist.get_rank() if dist.is_initialized() else 0
    texts, loc_grid = text_corpus(data, data_cfg.validate())
    model_cfg = replace(model_cfg, n_views=len(data_cfg.views), loc_grid=loc_grid or model_cfg.loc_grid).validate()
    data_cfg = replace(data_cfg, chunk=model_cfg.chunk, n_hist=model_cfg.n_hist, image_size=model_cfg.image_size,
                       plans=model_cfg.plans,
                       visual_plan_image=model_cfg.paradigm == "H" and "V" in model_cfg.plans).validate()
    out_dir = Path(out_dir)
    tokenizer = tokenizer or Tokenizer.fit(texts, loc_grid=model_cfg.loc_grid)
    dataset = DemoDataset(data, data_cfg, tokenizer)
    budgets = {}
    for name, given in (("lang", lang_max_len), ("visual", visual_max_len)):
        labels = getattr(dataset, f"{name}_ids", None)
        if labels is not None and given is not None and given < labels.shape[1]:
            raise ValueError(f"--{name}-max-len={given} is shorter than the longest {name} plan label "
                             f"({labels.shape[1]} tokens with BOS/EOS); expected >= {labels.shape[1]}")
        if given is not None or labels is not None:
            budgets[f"{name}_max_len"] = given or labels.shape[1]
    model_cfg = replace(model_cfg, **budgets).validate()
    image_tokenizer = None
    if "IF" in model_cfg.plans:
        # Trained once on the training frames, then frozen.
        frames = dataset.goal_frames[:: max(1, len(dataset.goal_frames) // 4096)].transpose(0, 2, 3, 1)
        tok_cfg = ImageTokenizerConfig(image_size=dataset.image_size)
        path = str(image_tokenizer_path or out_dir / "image_tokenizer.pt")
        image_tokenizer = one_rank_at_a_time(
            lambda: cached_image_tokenizer(path, frames, tok_cfg, image_tokenizer_steps, seed=seed))
    torch.manual_seed(seed)
    model = build_vla(model_cfg, tokenizer, image_tokenizer)
    if vlm_pretrain:
        _init_vlm_from_pretrained(model, tokenizer, vlm_pretrain, rank)
    if rank == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
        _save_tokenizer(out_dir / "tokenizer.json", tokenizer)
    return BuiltRun(model, dataset, tokenizer, model_cfg, data_cfg)


def _save_tokenizer(path: Path, tokenizer) -> None:
    """Write the run's tokenizer; one already there with another vocabulary belongs to another run's
    checkpoint and is refused, not overwritten."""
    if path.exists():
        try:
            same = json.loads(path.read_text(encoding="utf-8")) == tokenizer.to_dict()
        except ValueError:
            same = False
        if not same:
            raise ValueError(f"{path} holds another run's tokenizer (other data or plans); expected this run's: "
                             "use another out_dir (or --overwrite)")
        return
    tokenizer.save(path)


def _init_vlm_from_pretrained(model, tokenizer, settings: dict, rank: int) -> None:
    from vlaos_core.model.pretrain import init_from_pretrained
    from vlaos_core.model.vla import ConfigError

    vlm = getattr(getattr(model, "high", model), "vlm", None)
    if vlm is None:
        raise ConfigError(f"VLAConfig.paradigm={model.cfg.paradigm!r}: has no VLM to initialise from the "
                          "pretrained one; expected one of A, I-I, I-E, H")
    unknown = sorted(set(settings) - {"source", "steps", "cache_dir"})
    if unknown or "source" not in settings:
        raise ValueError(f"vlm_pretrain={settings!r}: expected keys source (demo files), steps, cache_dir")
    one_rank_at_a_time(lambda: init_from_pretrained(vlm, tokenizer, settings["source"], steps=settings.get("steps"),
                                                    cache_dir=settings.get("cache_dir"), progress=rank == 0))


def main(argv: list[str]) -> int:
    from vlaos_core.dataset import DatasetConfig
    from vlaos_core.model.tokenizer import Tokenizer
    from vlaos_core.model.vla import VLAConfig

    args = _parser().parse_args(argv)
    rank = 0
    try:
        cfg = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, min_lr=args.min_lr,
                          warmup_steps=args.warmup_steps, weight_decay=args.weight_decay,
                          grad_clip=args.grad_clip or None, ema=args.ema, bf16=args.bf16, device=args.device,
                          seed=args.seed, log_every=args.log_every, ckpt_every=args.ckpt_every, out_dir=args.out,
                          stop_at=args.stop_at, progress=not args.no_progress).validate()
        _check_paths(args)
        vlm_overrides = _json_object("--vlm", args.vlm)
        rank, world = init_distributed(cfg.device)
        if args.overwrite and rank == 0:
            for name in RUN_FILES:
                (Path(args.out) / name).unlink(missing_ok=True)
        if dist.is_initialized():
            dist.barrier()   # the other ranks start once rank 0 has cleared the folder
        views = tuple(v for v in args.views.split(",") if v)
        data_cfg = DatasetConfig(views=views, action_key=args.action_key, data_fraction=args.data_fraction,
                                 seed=cfg.seed, tasks=tuple(args.tasks.split(",")) if args.tasks else None)
        model_cfg = VLAConfig(paradigm=args.paradigm, plans=args.plan, size=args.size, action_loss=args.action_loss,
                              chunk=args.chunk, n_hist=args.n_hist,
                              image_size=args.image_size or _first_image_size(args.data[0], views[0]),
                              dropout=args.dropout, plan_weight=args.plan_weight, action_weight=args.action_weight,
                              vlm=vlm_overrides)
        tokenizer_path = Path(args.init_from).parent / "tokenizer.json" if args.init_from else None
        tokenizer = Tokenizer.load(tokenizer_path) if tokenizer_path and tokenizer_path.exists() else None
        run = build_run(args.data, model_cfg, data_cfg, args.out, seed=cfg.seed, lang_max_len=args.lang_max_len,
                        visual_max_len=args.visual_max_len, tokenizer=tokenizer,
                        image_tokenizer_steps=args.image_tokenizer_steps,
                        vlm_pretrain={"source": args.vlm_pretrain, "steps": args.vlm_pretrain_steps,
                                      "cache_dir": args.vlm_pretrain_cache} if args.vlm_pretrain else None)
        model = run.model
        if args.init_from:
            state = evaluated_state(load_checkpoint(args.init_from)[0])
            model.from_integrated(state) if run.model_cfg.paradigm == "H" else model.load_state_dict(state)
        result = train(model, run.dataset, cfg)
    except (ValueError, FloatingPointError) as error:  # ConfigError, DatasetError, DemoFormatError, PathError,
        print(f"error: {error}", file=sys.stderr)      # a mismatched or unreadable checkpoint, a diverged run
        return 2
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
    if rank == 0:
        print(json.dumps(asdict(result)))
    return 0
