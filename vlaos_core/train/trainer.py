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
config without run-control fields, model config, data config, the data files' names, dataset length, world
size: a copied or moved folder resumes). The learning-rate schedule is a pure
function of the step (`lr_at`), so the step is the scheduler's whole state. Training 2N steps equals
training N, stopping (`stop_at`, a crash, SIGKILL) and resuming to 2N, bitwise on CPU. A checkpoint whose
signature differs refuses to load and names the differing fields. Checkpoints are written to a temp file
and renamed into place; only then does the one before become `checkpoint.prev.pt`. A latest checkpoint
that cannot be read (truncated, corrupt) falls back to the previous one with a warning naming both, or is
refused by name when there is none.

Guards. Norm stats must be finite before they are written; a non-finite loss or gradient norm stops the run
(FloatingPointError naming the step) before the optimiser step, so the checkpoint on disk is the last good
one.

Outputs in out_dir: checkpoint.pt (and checkpoint.prev.pt), config.json (resolved configs; data_paths: the
data files relative to out_dir), norm_stats.json (the dataset's action
and proprio bounds, when it has them), metrics.jsonl (one JSON line per log step: step, epoch, loss and its
parts, lr, samples/s).
"""
import json
import math
import os
import pickle
import random
import sys
import time
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from vlaos_core.atomic import atomic_write
from vlaos_core.data.dataset import collate
from vlaos_core.diff import settings_diff
from vlaos_core.train.config import TrainConfig

# Fields that say how a run is driven, not what it computes: they may differ between a run and its resume.
RUN_CONTROL_FIELDS = ("device", "log_every", "ckpt_every", "out_dir", "stop_at", "progress")
CHECKPOINT = "checkpoint.pt"
PREVIOUS_CHECKPOINT = "checkpoint.prev.pt"   # the one before, kept until the latest is fully written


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


def cosine_lr(step: int, total: int, peak: float, floor: float = 0.0, warmup: int = 0) -> float:
    """Every stage's schedule: the learning rate of optimiser step `step` (0-based), a linear warmup over
    `warmup` steps, then a cosine from `peak` down to `floor` at step `total`."""
    if step < warmup:
        return peak * (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return floor + 0.5 * (peak - floor) * (1 + math.cos(math.pi * min(progress, 1.0)))


def lr_at(step: int, cfg: TrainConfig) -> float:
    """The run's schedule: warmup, then cosine from lr to min_lr."""
    return cosine_lr(step, cfg.steps, cfg.lr, cfg.min_lr, cfg.warmup_steps)


def epoch_order(n: int, epoch: int, seed: int, rank: int = 0, world: int = 1) -> np.ndarray:
    """This rank's sample indices for one epoch (see the module docstring)."""
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed + epoch)).numpy()
    return perm[rank::world]


