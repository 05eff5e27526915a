"""Looking inside: the things the tables are made of, drawn from real objects, for the notebooks.

    run = load_run(run_folder(nb.runs_dir, record))     # experiment/run_folder.py: model, tokenizer, stats
    dataset = run.dataset()                             # its training samples (DemoDataset)
    fig = show_batch(dataset)                           # frames of both views, instruction, action chunk, padding
    fig = show_plans(run, dataset)                      # generated language and visual plans beside the labels
    fig = show_foresight(run, dataset)                  # the foresight image beside its target goal image
    fig = show_chunk_timing({"A": run, ...})            # backbone / planning / action ms of one action chunk

Every function returns a matplotlib Figure (`Notebook.save` writes and shows it). Nothing here trains or
steps the simulator: the models are the runner's checkpoints (EMA weights, as evaluated), the samples are the
dataset's, without augmentation.
"""
import textwrap
from collections.abc import Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch

from vlaos_core.data.dataset import DemoDataset, observation_batch
from vlaos_core.data.demos import DemoFile
from vlaos_core.data.visual_plan import overlay_visual_plan
from vlaos_core.experiment.run_folder import RunFolderMissing, TrainedRun, load_run, run_folder
from vlaos_core.model.tokenizer import Tokenizer
from vlaos_core.model.vla import TIMED_CALLS, decode_visual_plan, time_chunk
from vlaos_core.spec import REPRESENTATIONS, ConfigError, plans_label, plans_of_kind

ACTION_DIMS = {"actions": ("dx", "dy", "dz", "dyaw", "gripper"), "abs_actions": ("x", "y", "z", "yaw", "gripper")}
TIMING_PARTS = (("backbone_ms", "backbone (VLM)", "#4c72b0"), ("planning_ms", "planning", "#c44e52"),
                ("action_ms", "action head", "#55a868"))


class TrainedRuns(Mapping):
    """label -> TrainedRun, each loaded from its run folder on first use (then kept). A label whose folder is
    absent (a redraw from committed records) raises RunFolderMissing naming it, which `Notebook.looking_inside`
    turns into a one-line note."""

    def __init__(self, folders: dict[str, tuple[str, Path]]):
        self.folders, self.loaded = folders, {}

    def __getitem__(self, label: str) -> TrainedRun:
        if label not in self.loaded:
            name, folder = self.folders[label]
            if not folder.is_dir():
                raise RunFolderMissing(f"the trained run of {name} is not in {folder.parent} (its record is: the "
                                       "tables and verdicts need only that); run the notebook without --redraw to "
                                       "train it and look inside")
            self.loaded[label] = load_run(folder)
        return self.loaded[label]

    def __iter__(self):
        return iter(self.folders)

    def __len__(self) -> int:
        return len(self.folders)


def trained_runs(records, runs_dir, suite: str, seed: int | None = None, paradigms=None) -> TrainedRuns:
    """{"A": run, "I-E L+V+IF": run, ...}: the records' trained runs on `suite` for one seed (default: the
    first record's), by paradigm and plans; only those of `paradigms` when given. Loaded when first used."""
    chosen = [r for r in records if r.spec.suite == suite and (paradigms is None or r.spec.paradigm in paradigms)]
    if not chosen:
        raise ConfigError(f"no record on suite {suite!r}; the records cover {sorted({r.spec.suite for r in records})}")
    seed = chosen[0].spec.seed if seed is None else seed
    return TrainedRuns({" ".join([r.spec.paradigm] + ([plans_label(r.spec.plans)] if r.spec.plans else [])):
                        (r.spec.label(), run_folder(runs_dir, r)) for r in chosen if r.spec.seed == seed})


def _sample(dataset: DemoDataset, indices) -> dict:
    """The samples as a batch without the random shift, so labels and frames are the files' own."""
    return dataset.get_batch(indices, shifts=torch.zeros(len(indices), len(dataset.cfg.views), 2, dtype=torch.int64))


def _middle_step(dataset: DemoDataset, demo: int = 0) -> int:
    return int((dataset.demo_start[demo] + dataset.demo_end[demo]) // 2)


def _picture(image: torch.Tensor) -> np.ndarray:
    """[3, H, W] in [0, 1] -> [H, W, 3] for imshow."""
    return image.permute(1, 2, 0).clamp(0, 1).numpy()


def _blank(ax, title: str) -> None:
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=8)


