"""VLM pretraining stage (the paper's LLaVA step): scene captions -> next-token loss -> a cached VLM.

VLA-OS turns Qwen2.5 into a VLM by fine-tuning vision encoders + projector + LLM together on LLaVA-1.5's
caption subset (Prismatic's single stage), then initialises every VLA variant from it. The kit does the same
on captions it writes itself from the benchmark's frames: which objects are where, in words and in `<loc_i>`
tokens, e.g. "the red cube is at <loc_99> in <loc_83><loc_116>, left of the bowl. ... the gripper is at
<loc_118>." Boxes and the gripper pixel come from a demo file's annotations (`bboxes_px`, `flow_px[:, 0]`,
`object_names`). Learning where things are from pixels is what eats a small policy's CPU minutes
(DESIGN.md), so it is taught once here and reused.

The result is cached under `cache/vlm/<size>-<hash>.pt` (atomic), the hash covering the VLM config (all but
its vocabulary), the pretraining config and the caption data. The cache holds the caption tokenizer; the
returned VLM is re-indexed to the caller's tokenizer (rows of shared pieces copied, new pieces freshly
initialised), so one pretrained VLM serves every downstream vocabulary.

`python -m vlaos_core.train.pretrain --data FILE.hdf5 --size S --steps N` runs it and prints the loss.
"""
import argparse
import dataclasses
import hashlib
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from vlaos_core.config import Config
from vlaos_core.data.demos import DemoFile
from vlaos_core.data.visual_plan import loc_token
from vlaos_core.model.backbone import VLM, VLMConfig, load_vlm, save_vlm
from vlaos_core.model.tokenizer import Tokenizer
from vlaos_core.train.trainer import fit

DEFAULT_CACHE = Path(__file__).resolve().parents[2] / "cache" / "vlm"


@dataclass
class PretrainConfig(Config):
    steps: int = 1000
    batch_size: int = 32
    lr: float = 1e-3           # the paper's 2e-5 fine-tunes pretrained LLMs; these start from scratch
    weight_decay: float = 0.1
    warmup_ratio: float = 0.03
    grad_clip: float = 1.0
    frame_stride: int = 2      # caption every k-th frame of each demo
    max_caption_len: int = 96
    holdout_every: int = 10    # every k-th episode is held out to measure localisation (0: none)
    seed: int = 0


@dataclass
class CaptionSet:
    frames: np.ndarray         # uint8 [N, H, W, 3], upright agentview frames
    captions: list             # N strings
    loc_grid: int              # P of the captions' <loc_i> tokens
    episode: np.ndarray | None = None  # int [N]: which demo each frame came from (None: all one episode)

    def episodes(self) -> np.ndarray:
        return np.zeros(len(self.frames), np.int64) if self.episode is None else np.asarray(self.episode)

    def fingerprint(self) -> str:
        h = hashlib.sha256(np.ascontiguousarray(self.frames).tobytes())
        h.update(self.episodes().astype(np.int64).tobytes())
        h.update("\n".join(self.captions).encode())
        h.update(str(self.loc_grid).encode())
        return h.hexdigest()[:16]


def describe_frame(names, bboxes, gripper_uv, image_size: int, P: int, rng: np.random.Generator) -> str:
    """One caption: every visible object's centre and box as loc tokens, a relation to the next object
    (image-plane: left/right of, behind/in front of), then the gripper's loc token."""

    visible = [j for j in range(len(names)) if bboxes[j][0] >= 0]
    order = [visible[j] for j in rng.permutation(len(visible))]
    centre = {j: ((bboxes[j][0] + bboxes[j][2] + 1) / 2, (bboxes[j][1] + bboxes[j][3] + 1) / 2) for j in order}
    sentences = []
    for a, b in zip(order, order[1:] + [None]):
        (u, v), box = centre[a], bboxes[a]
        text = (f"the {names[a]} is at <loc_{loc_token(u, v, image_size, P)}> in "
                f"<loc_{loc_token(box[0], box[1], image_size, P)}><loc_{loc_token(box[2], box[3], image_size, P)}>")
        if b is not None:
            du, dv = u - centre[b][0], v - centre[b][1]
            if abs(du) >= abs(dv):
                text += f", {'left' if du < 0 else 'right'} of the {names[b]}"
            else:  # rows grow towards the camera: a smaller row is farther away
                text += f", {'behind' if dv < 0 else 'in front of'} the {names[b]}"
        sentences.append(text + ".")
    gu, gv = gripper_uv
    if 0 <= gu < image_size and 0 <= gv < image_size:
        sentences.append(f"the gripper is at <loc_{loc_token(gu, gv, image_size, P)}>.")
    return " ".join(sentences) or "the table is empty."


