"""Figures of the benchmark and of plans, drawn from the simulator and the annotator: contact sheets of the
tasks, an annotated frame, an expert rollout strip, the perturbation factors, a point cloud; and
`save_figure`, the one atomic PNG writer every figure goes through. `python -m vlaos_core figures` (its command
line is report/benchmark_figures.py) writes the benchmark's set.
Figure sizes are fixed by the layout (no tight bounding box): a contact sheet is
`contact_sheet_size(n_tasks) * DPI` pixels.
"""
import json
import re
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402
import torch  # noqa: E402

from vlaos_core.atomic import atomic_write  # noqa: E402
from vlaos_core.data.annotate import LANGUAGE_KEYS, AnnotationConfig, annotate_demo  # noqa: E402
from vlaos_core.data.collect import record_demo  # noqa: E402
from vlaos_core.data.visual_plan import draw_visual_plan, parse_visual_plan  # noqa: E402
from vlaos_core.model.point_encoder import group_points  # noqa: E402
from vlaos_core.sim import EnvConfig, Task, get_suite, get_task, make_env, make_expert  # noqa: E402

DPI = 100
CELL_IN = 2.4          # width of one contact-sheet cell, inches
CAPTION_LINES = 5      # wrapped instruction lines reserved under each frame
WRAP_CHARS = 34        # characters per caption line at the caption font size


def save_figure(fig, out_png) -> Path:
    """Save atomically: write a temp file next to the target, then os.replace it in."""
    try:
        return atomic_write(out_png, lambda f: fig.savefig(f, format="png", dpi=DPI))
    finally:
        plt.close(fig)