def show_batch(dataset: DemoDataset, indices=None) -> plt.Figure:
    """One training batch as the model receives it, one row per sample: the newest frame of each view, the
    instruction, and the action chunk (normalised, one line per dimension) with the steps past the demo's end
    shaded (the last action repeated; masked out of the loss only where the dataset masks padding).
    Default samples: the first step of the first demo, the middle of the last demo, and three steps before
    the end of the first demo (so its chunk runs past the episode and is padded)."""
    if indices is None:
        indices = [int(dataset.demo_start[0]), _middle_step(dataset, dataset.num_demos - 1),
                   max(int(dataset.demo_start[0]), int(dataset.demo_end[0]) - 3)]
    batch = _sample(dataset, indices)
    views, chunk = dataset.cfg.views, dataset.cfg.chunk
    names = ACTION_DIMS[dataset.cfg.action_key] if dataset.action_dim == 5 else [
        f"a{i}" for i in range(dataset.action_dim)]
    fig, axes = plt.subplots(len(indices), len(views) + 1, figsize=(2.4 * len(views) + 5.2, 2.6 * len(indices)),
                             gridspec_kw={"width_ratios": [1] * len(views) + [2.2]}, squeeze=False)
    for row, index in enumerate(indices):
        instruction = dataset.instructions[dataset.demo_task[dataset.step_demo[index]]]
        for col, view in enumerate(views):
            axes[row, col].imshow(_picture(batch["images"][row, -1, col]))
            _blank(axes[row, col], f"sample {index}: {view}")
        axes[row, 0].set_ylabel(textwrap.fill(instruction, 28), fontsize=7)
        ax = axes[row, -1]
        past_end = index + np.arange(chunk) >= dataset.demo_end[dataset.step_demo[index]]
        for dim, name in enumerate(names):
            ax.plot(range(chunk), batch["actions"][row, :, dim].numpy(), marker=".", label=name)
        for step in np.flatnonzero(past_end):
            ax.axvspan(step - 0.5, step + 0.5, color="0.85", zorder=0)
        ax.set_ylim(-1.1, 1.1)
        ax.set_xticks(range(chunk))
        ax.set_title(f"action chunk ({dataset.cfg.action_key}, normalised); action_is_pad = "
                     f"{''.join('1' if p else '0' for p in batch['action_is_pad'][row].numpy())}", fontsize=8)
    fate = "masked out of the loss" if dataset.cfg.mask_padding else "learned"
    axes[-1, -1].set_xlabel(f"step in the chunk (grey: past the demo's end, the last action repeated, {fate})",
                            fontsize=8)
    axes[0, -1].legend(fontsize=7, ncol=len(names), loc="upper center", bbox_to_anchor=(0.5, 1.45))
    fig.suptitle(f"One training batch: {len(indices)} samples of {len(dataset)} "
                 f"({dataset.image_size}px frames, history {dataset.cfg.n_hist}, chunk {chunk})", fontsize=10)
    fig.tight_layout()
    return fig


def _language_text(tokenizer: Tokenizer, ids: torch.Tensor, mask: torch.Tensor, width: int = 60) -> str:
    return textwrap.fill(tokenizer.decode(ids[mask].tolist()) or "(empty)", width, max_lines=18,
                         placeholder=" ...")


@torch.no_grad()
def show_plans(run: TrainedRun, dataset: DemoDataset, index: int | None = None) -> plt.Figure:
    """The run's greedy plans for one sample beside the labels it was trained on: the visual plan decoded
    from its `<loc_i>` tokens and drawn on the agentview frame, the language plan as text. Default sample:
    the middle of the first demo."""
    plans = plans_of_kind(run.model_cfg.plans, "drawn") + plans_of_kind(run.model_cfg.plans, "text")
    if not plans:
        raise ConfigError(f"{run.folder}: the run plans {list(run.model_cfg.plans) or 'nothing'}; show_plans needs "
                          "a language (L) or visual (V) planning head")
    index = _middle_step(dataset) if index is None else index
    batch = _sample(dataset, [index])
    generated = run.planner.generate_plans(run.planner.encode(batch))
    frame = _picture(batch["images"][0, -1, dataset.cfg.views.index("agentview")])
    P = run.model_cfg.loc_grid
    heights = [4.4 if REPRESENTATIONS[plan].spatial else 2.8 for plan in plans]
    fig, axes = plt.subplots(len(plans), 2, figsize=(10, sum(heights) + 0.4), squeeze=False,
                             gridspec_kw={"height_ratios": heights})
    for row, plan in enumerate(plans):
        name = REPRESENTATIONS[plan].name
        sides = {"label (ground truth)": (batch[f"{name}_ids"][0], batch[f"{name}_mask"][0]),
                 "generated by the model": (generated[plan][0][0], generated[plan][1][0])}
        for col, (who, (ids, mask)) in enumerate(sides.items()):
            ax = axes[row, col]
            if REPRESENTATIONS[plan].spatial:
                decoded = decode_visual_plan(run.tokenizer, ids[mask].tolist(), P)
                ax.imshow(overlay_visual_plan((frame * 255).round().astype(np.uint8), decoded, P) / 255.0,
                          interpolation="nearest")
                _blank(ax, f"visual plan, {who}: {len(decoded['bboxes'])} boxes, {len(decoded['flow'])} flow "
                           f"points,\n{len(decoded['affordance'])} affordance bins (red / green / blue)")
            else:
                ax.text(0, 1, _language_text(run.tokenizer, ids, mask), va="top", fontsize=7, family="monospace",
                        transform=ax.transAxes)
                ax.axis("off")
                ax.set_title(f"{REPRESENTATIONS[plan].paper_name}, {who}", fontsize=8)
    fig.suptitle(f"Plans of {run.model_cfg.paradigm} {plans_label(run.model_cfg.plans)} on sample {index}: "
                 f"\"{dataset.instructions[dataset.demo_task[dataset.step_demo[index]]]}\"", fontsize=10)
    fig.tight_layout()
    return fig