def scene_captions(demo_path, frame_stride: int = 2, seed: int = 0) -> CaptionSet:
    """Agentview frames of every demo (every `frame_stride`-th step) with their captions."""

    if frame_stride < 1:
        raise ValueError(f"frame_stride must be >= 1, got {frame_stride}")
    rng = np.random.default_rng(seed)
    frames, captions, episode, grid = [], [], [], None
    with DemoFile(demo_path) as f:
        for index, name in enumerate(f.demo_names):
            ann = f.annotations(name)  # a clear DemoFormatError if the file was collected with --no-annotate
            rgb = f.demo(name)["obs"]["agentview_rgb"]
            P, size = int(ann["P"]), int(ann["image_size"])
            if grid not in (None, P):
                raise ValueError(f"{demo_path}: {name} uses a {P}x{P} loc grid, earlier demos {grid}x{grid}")
            grid = P
            for t in range(0, len(rgb), frame_stride):
                frames.append(rgb[t])
                episode.append(index)
                captions.append(describe_frame(ann["object_names"], ann["bboxes_px"][t], ann["flow_px"][t, 0],
                                               size, P, rng))
    return CaptionSet(np.stack(frames), captions, grid, np.array(episode))


def caption_loss(vlm: VLM, images, ids, mask):
    """Next-token cross-entropy on the caption given the images: the last image token predicts the first word."""
    out = vlm(images, ids, mask, causal=True)   # the caption is written word by word, whatever the VLM's prefix
    logits = vlm.lm_logits(out.hidden[:, out.image_tokens:out.image_tokens + ids.shape[1] - 1])
    targets = ids[:, 1:].masked_fill(~mask[:, 1:], -100)
    return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), targets.reshape(-1), ignore_index=-100)


