"""`python -m vlaos_core train`: train a VLA-OS model on demo files (torchrun for DDP)."""
import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from vlaos_core import paths
from vlaos_core.spec import PARADIGM_PARTS, plans_from_cli
from vlaos_core.train.config import IMAGE_TOKENIZER_STEPS, TrainConfig

# Only what parsing needs is imported here (`--help` answers at once); torch, the data and the models are
# imported by the command itself.


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m vlaos_core train", description="Train a VLA-OS model on demo files. "
                                "Under `torchrun --nproc_per_node N -m vlaos_core train ...` it trains with DDP.")
    p.add_argument("--data", nargs="+", required=True,
                   help="demo HDF5 file(s) (the layout of data/demos.py, or LIBERO's)")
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
    data.add_argument("--tasks", help="comma-separated task names, with or without their '<suite>/' "
                      "(default: every task in the files)")
    data.add_argument("--data-fraction", type=float, default=1.0)
    run = p.add_argument_group("training (TrainConfig)")
    d = TrainConfig()
    run.add_argument("--steps", type=int, default=d.steps)
    run.add_argument("--batch-size", type=int, default=d.batch_size, help="per process")
    run.add_argument("--lr", type=float, default=d.lr)
    run.add_argument("--min-lr", type=float, default=d.min_lr)
    run.add_argument("--warmup-steps", type=int,
                     help=f"linear warmup steps (default: {d.warmup_steps}, or a tenth of --steps when shorter)")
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
    from vlaos_core.data.demos import DemoFile
    with DemoFile(path) as demos:
        obs = demos.demo(demos.demo_names[0])["obs"]
    if f"{view}_rgb" not in obs:
        raise ValueError(f"--views {view}: {path} has no obs/{view}_rgb; expected views among "
                         f"{sorted(k[:-4] for k in obs if k.endswith('_rgb'))}")
    return int(obs[f"{view}_rgb"].shape[1])


# What a training run writes into its folder besides its checkpoints: what --overwrite deletes (nothing else).
RUN_FILES = ("config.json", "norm_stats.json", "metrics.jsonl", "tokenizer.json", "image_tokenizer.pt",
             "image_tokenizer.pt.json")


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


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    import torch.distributed as dist

    from vlaos_core.data.dataset import DatasetConfig
    from vlaos_core.model.tokenizer import Tokenizer
    from vlaos_core.model.vla import VLAConfig
    from vlaos_core.train.build import build_run
    from vlaos_core.train.trainer import (
        CHECKPOINT,
        PREVIOUS_CHECKPOINT,
        evaluated_state,
        init_distributed,
        load_checkpoint,
        train,
    )
    rank = 0
    try:
        warmup = min(TrainConfig.warmup_steps, args.steps // 10) if args.warmup_steps is None else args.warmup_steps
        if args.steps >= 1 and not 0 <= warmup <= args.steps:
            raise ValueError(f"--warmup-steps {warmup}: expected 0 to --steps ({args.steps})")
        cfg = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, min_lr=args.min_lr,
                          warmup_steps=warmup, weight_decay=args.weight_decay,
                          grad_clip=args.grad_clip or None, ema=args.ema, bf16=args.bf16, device=args.device,
                          seed=args.seed, log_every=args.log_every, ckpt_every=args.ckpt_every, out_dir=args.out,
                          stop_at=args.stop_at, progress=not args.no_progress).validate()
        _check_paths(args)
        vlm_overrides = _json_object("--vlm", args.vlm)
        rank, world = init_distributed(cfg.device)
        if args.overwrite and rank == 0:
            for name in (CHECKPOINT, PREVIOUS_CHECKPOINT, *RUN_FILES):
                (Path(args.out) / name).unlink(missing_ok=True)
        if dist.is_initialized():
            dist.barrier()   # the other ranks start once rank 0 has cleared the folder
        views = tuple(v for v in args.views.split(",") if v)
        data_cfg = DatasetConfig(views=views, action_key=args.action_key, data_fraction=args.data_fraction,
                                 seed=cfg.seed, tasks=tuple(args.tasks.split(",")) if args.tasks else None)
        model_cfg = VLAConfig(paradigm=args.paradigm, plans=plans_from_cli(args.plan), size=args.size,
                              action_loss=args.action_loss,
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
            if PARADIGM_PARTS[run.model_cfg.paradigm].hierarchical:
                model.from_integrated(state)
            else:
                model.load_state_dict(state)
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
