"""The visual-plan format, shared by the annotator, the dataset and the model: `<loc_i>` location tokens.

A visual plan is one string with three sections (VISUAL_KEYS): object boxes as two tokens (top-left,
bottom-right), the end-effector flow as a token sequence, and the target's affordance bins:

    VISUAL OBJECT BBOXES: red cube <loc_115><loc_148>, bowl <loc_122><loc_173> VISUAL EE FLOW: <loc_120>...
    VISUAL AFFORDANCE: <loc_131><loc_132>

Pixel convention: u = column, v = row, origin top-left; loc token i = row * P + col with bins of
image_size / P pixels. `draw_visual_plan` paints a plan onto a canvas (H's low level reads it as an image).
"""
import re

import numpy as np

VISUAL_KEYS = ("VISUAL OBJECT BBOXES", "VISUAL EE FLOW", "VISUAL AFFORDANCE")

# ----------------------------------------------------------------------------- location tokens


def loc_tokens(uv: np.ndarray, image_size: int, P: int) -> np.ndarray:
    """Bin index (row * P + col) of each pixel coordinate uv [..., 2]; points off the image clip to the border."""
    cell = image_size / P
    col = np.clip(np.floor(uv[..., 0] / cell), 0, P - 1).astype(np.int64)
    row = np.clip(np.floor(uv[..., 1] / cell), 0, P - 1).astype(np.int64)
    return row * P + col


def loc_token(u: float, v: float, image_size: int, P: int) -> int:
    return int(loc_tokens(np.array([u, v], dtype=np.float64), image_size, P))


def loc_center(i: int, image_size: int, P: int) -> tuple[float, float]:
    """Pixel coordinates (u, v) of the centre of bin i."""
    if not 0 <= i < P * P:
        raise ValueError(f"loc token {i} is outside the {P}x{P} grid (expected 0..{P * P - 1})")
    row, col = divmod(int(i), P)
    cell = image_size / P
    return (col + 0.5) * cell, (row + 0.5) * cell


# ----------------------------------------------------------------------------- visual plan text

def format_visual_plan(plan: dict) -> str:
    """dict(bboxes={name: (tl, br)}, flow=[i...], affordance=[i...]) -> the VISUAL ... string."""
    boxes = ", ".join(f"{name} <loc_{tl}><loc_{br}>" for name, (tl, br) in plan["bboxes"].items())
    flow = "".join(f"<loc_{i}>" for i in plan["flow"])
    affordance = "".join(f"<loc_{i}>" for i in plan["affordance"])
    return f"VISUAL OBJECT BBOXES: {boxes} VISUAL EE FLOW: {flow} VISUAL AFFORDANCE: {affordance}"


_LOC = re.compile(r"<loc_(\d+)>")
_BOX = re.compile(r"([^<>,]*?)\s*<loc_(\d+)>\s*<loc_(\d+)>")


def _split_sections(text: str) -> dict[str, str]:
    found = sorted((text.find(key + ":"), key) for key in VISUAL_KEYS if key + ":" in text)
    ends = [pos for pos, _ in found[1:]] + [len(text)]
    return {key: text[pos + len(key) + 1:end] for (pos, key), end in zip(found, ends)}


def parse_visual_plan(text: str, P: int, strict: bool = True) -> dict:
    """The VISUAL ... string back to dict(bboxes={name: (tl, br)}, flow=[...], affordance=[...]).

    strict=True (labels) raises ValueError on any deviation from the format; strict=False (a model's generated
    plan) keeps whatever well-formed parts it finds and drops tokens outside the grid.
    """
    sections = _split_sections(text)
    if strict:
        order = [key for key in VISUAL_KEYS if key in sections]
        positions = [text.find(key + ":") for key in order]
        if order != list(VISUAL_KEYS) or positions != sorted(positions) or text[:positions[0]].strip():
            raise ValueError(f"a visual plan must read 'VISUAL OBJECT BBOXES: ... VISUAL EE FLOW: ... "
                             f"VISUAL AFFORDANCE: ...', got {text[:120]!r}")

    def in_grid(i: int, where: str) -> bool:
        if i < P * P:
            return True
        if strict:
            raise ValueError(f"<loc_{i}> in {where} is outside the {P}x{P} grid (expected 0..{P * P - 1})")
        return False

    bboxes = {}
    box_text = sections.get("VISUAL OBJECT BBOXES", "")
    for item in filter(None, (part.strip() for part in box_text.split(","))):
        match = _BOX.fullmatch(item)
        if match is None or not match.group(1):
            if strict:
                raise ValueError(f"bad box {item!r} in VISUAL OBJECT BBOXES; expected 'name <loc_a><loc_b>'")
            continue
        name, tl, br = match.group(1), int(match.group(2)), int(match.group(3))
        if in_grid(tl, "VISUAL OBJECT BBOXES") and in_grid(br, "VISUAL OBJECT BBOXES"):
            bboxes[name] = (tl, br)

    def tokens(key: str) -> list[int]:
        body = sections.get(key, "")
        if strict and _LOC.sub("", body).strip():
            raise ValueError(f"{key} must hold only <loc_i> tokens, got {body.strip()[:120]!r}")
        return [i for i in map(int, _LOC.findall(body)) if in_grid(i, key)]

    return {"bboxes": bboxes, "flow": tokens("VISUAL EE FLOW"), "affordance": tokens("VISUAL AFFORDANCE")}


def draw_visual_plan(plan: dict, image_size: int, P: int) -> np.ndarray:
    """The visual plan drawn on a black canvas, one channel per element so a network can tell them apart:
    red = box outlines, green = flow bins, blue = affordance bins. uint8 [H, W, 3]."""
    if image_size % P:
        raise ValueError(f"P={P} must divide the image size {image_size}")
    cell = image_size // P
    canvas = np.zeros((image_size, image_size, 3), dtype=np.uint8)
    for tl, br in plan["bboxes"].values():
        (r0, c0), (r1, c1) = divmod(tl, P), divmod(br, P)
        top, left, bottom, right = r0 * cell, c0 * cell, (r1 + 1) * cell - 1, (c1 + 1) * cell - 1
        canvas[top:bottom + 1, [left, right], 0] = 255
        canvas[[top, bottom], left:right + 1, 0] = 255
    for channel, key in ((1, "flow"), (2, "affordance")):
        for i in plan[key]:
            row, col = divmod(i, P)
            canvas[row * cell:(row + 1) * cell, col * cell:(col + 1) * cell, channel] = 255
    return canvas


def overlay_visual_plan(frame: np.ndarray, plan: dict, P: int) -> np.ndarray:
    """The plan's canvas (draw_visual_plan: red boxes, green flow, blue affordance) over a dimmed uint8 frame
    [H, W, 3] of the plan's image size: how the notebooks and `eval`'s videos show a plan."""
    canvas = draw_visual_plan(plan, frame.shape[0], P)
    return np.where(canvas.any(axis=-1, keepdims=True), canvas, (0.55 * frame).astype(np.uint8))