def adamw(model: torch.nn.Module, lr: float, weight_decay: float, betas=(0.9, 0.999)) -> torch.optim.AdamW:
    """Every stage's optimiser: AdamW with weight decay on matrices only (nanoGPT's split): decaying gains and
    biases only hurts."""
    params = [p for p in model.parameters() if p.requires_grad]
    groups = [{"params": [p for p in params if p.dim() >= 2], "weight_decay": weight_decay},
              {"params": [p for p in params if p.dim() < 2], "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=lr, betas=betas)


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    return adamw(model, cfg.lr, cfg.weight_decay, cfg.betas)


def fit(model: torch.nn.Module, loss_of_step, steps: int, lr: float, weight_decay: float = 0.0, warmup: int = 0,
        grad_clip: float | None = None, desc: str | None = None) -> list[float]:
    """The short loop of the pretraining stages (VLM captions, the IF image tokenizer): `loss_of_step(step)`
    draws its own batch and returns the loss; the optimiser and schedule are the run's (adamw, cosine_lr, to 0).
    No checkpoints: a stage takes minutes and its result is cached whole. Returns the loss of every step."""
    optimizer = adamw(model, lr, weight_decay)
    losses = []
    bar = tqdm(range(steps), desc=desc, disable=desc is None)
    for step in bar:
        for group in optimizer.param_groups:
            group["lr"] = cosine_lr(step, steps, lr, warmup=warmup)
        loss = loss_of_step(step)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
        optimizer.step()
        losses.append(loss.item())
        bar.set_postfix(loss=f"{losses[-1]:.3f}")
    return losses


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
    """A config (object with to_dict, dataclass, dict, or None) as JSON-plain data (tuples become lists). A
    class's own to_dict comes first: it may leave out a field at its default (VLAConfig.point_cloud), so that
    the signatures of runs from before the field was added still match."""
    if obj is None:
        return None
    if hasattr(obj, "to_dict"):
        obj = obj.to_dict()
    elif is_dataclass(obj):
        obj = asdict(obj)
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
    # The data files by name, not by path: a runs folder copied or moved with its data still resumes (the
    # dataset's config and length say the rest of what the data was).
    return {"train": {k: v for k, v in as_plain(cfg).items() if k not in RUN_CONTROL_FIELDS},
            "model": as_plain(getattr(model, "cfg", None)), "data": as_plain(getattr(dataset, "cfg", None)),
            "data_files": [Path(p).name for p in paths] if paths else None,
            "dataset_len": len(dataset), "world_size": world}


# Config fields added after runs were saved: a signature from before a field existed means its default, so
# such a run still resumes whether the field is absent from either side or present at its default.
ADDED_LATER = {"model": {"point_cloud": 0, "action_keypoints": False},
               "data": {"point_cloud": False, "privileged": False, "mask_padding": True}}


def _with_later_fields(signature: dict) -> dict:
    out = dict(signature)
    for section, defaults in ADDED_LATER.items():
        if isinstance(out.get(section), dict):
            out[section] = {**defaults, **out[section]}
    if isinstance(out.get("data_files"), list):   # checkpoints before the names held absolute paths
        out["data_files"] = [Path(p).name for p in out["data_files"]]
    return out


def signature_diff(saved: dict, current: dict) -> list[str]:
    """settings_diff of two run signatures, a later field's default the same as its absence."""
    return settings_diff(_with_later_fields(saved), _with_later_fields(current))


def _resume(ckpt_path: Path, signature: dict, model, optimizer, ema, rank: int, device) -> tuple[Position, Path]:
    """Restore a run from ckpt_path (or its previous checkpoint, see load_checkpoint) -> (position, source)."""
    ckpt, source = load_checkpoint(ckpt_path)
    diff = signature_diff(ckpt["signature"], signature)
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
    diff = signature_diff({k: saved.get(k, "<absent>") for k in signature}, as_plain(signature))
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


def _write_run_files(out_dir: Path, signature: dict, cfg: TrainConfig, stats, start_step: int, data_paths) -> Path:
    # data_paths: where the data files are, relative to the run folder (run_folder.load_run finds them there
    # after the runs folder is copied or moved whole)
    relative = [os.path.relpath(Path(p).resolve(), out_dir.resolve()) for p in data_paths or []]
    _write_json(out_dir / "config.json", {**signature, "train": as_plain(cfg), "data_paths": relative})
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
    metrics_path = (_write_run_files(out_dir, signature, cfg, stats, start_step, getattr(dataset, "paths", None))
                    if rank == 0 else None)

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
            record = _log_window(pos, lr, time.perf_counter() - window_start, cfg, world, metrics_path, bar)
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


def _log_window(pos: "Position", lr: float, elapsed: float, cfg: TrainConfig, world: int, metrics_path, bar) -> dict:
    """The window's mean losses (averaged over ranks), lr and throughput: a line of metrics.jsonl (rank 0,
    the one with a metrics_path) and the progress bar's postfix."""
    keys = sorted(pos.loss_sums)
    means = torch.stack([pos.loss_sums[k] for k in keys]) / pos.window_steps
    if world > 1:
        dist.all_reduce(means)
        means /= world
    record = {"step": pos.step, "epoch": pos.epoch, **dict(zip(keys, means.tolist())), "lr": lr,
              "samples_per_s": pos.window_steps * cfg.batch_size * world / max(elapsed, 1e-9)}
    if metrics_path is not None:
        with open(metrics_path, "a") as f:
            f.write(json.dumps(record) + "\n")
        bar.set_postfix(loss=f"{record['loss']:.4f}", sps=f"{record['samples_per_s']:.0f}")
    return record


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