@torch.no_grad()
def localisation_report(vlm: VLM, tokenizer: Tokenizer, frames: np.ndarray, captions: list, batch_size: int = 64):
    """Teacher-forced reading of the captions' loc tokens: exact-cell accuracy and mean cell error (Chebyshev,
    in grid cells) of the best loc token, with the true images and with every caption paired with another
    frame's image (a model that does not look gets the same score both ways)."""
    P = tokenizer.loc_grid
    lo, hi = tokenizer.loc_id(0), tokenizer.loc_id(P * P - 1)
    ids, mask = tokenizer.encode_batch(captions)
    device = next(vlm.parameters()).device
    report = {"frames": len(captions)}
    own = np.arange(len(frames))
    for label, order in (("", own), ("_other_image", np.roll(own, len(frames) // 2))):
        hits, errors = [], []
        for start in range(0, len(captions), batch_size):
            rows = slice(start, start + batch_size)
            images = torch.from_numpy(frames[order[rows]]).to(device).permute(0, 3, 1, 2)[:, None].float() / 255
            out = vlm(images, ids[rows].to(device), mask[rows].to(device), causal=True)
            n = out.image_tokens
            logits = vlm.lm_logits(out.hidden[:, n:n + ids.shape[1] - 1]).cpu()
            target = ids[rows, 1:]
            is_loc = (target >= lo) & (target <= hi) & mask[rows, 1:]
            guess = logits[..., lo:hi + 1].argmax(-1)[is_loc]
            truth = target[is_loc] - lo
            hits.append(guess == truth)
            errors.append(torch.maximum((guess // P - truth // P).abs(), (guess % P - truth % P).abs()))
        report[f"loc_accuracy{label}"] = torch.cat(hits).float().mean().item()
        report[f"loc_cell_error{label}"] = torch.cat(errors).float().mean().item()
    return report


def pretrain(cfg: VLMConfig, data: CaptionSet, pcfg: PretrainConfig, device=None, progress: bool = True):
    """Train a fresh VLM on the captions (less every `holdout_every`-th episode).

    -> (VLM on CPU, the caption Tokenizer, record {"losses": per step, "heldout": localisation_report or None}).
    """

    if data.frames.ndim != 4 or data.frames.shape[1:] != (cfg.image_size, cfg.image_size, 3):
        raise ValueError(f"caption frames must be uint8 [N, {cfg.image_size}, {cfg.image_size}, 3] "
                         f"(VLMConfig.image_size), got {list(data.frames.shape)}")
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    torch.manual_seed(pcfg.seed)
    tokenizer = Tokenizer.fit(data.captions, data.loc_grid)
    vlm = VLM(dataclasses.replace(cfg, vocab_size=tokenizer.vocab_size)).to(device).train()
    episode = data.episodes()
    every = pcfg.holdout_every
    held = episode % every == every - 1 if every else np.zeros(len(episode), bool)
    if held.all():
        held[:] = False  # too few episodes to hold one out: train on all, report nothing
    train_rows = np.flatnonzero(~held)
    ids, mask = tokenizer.encode_batch([data.captions[i] for i in train_rows], max_len=pcfg.max_caption_len)
    frames = torch.from_numpy(data.frames[train_rows])

    gen = torch.Generator().manual_seed(pcfg.seed)

    def loss_of_step(step):
        idx = torch.randint(len(frames), (pcfg.batch_size,), generator=gen)
        length = int(mask[idx].sum(1).max())  # trim the batch to its longest caption
        images = frames[idx].to(device).permute(0, 3, 1, 2)[:, None].float() / 255
        return caption_loss(vlm, images, ids[idx, :length].to(device), mask[idx, :length].to(device))

    losses = fit(vlm, loss_of_step, pcfg.steps, pcfg.lr, pcfg.weight_decay,
                 warmup=max(1, round(pcfg.warmup_ratio * pcfg.steps)), grad_clip=pcfg.grad_clip,
                 desc=f"pretrain VLM-{cfg.size}" if progress else None)
    vlm.eval()
    heldout = None
    if held.any():
        held_captions = [data.captions[i] for i in np.flatnonzero(held)]
        heldout = localisation_report(vlm, tokenizer, data.frames[held], held_captions)
    return vlm.cpu(), tokenizer, {"losses": losses, "heldout": heldout}


def adapt_vocabulary(vlm: VLM, src: Tokenizer, dst: Tokenizer, into: VLM | None = None) -> VLM:
    """`vlm`'s weights indexed by `dst`'s ids, written into `into` (or a new VLM): every vocabulary-sized
    tensor (embedding, an untied LM head) takes the rows of pieces both tokenizers know; pieces only `dst`
    has keep `into`'s initialisation."""
    if src.loc_grid != dst.loc_grid:
        raise ValueError(f"tokenizers disagree on the loc grid: {src.loc_grid} vs {dst.loc_grid}")
    out = into if into is not None else VLM(dataclasses.replace(vlm.cfg, vocab_size=dst.vocab_size))
    shared = [(i, src.piece_to_id[p]) for i, p in enumerate(dst.id_to_piece) if p in src.piece_to_id]
    dst_rows, src_rows = (torch.tensor(x) for x in zip(*shared))
    state = {key: value.clone() for key, value in out.state_dict().items()}
    vocabulary = set(vlm.vocabulary_keys())
    for key, value in vlm.state_dict().items():
        if key in vocabulary:
            state[key][dst_rows] = value[src_rows]
        elif value.shape == state[key].shape:
            state[key] = value
        else:
            raise ValueError(f"{key}: shape {list(value.shape)} does not fit {list(state[key].shape)}")
    out.load_state_dict(state)
    return out.eval() if into is None else out


def cache_path(cfg: VLMConfig, data: CaptionSet, pcfg: PretrainConfig, cache_dir=None) -> Path:
    key = json.dumps({"vlm": {**cfg.resolved().to_dict(), "vocab_size": None}, "pretrain": pcfg.to_dict(),
                      "data": data.fingerprint()}, sort_keys=True)
    return Path(cache_dir or DEFAULT_CACHE) / f"{cfg.size}-{hashlib.sha256(key.encode()).hexdigest()[:12]}.pt"


def _load_or_pretrain(cfg: VLMConfig, source, pcfg: PretrainConfig, cache_dir, device, progress):
    """-> (the pretrained VLM in the caption vocabulary, the caption tokenizer), from the cache when present."""
    data = source if isinstance(source, CaptionSet) else scene_captions(source, pcfg.frame_stride, pcfg.seed)
    path = cache_path(cfg, data, pcfg, cache_dir)
    if path.exists():
        vlm, saved = load_vlm(path)
        if progress:
            print(f"pretrained VLM-{cfg.size}: loaded {path}", file=sys.stderr)
        return vlm, Tokenizer.from_dict(saved["tokenizer"], where=str(path))
    start, cpu_start = time.perf_counter(), time.process_time()
    vlm, caption_tokenizer, record = pretrain(cfg, data, pcfg, device, progress)
    save_vlm(vlm, path, tokenizer=caption_tokenizer.to_dict(), pretrain=pcfg.to_dict(), data=data.fingerprint(),
             seconds=time.perf_counter() - start, cpu_seconds=time.process_time() - cpu_start, **record)
    if progress:
        losses = record["losses"]
        print(f"pretrained VLM-{cfg.size}: loss {losses[0]:.3f} -> {losses[-1]:.3f}, held out "
              f"{record['heldout']}, saved {path}", file=sys.stderr)
    return vlm, caption_tokenizer


def pretrained_vlm(cfg: VLMConfig, source, steps: int | None = None, tokenizer: Tokenizer | None = None,
                   pcfg: PretrainConfig | None = None, cache_dir=None, device=None, progress: bool = True) -> VLM:
    """The pretrained VLM for `cfg`: loaded from the cache if this (config, data, pretraining config) was
    trained before, else pretrained now and cached. `source`: a demo HDF5 path (with annotations) or a
    CaptionSet. With `tokenizer`, the result takes its ids (vocab_size = tokenizer.vocab_size)."""
    pcfg = dataclasses.replace(pcfg or PretrainConfig(), **({} if steps is None else {"steps": steps}))
    vlm, caption_tokenizer = _load_or_pretrain(cfg, source, pcfg, cache_dir, device, progress)
    return vlm if tokenizer is None else adapt_vocabulary(vlm, caption_tokenizer, tokenizer)


def init_from_file(vlm: VLM, tokenizer: Tokenizer, path) -> VLM:
    """Initialise `vlm` in place from the pretrained VLM cached at `path` (a file `pretrained_vlm` wrote),
    refusing one of another size or architecture, or with a vocabulary this tokenizer cannot take, by name."""
    pretrained, saved = load_vlm(path)
    if "tokenizer" not in saved:
        raise ValueError(f"{path}: not a pretrained VLM (it has no caption tokenizer); expected a file of cache/vlm")
    ours, theirs = ({**c.resolved().to_dict(), "vocab_size": None} for c in (vlm.cfg, pretrained.cfg))
    differing = sorted(k for k in ours if ours[k] != theirs[k])
    if differing:
        raise ValueError(f"{path}: the pretrained VLM is size {pretrained.cfg.size}, this run's VLM is size "
                         f"{vlm.cfg.size}; they differ in "
                         f"{', '.join(f'{k} ({theirs[k]} vs {ours[k]})' for k in differing)}")
    caption_tokenizer = Tokenizer.from_dict(saved["tokenizer"], where=str(path))
    if caption_tokenizer.vocab_size != pretrained.cfg.vocab_size:
        raise ValueError(f"{path}: its vocabulary has {caption_tokenizer.vocab_size} tokens but its embedding "
                         f"{pretrained.cfg.vocab_size} rows; the file is inconsistent, pretrain it again")
    if caption_tokenizer.loc_grid != tokenizer.loc_grid:
        raise ValueError(f"{path}: the pretrained VLM's vocabulary has a {caption_tokenizer.loc_grid}x"
                         f"{caption_tokenizer.loc_grid} loc grid, this run's tokenizer a {tokenizer.loc_grid}x"
                         f"{tokenizer.loc_grid} one; pretrain on captions at the run's image size and loc grid")
    return adapt_vocabulary(pretrained, caption_tokenizer, tokenizer, into=vlm)


def init_from_pretrained(vlm: VLM, tokenizer: Tokenizer, source, steps: int | None = None,
                         pcfg: PretrainConfig | None = None, cache_dir=None, device=None, progress: bool = True) -> VLM:
    """Initialise `vlm` (e.g. a VLA's `model.vlm`, built with vocab_size = tokenizer.vocab_size) in place from
    the pretrained VLM of its config; token rows the captions never used keep `vlm`'s own initialisation."""
    if vlm.cfg.vocab_size != tokenizer.vocab_size:
        raise ValueError(f"vlm.cfg.vocab_size = {vlm.cfg.vocab_size} but the tokenizer has {tokenizer.vocab_size} "
                         f"ids; build the VLM with vocab_size=tokenizer.vocab_size")
    pcfg = dataclasses.replace(pcfg or PretrainConfig(), **({} if steps is None else {"steps": steps}))
    pretrained, caption_tokenizer = _load_or_pretrain(vlm.cfg, source, pcfg, cache_dir, device, progress)
    return adapt_vocabulary(pretrained, caption_tokenizer, tokenizer, into=vlm)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m vlaos_core.train.pretrain",
                                     description="pretrain (or load the cached) VLM on scene captions")
    parser.add_argument("--data", required=True, help="demo HDF5 with annotations (python -m vlaos_core collect)")
    parser.add_argument("--size", default="S", choices=["S", "B", "M", "L"])
    parser.add_argument("--steps", type=int, default=PretrainConfig.steps)
    parser.add_argument("--batch-size", type=int, default=PretrainConfig.batch_size)
    parser.add_argument("--lr", type=float, default=PretrainConfig.lr)
    parser.add_argument("--cache-dir", default=None)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    data = scene_captions(args.data, PretrainConfig.frame_stride)
    print(f"{len(data.captions)} captions; e.g. {data.captions[0]!r}")
    cfg = VLMConfig.for_size(args.size, image_size=data.frames.shape[1])
    pcfg = PretrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr)
    start = time.perf_counter()
    pretrained_vlm(cfg, data, pcfg=pcfg, cache_dir=args.cache_dir)
    path = cache_path(cfg, data, pcfg, args.cache_dir)
    saved = torch.load(path, map_location="cpu", weights_only=True)
    losses = saved["losses"]
    checkpoints = sorted({0, len(losses) // 4, len(losses) // 2, 3 * len(losses) // 4, len(losses) - 1})
    print("loss by step: " + ", ".join(f"{s}: {losses[s]:.3f}" for s in checkpoints))
    print(json.dumps({"size": args.size, "steps": len(losses), "batch_size": pcfg.batch_size,
                      "train_seconds": round(saved["seconds"], 1),
                      "wall_seconds": round(time.perf_counter() - start, 1),
                      "samples_per_s": round(len(losses) * pcfg.batch_size / saved["seconds"], 1),
                      "first_loss": losses[0], "last_loss": losses[-1], "heldout": saved["heldout"],
                      "cache": str(path)}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
