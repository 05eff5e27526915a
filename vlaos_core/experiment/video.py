"""`eval --video`: one GIF per task of its first episode, every control step's agentview frame with the plan
the model acts on drawn on it (I-E, H: the visual plan's boxes in red, the end-effector flow in green, the
affordance in blue; the foresight image in the corner) and the instruction and the language plan's first
words written below.
"""
import textwrap
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw, ImageFont

from vlaos_core.atomic import atomic_write
from vlaos_core.data.visual_plan import overlay_visual_plan
from vlaos_core.experiment.run_folder import TrainedRun
from vlaos_core.experiment.runner import EVAL_SEED
from vlaos_core.sim import EnvConfig, Task, make_env
from vlaos_core.spec import REPRESENTATIONS

VIDEO_SIZE = 256            # GIF frames are upscaled by a whole factor to about this many pixels
FRAME_MS = 100              # one control step (10 Hz) per GIF frame: real time
CAPTION_LINES = 4           # the instruction, the language plan, the step or the outcome
PLAN_WORDS = 16             # words of the language plan written below the frame
FONT = ImageFont.load_default(size=11)
LINE_HEIGHT = 14


def record_first_episode(run: TrainedRun, task: Task, config: EnvConfig, max_steps: int | None) -> tuple[list, bool]:
    """Episode 0 of `task` (seed EVAL_SEED) on one environment, every step rendered -> (GIF frames, success)."""
    policy = run.policy()
    loc_grid = getattr(run.model_cfg, "loc_grid", None)   # the DP baseline plans nothing, so has no loc grid
    env = make_env(task, config)   # renders its cameras at every step
    try:
        ts = env.reset(seed=EVAL_SEED)
        policy.reset(1)
        torch.manual_seed(EVAL_SEED)   # a flow action head samples noise: the same GIF every time
        frames, limit = [], max_steps or task.max_steps
        for step in range(1, limit + 1):
            action = policy.select_action(ts.observation, task.instruction)
            frames.append(draw_frame(ts.observation["agentview_rgb"], task.instruction, policy.last_plans(),
                                     loc_grid, f"step {step} / {limit}"))
            ts = env.step(action)
            if ts.last():
                break
        success = bool(env.success())
        outcome = f"{'success' if success else 'failure'} after {step} steps"
        frames.append(draw_frame(ts.observation["agentview_rgb"], task.instruction, policy.last_plans(), loc_grid,
                                 outcome))
        return frames, success
    finally:
        env.close()


def draw_frame(rgb: np.ndarray, instruction: str, plans: dict, loc_grid: int, status: str) -> Image.Image:
    """One GIF frame: the upscaled agentview with the plans drawn on it, and a caption below."""
    size = rgb.shape[0]
    scale = max(1, round(VIDEO_SIZE / size))
    side = size * scale
    frame = Image.new("RGB", (side, side + CAPTION_LINES * LINE_HEIGHT + 4), "black")
    kinds = {REPRESENTATIONS[p].kind: value for p, value in plans.items()}   # one of each kind shown: V, IF, L
    shown = overlay_visual_plan(rgb, kinds["drawn"], loc_grid) if "drawn" in kinds else rgb
    frame.paste(Image.fromarray(shown).resize((side, side), Image.NEAREST))
    draw = ImageDraw.Draw(frame)
    if "image" in kinds:   # the predicted goal image, a quarter of the frame, top right
        inset = side // 4
        frame.paste(Image.fromarray(kinds["image"]).resize((inset, inset), Image.NEAREST), (side - inset - 2, 2))
        draw.rectangle([side - inset - 3, 1, side - 2, inset + 2], outline="white")
    words = kinds["text"].split()[:PLAN_WORDS] if "text" in kinds else []
    width = max(10, side // 6)   # characters per caption line at this font
    lines = textwrap.wrap(instruction, width)[:2]
    if words:
        lines += textwrap.wrap("plan: " + " ".join(words), width)[:CAPTION_LINES - 1 - len(lines)]
    lines.append(status)
    for i, line in enumerate(lines):
        draw.text((3, side + 2 + i * LINE_HEIGHT), line, fill="white", font=FONT)
    return frame


def write_gif(path: Path, frames: list) -> Path:
    return atomic_write(path, lambda f: frames[0].save(f, format="GIF", save_all=True, append_images=frames[1:],
                                                       duration=FRAME_MS, loop=0))