def contact_sheet_layout(n_tasks: int) -> tuple[int, int]:
    """(rows, cols) of a sheet: 5 columns for a 10-task suite, up to 8 for the large pretrain suite."""
    if n_tasks < 1:
        raise ValueError("a contact sheet needs at least one task")
    cols = min(n_tasks, 5 if n_tasks <= 10 else 8)
    return -(-n_tasks // cols), cols


def contact_sheet_size(n_tasks: int) -> tuple[float, float]:
    """Figure size in inches (width, height) for n tasks."""
    rows, cols = contact_sheet_layout(n_tasks)
    return cols * CELL_IN, 0.5 + rows * (CELL_IN + 0.16 * CAPTION_LINES)


def contact_sheet(suite_or_tasks, out_png, image_size: int = 128, seed: int = 0) -> Path:
    """Every task's first agentview frame (reset with `seed`) with its instruction wrapped under it."""
    if isinstance(suite_or_tasks, str):
        title = f"suite '{suite_or_tasks}'"
        tasks = get_suite(suite_or_tasks)
    else:
        tasks = [get_task(t) if isinstance(t, str) else t for t in suite_or_tasks]
        title = f"{len(tasks)} tasks"
    rows, cols = contact_sheet_layout(len(tasks))
    width, height = contact_sheet_size(len(tasks))
    fig = plt.figure(figsize=(width, height))
    fig.suptitle(f"{title}: first frame of each task (agentview, seed {seed}, {image_size}px)",
                 fontsize=11, y=1 - 0.18 / height)
    cell_h = (height - 0.5) / rows
    config = EnvConfig(image_size=image_size, cameras=("agentview",))
    for k, task in enumerate(tasks):
        row, col = divmod(k, cols)
        # Axes in figure fractions: the frame is a square of CELL_IN-0.2 inches, the caption sits below it.
        left = (col * CELL_IN + 0.1) / width
        bottom = (height - 0.5 - row * cell_h - (CELL_IN - 0.1)) / height
        ax = fig.add_axes((left, bottom, (CELL_IN - 0.2) / width, (CELL_IN - 0.2) / height))
        ax.imshow(first_frame(task, config, seed))
        ax.set_xticks([])
        ax.set_yticks([])
        caption = textwrap.fill(f"{k + 1}. {task.instruction}", WRAP_CHARS, max_lines=CAPTION_LINES,
                                placeholder=" ...")
        ax.text(0.5, -0.03, caption, transform=ax.transAxes, ha="center", va="top", fontsize=8, wrap=False)
    return save_figure(fig, out_png)


def first_frame(task: Task, config: EnvConfig, seed: int) -> np.ndarray:
    env = make_env(task, config)
    frame = env.reset(seed=seed).observation["agentview_rgb"]
    env.close()
    return frame


def expert_episode(task: Task, seed: int, config: EnvConfig) -> tuple:
    """Run the scripted expert without rendering; returns (env, states [T+1,S], subtasks done per state)."""
    env = make_env(task, config)
    env.render_observations = False
    expert = make_expert(env)
    ts = env.reset(seed=seed)
    expert.reset()
    states, done = [env.get_state()], [env.subtasks_completed()]
    while not ts.last():
        ts = env.step(expert.act(ts))
        states.append(env.get_state())
        done.append(env.subtasks_completed())
    return env, np.stack(states), done


def rollout_strip(task, seed: int, out_png, n_frames: int = 8, image_size: int = 128) -> Path:
    """n evenly spaced frames of one expert rollout: agentview on top, the wrist camera below."""
    task = get_task(task) if isinstance(task, str) else task
    if n_frames < 2:
        raise ValueError(f"n_frames must be >= 2 (first and last frame), got {n_frames}")
    env, states, done = expert_episode(task, seed, EnvConfig(image_size=image_size))
    picks = np.linspace(0, len(states) - 1, n_frames).round().astype(int)
    fig, axes = plt.subplots(2, n_frames, figsize=(1.6 * n_frames, 4.0))
    fig.subplots_adjust(left=0.04, right=0.995, top=0.8, bottom=0.02, wspace=0.04, hspace=0.12)
    fig.suptitle(textwrap.fill(f"Expert rollout, {task.name} (seed {seed}, {len(states) - 1} steps at 10 Hz): "
                               f"\"{task.instruction}\"", 150), fontsize=10)
    for col, t in enumerate(picks):
        env.set_state(states[t])
        obs = env.observe()
        for row, key in enumerate(("agentview_rgb", "eye_in_hand_rgb")):
            axes[row, col].imshow(obs[key])
            axes[row, col].set_xticks([])
            axes[row, col].set_yticks([])
        stage = "task done" if done[t] == len(task.plan) else f"subtask {done[t] + 1}/{len(task.plan)}"
        axes[0, col].set_title(f"t={t}\n{stage}", fontsize=8)
    axes[0, 0].set_ylabel("agentview", fontsize=8)
    axes[1, 0].set_ylabel("wrist", fontsize=8)
    env.close()
    return save_figure(fig, out_png)


def annotation_overlay(task, seed: int, step: int | None, out_png, image_size: int = 128,
                       annotation_config: AnnotationConfig | None = None) -> Path:
    """One frame of an expert demo with its three planning annotations (from `vlaos_core.data.annotate`):
    the visual reasoning drawn over the frame, the same plan as its loc tokens decode, the foresight
    goal frame, and the language reasoning beside them. step=None picks the step whose 16-point
    end-effector flow travels farthest (the most telling frame of the episode)."""
    task = get_task(task) if isinstance(task, str) else task
    # The kit's default grid (P=16), or the largest smaller one that divides the image size.
    cfg = annotation_config or AnnotationConfig(P=max(p for p in range(1, 17) if image_size % p == 0))
    env = make_env(task, EnvConfig(image_size=image_size))
    demo = record_demo(env, make_expert(env), seed)
    if demo is None:
        raise RuntimeError(f"the scripted expert failed {task.name} at seed {seed}; pick another seed")
    T = len(demo["states"])
    if step is not None and not 0 <= step < T:
        raise ValueError(f"step must be in [0, {T}) for {task.name} at seed {seed} (the demo has {T} steps), "
                         f"got {step}")
    labels = annotate_demo(env, demo, seed, cfg)
    if step is None:
        step = int(np.linalg.norm(np.diff(labels["flow_px"], axis=1), axis=2).sum(axis=1).argmax())
    env.set_state(demo["states"][step])
    frame = env.observe()["agentview_rgb"]
    env.set_state(demo["states"][labels["foresight_index"][step]])
    goal = env.observe()["agentview_rgb"]
    env.close()
    names = json.loads(labels["attrs"]["object_names"])

    fig = plt.figure(figsize=(15, 4.9))
    fig.suptitle(f"Planning annotations of {task.name}, seed {seed}, step {step} of {T} "
                 f"({image_size}px frames, {cfg.P}x{cfg.P} loc grid)", fontsize=12, y=0.98)
    extent = (0, image_size, image_size, 0)   # continuous pixel coordinates: pixel (c, r) spans [c, c+1)
    panels = [fig.add_axes((0.01 + 0.23 * k, 0.17, 0.22, 0.66)) for k in range(3)]
    panels[0].imshow(frame, extent=extent)
    draw_visual_labels(panels[0], labels["bboxes_px"][step], names, labels["flow_px"][step],
                       labels["affordance_mask"][step], image_size)
    panels[0].set_title("visual reasoning on the frame: object boxes,\n"
                        "ee flow (16 steps, magenta = now), affordance (blue)", fontsize=8.5)
    panels[1].imshow(draw_visual_plan(parse_visual_plan(labels["visual"][step], cfg.P), image_size, cfg.P),
                     extent=extent)
    grid = np.arange(0, image_size + 1, image_size // cfg.P)
    panels[1].vlines(grid, 0, image_size, color="0.25", lw=0.4)
    panels[1].hlines(grid, 0, image_size, color="0.25", lw=0.4)
    panels[1].set_title("the same plan decoded from its <loc_i> tokens\n"
                        "(red boxes, green flow, blue affordance)", fontsize=9)
    panels[2].imshow(goal, extent=extent)
    panels[2].set_title(f"image foresight: the goal frame,\nstep {labels['foresight_index'][step]} "
                        f"(K={cfg.K} steps ahead)", fontsize=9)
    for ax in panels:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.text(0.01, 0.02, wrap_tokens(labels["visual"][step], 125, max_lines=4), fontsize=6.8,
             family="monospace", va="bottom", color="0.3")
    fig.text(0.705, 0.86, language_block(labels["language"][step]), fontsize=7.6, va="top", family="monospace")
    return save_figure(fig, out_png)


def wrap_tokens(text: str, width: int, max_lines: int) -> str:
    """Wrap a loc-token string between tokens and words (textwrap would cut `<loc_12>` in half)."""
    lines = [""]
    for piece in re.findall(r"<loc_\d+>|[^<\s]+\s*|\s+", text):
        if len(lines[-1]) + len(piece) > width:
            lines.append("")
        lines[-1] += piece
    lines = [line.strip() for line in lines]
    return "\n".join(lines[:max_lines]) + (" ..." if len(lines) > max_lines else "")


def draw_visual_labels(ax, bboxes, names, flow, affordance, image_size: int) -> None:
    """Draw pixel boxes (inclusive [x1, y1, x2, y2], -1 = hidden) with names, the flow and affordance bins."""
    P = affordance.shape[0]
    shade = np.zeros((P, P, 4))
    shade[affordance > 0] = (0.1, 0.4, 1.0, 0.45)
    ax.imshow(shade, extent=(0, image_size, image_size, 0), interpolation="nearest")
    colors = plt.get_cmap("tab10")
    for j, (name, box) in enumerate(zip(names, bboxes)):
        if box[0] < 0:
            continue
        x1, y1, x2, y2 = box
        ax.add_patch(plt.Rectangle((x1, y1), x2 + 1 - x1, y2 + 1 - y1, fill=False, lw=1.4, color=colors(j % 10)))
        ax.text(x1, y1 - 0.5, name, fontsize=7, color="white", va="bottom",
                bbox=dict(facecolor=colors(j % 10), edgecolor="none", pad=1, alpha=0.85))
    ax.plot(flow[:, 0], flow[:, 1], "-", color="white", lw=1.6)
    ax.scatter(flow[:, 0], flow[:, 1], c=np.arange(len(flow)), cmap="cool_r", s=14, zorder=3, edgecolors="k",
               linewidths=0.4)
    ax.set_xlim(0, image_size)
    ax.set_ylim(image_size, 0)


def language_block(text: str, width: int = 62) -> str:
    """The one-line language reasoning string as one wrapped paragraph per key."""
    starts = sorted((text.find(key + ":"), key) for key in LANGUAGE_KEYS if key + ":" in text)
    ends = [pos for pos, _ in starts[1:]] + [len(text)]
    paragraphs = [textwrap.fill(text[pos:end].strip(), width, subsequent_indent="  ")
                  for (pos, _), end in zip(starts, ends)]
    return "\n".join(paragraphs)


def panels(n: int, max_cols: int, cell: tuple[float, float], pad: tuple[float, float] = (0.0, 0.0)):
    """A figure of `n` panels in rows of at most `max_cols`, each `cell` inches (plus `pad` for the whole
    figure), the unused cells of the last row left blank -> (figure, the n axes)."""
    cols = min(max_cols, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(cell[0] * cols + pad[0], cell[1] * rows + pad[1]), squeeze=False)
    for ax in axes.flat[n:]:
        ax.axis("off")
    return fig, list(axes.flat[:n])


def perturbation_figure(task, sets: dict, seed: int = 0, image_size: int = 128) -> plt.Figure:
    """`task`'s first agentview frame (episode `seed`) under each perturbation set {label: {factor: strength}}."""
    fig, axes = panels(len(sets), 8, (1.9, 2.1), (0.0, 0.3))
    for ax, (label, factors) in zip(axes, sets.items()):
        ax.imshow(first_frame(task, EnvConfig(image_size=image_size, perturbations=factors), seed))
        ax.set_title(label.replace("_", " "), fontsize=8)
        ax.axis("off")
    fig.suptitle(f"{task.name}, episode seed {seed}: the same scene under each perturbation", fontsize=9)
    fig.tight_layout()
    return fig


def point_cloud_figure(task, n_points: int = 256, seed: int = 0, image_size: int = 64) -> plt.Figure:
    """What a 3D model sees: the agentview frame, the cloud of both cameras (farthest-point sampled) in its own
    colours, and the same points by the point encoder's group (each joins the nearest of the first G)."""
    env = make_env(task, EnvConfig(image_size=image_size, point_cloud=n_points))
    try:
        obs = env.reset(seed=seed).observation
    finally:
        env.close()
    cloud = obs["point_cloud"]
    centres, group = (t[0].numpy() for t in group_points(torch.from_numpy(cloud[None, :, :3])))
    fig = plt.figure(figsize=(12, 4))
    ax = fig.add_subplot(1, 3, 1)
    ax.imshow(obs["agentview_rgb"])
    ax.set_title(f"agentview, {image_size} px", fontsize=9)
    ax.axis("off")
    for k, (colours, title) in enumerate([
            (cloud[:, 3:], f"{n_points} points of both cameras (xyz + rgb)"),
            (plt.cm.tab20(group % 20), f"the point encoder's {len(centres)} groups (x: centres)")]):
        ax = fig.add_subplot(1, 3, k + 2, projection="3d")
        ax.scatter(*cloud[:, :3].T, c=colours, s=6, depthshade=False)
        if k:
            ax.scatter(*centres.T, c="black", marker="x", s=30)
        ax.view_init(elev=35, azim=-80)
        ax.set_box_aspect(np.ptp(cloud[:, :3], axis=0))   # metres at one scale on every axis
        ax.set_xlabel("x (m)", fontsize=7)
        ax.set_ylabel("y (m)", fontsize=7)
        ax.set_zlabel("z (m)", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.set_title(title, fontsize=9)
    fig.suptitle(f"{task if isinstance(task, str) else task.name}, seed {seed}: the 3D input", fontsize=10)
    return fig
