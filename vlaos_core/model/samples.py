"""Sample inputs shaped like the kit's data, for building and timing models without a demo file.

The texts are one step of a two-subtask task in the annotator's formats (data/annotate.py), so a plan head's
sequence lengths are those of real plans. Used by `bench model`, the model-family summary (family.py) and tests.
"""
import torch

from vlaos_core.data.visual_plan import draw_visual_plan, parse_visual_plan
from vlaos_core.model.tokenizer import Tokenizer
from vlaos_core.model.vla import VLAConfig
from vlaos_core.spec import REPRESENTATIONS

# One step of a two-subtask task, in the annotator's formats (vlaos_core.data.annotate).
SAMPLE_INSTRUCTION = "put the red cube in the bowl then close the drawer"
SAMPLE_LANGUAGE = (
    "TASK: Put the red cube in the bowl then close the drawer. PLAN: 1. Pick up the red cube and place it in "
    "the bowl. 2. Close the drawer. 3. Stop. VISIBLE OBJECTS: red cube [12, 30, 18, 36], bowl [40, 28, 52, 40], "
    "cabinet [2, 4, 30, 26] SUBTASK REASONING: The red cube has to be in the bowl before the drawer is closed. "
    "SUBTASK: Pick up the red cube and place it in the bowl. MOVE REASONING: Moving left to reach the red cube. "
    "MOVE: move left. GRIPPER POSITION: [" + ", ".join(str(30 - i // 2) for i in range(32)) + "]")
SAMPLE_VISUAL = (
    "VISUAL OBJECT BBOXES: red cube <loc_115><loc_148>, bowl <loc_122><loc_173>, cabinet <loc_16><loc_103> "
    "VISUAL EE FLOW: " + "".join(f"<loc_{120 - i}>" for i in range(16)) +
    " VISUAL AFFORDANCE: <loc_131><loc_132><loc_147><loc_148>")


def sample_tokenizer(loc_grid: int = 16) -> Tokenizer:
    prompt = f"What action should the robot take to {SAMPLE_INSTRUCTION}?"
    return Tokenizer.fit([prompt, SAMPLE_LANGUAGE, SAMPLE_VISUAL], loc_grid=loc_grid)


def synthetic_batch(cfg: VLAConfig, tokenizer: Tokenizer, batch_size: int, seed: int = 0,
                    instruction: str = SAMPLE_INSTRUCTION, language: str = SAMPLE_LANGUAGE,
                    visual: str = SAMPLE_VISUAL) -> dict:
    """A training batch of the dataset's layout: random images/proprio/actions, the given texts, and every
    planning target cfg needs."""
    g = torch.Generator().manual_seed(seed)
    b, s = batch_size, cfg.image_size
    text_ids, text_mask = tokenizer.encode_batch([f"What action should the robot take to {instruction}?"] * b)
    actions = torch.rand(b, cfg.chunk, cfg.action_dim, generator=g) * 2 - 1
    action_is_pad = torch.zeros(b, cfg.chunk, dtype=torch.bool)
    action_is_pad[: b // 2, cfg.chunk - cfg.chunk // 4:] = True   # half the rows end inside the chunk
    batch = {"images": torch.rand(b, cfg.n_hist, cfg.n_views, 3, s, s, generator=g),
             "proprio": torch.randn(b, cfg.n_hist, cfg.proprio_dim, generator=g).clamp(-1, 1),
             "text_ids": text_ids, "text_mask": text_mask, "actions": actions, "action_is_pad": action_is_pad}
    annotations = {"language": language, "visual": visual}   # a token plan's text, by its annotation
    for plan in cfg.plans:
        representation = REPRESENTATIONS[plan]
        if representation.image:
            batch["goal_image"] = torch.rand(b, 3, s, s, generator=g)
            continue
        text, name = annotations[representation.annotation], representation.name
        batch[f"{name}_ids"], batch[f"{name}_mask"] = tokenizer.encode_batch([text] * b,
                                                                             getattr(cfg, representation.max_len))
        if representation.spatial:   # H's low level reads it drawn
            canvas = torch.from_numpy(draw_visual_plan(parse_visual_plan(text, cfg.loc_grid), s, cfg.loc_grid))
            batch["visual_plan_image"] = canvas.permute(2, 0, 1).float().div(255).expand(b, -1, -1, -1)
    if getattr(cfg, "point_cloud", 0):   # a 3D model (DP is RGB only): xyz spread over the tabletop workspace (metres),
                                         # rgb in [0, 1]
        xyz = (torch.rand(b, cfg.n_hist, cfg.point_cloud, 3, generator=g) - 0.5) * torch.tensor([0.6, 0.6, 0.2])
        batch["points"] = torch.cat([xyz, torch.rand(b, cfg.n_hist, cfg.point_cloud, 3, generator=g)], dim=-1)
    return batch


def inference_inputs(batch: dict) -> dict:
    """What inference sees: the batch without its training targets."""
    return {k: batch[k] for k in ("images", "proprio", "text_ids", "text_mask", "points") if k in batch}