@torch.no_grad()
def show_foresight(run: TrainedRun, dataset: DemoDataset, index: int | None = None) -> plt.Figure:
    """The foresight head's goal image for one sample: the current frame, the target goal frame, the target
    through the frozen image tokenizer (the best the head's bits can draw) and the head's own image, each
    with its mean squared error to the target. Default sample: the middle of the first demo."""
    if "IF" not in run.model_cfg.plans:
        raise ConfigError(f"{run.folder}: the run plans {list(run.model_cfg.plans) or 'nothing'}; show_foresight "
                          "needs the image foresight (IF) head")
    index = _middle_step(dataset) if index is None else index
    batch = _sample(dataset, [index])
    head = run.planner.heads["IF"]
    predicted = head.generate(run.planner.encode(batch))[1][0]
    target = batch["goal_image"][0]
    ceiling = head.tokenizer.decode(head.tokenizer.encode(batch["goal_image"]))[0]
    panels = [("current frame (agentview)", batch["images"][0, -1, dataset.cfg.views.index("agentview")]),
              ("target: the annotated goal frame", target),
              ("target through the image tokenizer", ceiling), ("foresight generated by the model", predicted)]
    fig, axes = plt.subplots(1, len(panels), figsize=(3 * len(panels), 3.4))
    for ax, (title, image) in zip(axes, panels):
        ax.imshow(_picture(image), interpolation="nearest")
        error = "" if image is panels[0][1] else f"\nMSE to the target {float((image - target).pow(2).mean()):.4f}"
        _blank(ax, title + error)
    fig.suptitle(f"Image foresight of {run.model_cfg.paradigm} {plans_label(run.model_cfg.plans)}, sample {index}",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    return fig


def _first_inputs(run: TrainedRun) -> dict:
    """The model inputs of the first step of the run's first demo, as the evaluator would build them."""
    with DemoFile(run.data_files[0]) as demos:
        name = demos.demo_names[0]
        obs, instruction = demos.demo(name)["obs"], demos.instruction(name)
    keys = [f"{view}_rgb" for view in run.data_cfg.views] + ["ee_states", "gripper_states"]
    history = {key: np.stack([obs[key][0]] * run.model_cfg.n_hist)[None] for key in keys}
    return observation_batch(history, [instruction], run.tokenizer, run.stats, run.data_cfg.views)


@torch.no_grad()
def show_chunk_timing(runs: dict[str, TrainedRun], calls: int = TIMED_CALLS) -> plt.Figure:
    """Where one action chunk's time goes, per run, at batch 1 on the first frame of its data: the model's own
    breakdown (vla.py's last_timing: backbone, planning, action head), median of `calls` calls after a
    warm-up. A model without a breakdown (DP) is one bar of its total."""
    if not runs or calls < 1:
        raise ConfigError(f"show_chunk_timing needs at least one run and calls >= 1, got {len(runs)} runs, "
                          f"calls={calls}")
    parts = {label: time_chunk(run.model, _first_inputs(run), calls) for label, run in runs.items()}
    fig, ax = plt.subplots(figsize=(8, 0.6 * len(runs) + 1.8))
    for row, (label, ms) in enumerate(parts.items()):
        left = 0.0
        for key, name, color in TIMING_PARTS if "backbone_ms" in ms else [("total_ms", "whole model", "0.6")]:
            ax.barh(row, ms[key], left=left, color=color, label=name)
            left += ms[key]
        ax.text(left, row, f" {left:.1f} ms", va="center", fontsize=8)
    handles, names = ax.get_legend_handles_labels()
    unique = dict(zip(names, handles))
    ax.legend(unique.values(), unique.keys(), fontsize=8, ncol=len(unique), loc="lower center",
              bbox_to_anchor=(0.5, 1.0), frameon=False)
    ax.set_xlim(0, 1.15 * ax.get_xlim()[1])   # room for the totals
    ax.set_yticks(range(len(parts)), list(parts), fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel(f"ms per action chunk, batch 1 (median of {calls} calls after a warm-up)", fontsize=8)
    fig.suptitle("Where one action chunk's time goes", fontsize=10)
    fig.tight_layout()
    return fig
