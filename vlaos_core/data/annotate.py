"""Planning annotations (paper appendix B), computed from privileged simulator state.

Every step of a demonstration gets the three planning representations of VLA-OS:
- language reasoning: one string with the eight keys TASK, PLAN, VISIBLE OBJECTS, SUBTASK REASONING, SUBTASK,
  MOVE REASONING, MOVE, GRIPPER POSITION;
- visual reasoning: object boxes, end-effector flow and target affordance as `<loc_i>` tokens on a P x P grid;
- image foresight: the index of the agentview frame K steps ahead (clipped to the episode end).

Where the paper asks VLMs (Prismatic, Gemini) and SAM2, the kit reads the simulator: a demo is replayed through
its saved MuJoCo states (`env.set_state`), the renderer's segmentation masks give boxes and the target's mask,
and the camera matrix projects the gripper and the grasp point. Reasons come from templates picked by a
generator seeded with (config seed, demo seed): the wording varies, a file is identical for the same seed.
Collection (`vlaos_core.data.collect.collect`) and the `annotate` command both call `annotate_demo`: one code path.

Pixel convention: u = column, v = row, origin top-left; pixel (col, row) covers [col, col+1) x [row, row+1).
Loc token i = row * P + col with bins of image_size / P pixels. Boxes are inclusive pixel indices
[x1, y1, x2, y2]; `bboxes_px` holds -1 for an object not visible in that frame.
"""
import argparse
import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from vlaos_core import paths
from vlaos_core.config import Config, ConfigError, number, positive, setting
from vlaos_core.data.demos import DemoFile, store
from vlaos_core.data.visual_plan import format_visual_plan, loc_token, loc_tokens
from vlaos_core.sim import get_task, make_env
from vlaos_core.sim.tasks import ARM_NAMES, arm_phrase

LANGUAGE_KEYS = ("TASK", "PLAN", "VISIBLE OBJECTS", "SUBTASK REASONING", "SUBTASK", "MOVE REASONING", "MOVE",
                 "GRIPPER POSITION")


@dataclass(frozen=True)
class AnnotationConfig(Config):
    P: int = setting(16, positive)         # loc grid is P x P; must divide the image size (check)
    K: int = setting(8, positive)          # foresight: goal frame K control steps ahead (0.8 s at 10 Hz)
    flow_len: int = setting(16, positive)  # future gripper points in GRIPPER POSITION and VISUAL EE FLOW (paper: 16)
    move_window: int = setting(5, positive)   # MOVE is read from the ee motion over this many steps (VLA-OS: 10
                                              # at 20 Hz)
    move_threshold: float = 0.01  # metres over the window below which an axis counts as still
    rotate_threshold: float = 0.15  # radians of yaw over the window below which there is no rotation
    sigma_px: float = setting(3.0, number(0.0, low_open=True))   # affordance Gaussian around the projected grasp
                                                                   # point, in pixels
    # affordance bins: the Gaussian (inside the target's mask) above this
    threshold: float = setting(0.5, number(0.0, 1.0, low_open=True, high_open=True))
    camera: str = "agentview"
    seed: int = 0

    def check(self, image_size: int) -> None:
        if image_size % self.P:
            divisors = [p for p in range(2, image_size + 1) if image_size % p == 0]
            raise ConfigError(f"AnnotationConfig.P={self.P} must divide the image size {image_size} "
                              f"(bins of image_size/P pixels); valid P: {divisors}")


# ----------------------------------------------------------------------------- geometry from the simulator

def object_bboxes(seg: np.ndarray, object_ids: dict[str, int], names: list[str]) -> np.ndarray:
    """[n_obj, 4] inclusive pixel boxes (x1, y1, x2, y2) from a segmentation image; -1 where not visible.
    The renderer's masks are exact, so the paper's morphological clean-up (for noisy masks) is not needed."""
    boxes = np.full((len(names), 4), -1.0, dtype=np.float32)
    for j, name in enumerate(names):
        rows, cols = np.nonzero(seg == object_ids[name])
        if len(rows):
            boxes[j] = (cols.min(), rows.min(), cols.max(), rows.max())
    return boxes


def affordance_bins(target_mask: np.ndarray, grasp_uv: np.ndarray, cfg: AnnotationConfig) -> np.ndarray:
    """uint8 [P, P]: bins where a Gaussian around the projected grasp point, inside the target's mask, exceeds
    the threshold. When the target is hidden (e.g. behind the gripper) the grasp point's own bin is kept, so
    every step names where to act."""
    size = target_mask.shape[0]
    centres = np.arange(size) + 0.5
    du2 = (centres[None, :] - grasp_uv[0]) ** 2
    dv2 = (centres[:, None] - grasp_uv[1]) ** 2
    heat = np.exp(-(du2 + dv2) / (2 * cfg.sigma_px ** 2)) * target_mask
    cell = size // cfg.P
    bins = heat.reshape(cfg.P, cell, cfg.P, cell).max(axis=(1, 3)) > cfg.threshold
    if not bins.any():
        bins.flat[loc_token(grasp_uv[0], grasp_uv[1], size, cfg.P)] = True
    return bins.astype(np.uint8)


def camera_axes(env, camera: str, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal world directions that read as 'right' and 'forward' (into the picture) in the camera's view,
    found from how the projection of `point` moves, so any camera pose (perturbed ones too) works."""
    step = 0.01
    base = env.project(point[None], camera)[0]
    moved = env.project(point[None] + step * np.array([[1.0, 0, 0], [0, 1.0, 0]]), camera)
    du = (moved[:, 0] - base[0]) / step  # du/dx, du/dy
    right = np.array([du[0], du[1], 0.0]) / np.hypot(du[0], du[1])
    forward = np.array([-right[1], right[0], 0.0])
    dv = (moved[:, 1] - base[1]) / step
    if forward[0] * dv[0] + forward[1] * dv[1] > 0:  # forward must move up the image (v decreasing)
        forward = -forward
    return right, forward


def move_primitive(delta: np.ndarray, dyaw: float, grip_before: float, grip_after: float,
                   right: np.ndarray, forward: np.ndarray, cfg: AnnotationConfig) -> str:
    """Embodied-CoT style motion primitive: threshold small motions, name each axis in the camera's view."""
    along = {"right": delta @ right, "forward": delta @ forward, "up": delta[2]}
    opposite = {"right": "left", "forward": "backward", "up": "down"}
    dirs = [name if amount > 0 else opposite[name]
            for name, amount in along.items() if abs(amount) > cfg.move_threshold]
    parts = ["move " + " and ".join(dirs)] if dirs else []
    if abs(dyaw) > cfg.rotate_threshold:
        parts.append("rotate counterclockwise" if dyaw > 0 else "rotate clockwise")
    if (grip_before > 0) != (grip_after > 0):
        parts.append("close gripper" if grip_after > 0 else "open gripper")
    return ", ".join(parts) or "stop"


# ----------------------------------------------------------------------------- language reasoning

SUBTASK_REASONS = {
    "reach": ("The {obj} is not in the gripper yet, so the robot first has to reach and grasp it.",
              "To {desc}, the robot must first get hold of the {obj}.",
              "The {obj} still has to be picked up before it can go to the {target}."),
    "carry": ("The {obj} is grasped; it now has to be brought to the {target}.",
              "With the {obj} in the gripper, what remains of this step is reaching the {target}.",
              "The robot holds the {obj}, so it should carry it to the {target}."),
    "contact": ("Next the robot needs to {desc}.",
                "The current step is to {desc}; the gripper has to act on the {part}.",
                "Nothing needs to be carried: the gripper works on the {part} to {desc}."),
}
PROGRESS = ("", "Step {done} of the plan is done. ", "Progress: {done} of {n} steps complete. ")
# Where a primitive without a target prop takes what it holds (a flex's held vertex: sim/expert_skills.py)
DESTINATIONS = {"straighten_rope": "end of a straight line", "bend_rope": "bottom of the U",
                "fold_cloth": "opposite corner", "hand_over": "other gripper"}
MOVE_REASONS = {
    "stop": ("The gripper holds still for a moment.", "No motion is needed right now."),
    "close": ("Closing the gripper secures the {part}.", "The fingers are around the {part}, so the gripper closes."),
    "open": ("Opening the gripper lets go of the {part}.", "The {part} is where it should be, so the gripper opens."),
    "move": ("{Moving} brings the gripper toward the {dest}.", "{Moving} aligns the end effector with the {dest}.",
             "The {dest} lies that way, so the next motion is {moving}."),
}
CONTACT_PRIMITIVES = ("push", "open_drawer", "close_drawer", "twist", "turn_faucet", "open_door", "close_door",
                      "turn_valve", "open_lid", "lift_handle", "lift_tray", "hold_lid", "hold_dustpan", "sweep")


def sentence(text: str) -> str:
    text = text.strip().rstrip(".")
    return text[:1].upper() + text[1:] + "."


def canonical_plan(task) -> str:
    steps = [sentence(s.description) for s in task.plan] + ["Stop."]
    return " ".join(f"{i}. {step}" for i, step in enumerate(steps, 1))


def reasoning(task, k: int, target_name: str, grasped, move: str, rng: np.random.Generator) -> tuple[str, str]:
    """SUBTASK REASONING and MOVE REASONING for step k of the plan."""
    def pick(options, **fields):
        return options[rng.integers(len(options))].format(**fields)

    sub = task.plan[k]
    part = "drawer handle" if sub.primitive in ("open_drawer", "close_drawer") else target_name
    # put_in_drawer names no target prop, nor does a rope or a cloth moved into a shape, nor a handover
    destination = sub.target or DESTINATIONS.get(sub.primitive, "drawer")
    desc = sub.description.rstrip(".")
    if task.arms > 1:   # "with the left gripper, open ..." -> "open ... with the left gripper"
        desc = f"{desc.removeprefix(arm_phrase(sub.arm) + ', ')} {arm_phrase(sub.arm)}"
    fields = {"obj": target_name, "target": destination, "desc": desc, "part": part}
    if sub.primitive in CONTACT_PRIMITIVES:
        phase, dest = "contact", part
    elif grasped == target_name:
        phase, dest = "carry", destination
    else:
        phase, dest = "reach", target_name
    progress = "" if k == 0 else pick(PROGRESS, done=k, n=len(task.plan))
    subtask_reason = progress + pick(SUBTASK_REASONS[phase], **fields)
    kind = "close" if "close gripper" in move else "open" if "open gripper" in move else \
        "stop" if move == "stop" else "move"
    first = move.split(", ")[0]  # "move left and up" -> "moving left and up"
    moving = "moving" + first[4:] if first.startswith("move") else "rotating" + first[6:]
    move_reason = pick(MOVE_REASONS[kind], Moving=moving.capitalize(), moving=moving, dest=dest,
                       part=fields["part"])
    return subtask_reason, move_reason


# ----------------------------------------------------------------------------- one demo

def annotate_demo(env, demo: dict, seed: int, cfg: AnnotationConfig) -> dict:
    """Label every step of one demo (a dict as `DemoFile.demo` returns) by replaying its states in `env`
    (made for the demo's task and env config; `seed` is the demo's episode seed)."""
    image_size = env.config.image_size
    cfg.check(image_size)
    states, subtask = demo["states"], demo["subtask_index"]
    T, names, task, arms = len(states), list(env.object_names), env.task, env.n_arms
    ee_pos = demo["obs"]["ee_pos"].astype(np.float64).reshape(T, arms, 3)          # arm by arm
    yaw, grip = demo["obs"]["ee_ori"].reshape(T, arms), demo["actions"].reshape(T, arms, 5)[..., 4]

    env.set_state(states[0])  # restores the recording's seeded perturbations (camera pose too) before projecting
    steps = np.arange(T)
    future = np.minimum(steps[:, None] + np.arange(cfg.flow_len), T - 1)
    # each arm's flow_len future points, the second arm's after the first's
    flow_px = np.concatenate([env.project(ee_pos[:, a], cfg.camera)[future] for a in range(arms)],
                             axis=1).astype(np.float32)
    ahead = np.minimum(steps + cfg.move_window, T - 1)
    right, forward = camera_axes(env, cfg.camera, ee_pos[0, 0])
    rng = np.random.default_rng([cfg.seed, seed])
    plan_text = canonical_plan(task)

    bboxes = np.zeros((T, len(names), 4), dtype=np.float32)
    affordance = np.zeros((T, cfg.P, cfg.P), dtype=np.uint8)
    language, visual = [], []
    for t in steps:
        env.set_state(states[t])
        seg = env.segmentation(cfg.camera)
        bboxes[t] = object_bboxes(seg, env.object_ids, names)
        k = int(subtask[t])
        target = env.target_object(k)
        grasp_uv = env.project(np.asarray(env.grasp_point(k), dtype=np.float64)[None], cfg.camera)[0]
        affordance[t] = affordance_bins(seg == env.object_ids[target], grasp_uv, cfg)

        moves = []
        for a in range(arms):
            dyaw = float(np.angle(np.exp(1j * (yaw[ahead[t], a] - yaw[t, a]))))  # wrapped to [-pi, pi]
            moves.append(move_primitive(ee_pos[ahead[t], a] - ee_pos[t, a], dyaw, grip[t, a], grip[ahead[t], a],
                                        right, forward, cfg))
        # two arms: "left gripper: move up; right gripper: stop"; the reasoning is about the subtask's arm
        move = moves[0] if arms == 1 else "; ".join(f"{ARM_NAMES[a]} gripper: {m}" for a, m in enumerate(moves))
        arm = task.plan[k].arm
        subtask_reason, move_reason = reasoning(task, k, target, env.grasped_object(arm), moves[arm], rng)
        visible = [j for j in range(len(names)) if bboxes[t, j, 0] >= 0]
        pixels = np.clip(np.floor(flow_px[t]), 0, image_size - 1).astype(int)
        fields = {
            "TASK": sentence(task.instruction),
            "PLAN": plan_text,
            "VISIBLE OBJECTS": ", ".join(f"{names[j]} [{', '.join(str(int(x)) for x in bboxes[t, j])}]"
                                         for j in visible) or "none",
            "SUBTASK REASONING": subtask_reason,
            "SUBTASK": sentence(task.plan[k].description),
            "MOVE REASONING": move_reason,
            "MOVE": move,
            "GRIPPER POSITION": "[" + ", ".join(str(x) for x in pixels.ravel()) + "]",
        }
        language.append(" ".join(f"{key}: {fields[key]}" for key in LANGUAGE_KEYS))
        corners = loc_tokens(bboxes[t].reshape(-1, 2, 2), image_size, cfg.P).tolist()  # [n_obj, (tl, br)]
        box_tokens = {names[j]: tuple(corners[j]) for j in visible}
        visual.append(format_visual_plan({"bboxes": box_tokens,
                                          "flow": loc_tokens(flow_px[t], image_size, cfg.P).tolist(),
                                          "affordance": np.flatnonzero(affordance[t]).tolist()}))
    return {"language": language, "visual": visual,
            "foresight_index": np.minimum(steps + cfg.K, T - 1).astype(np.int32),
            "bboxes_px": bboxes, "flow_px": flow_px, "affordance_mask": affordance,
            "attrs": {"P": cfg.P, "image_size": image_size, "K": cfg.K, "object_names": json.dumps(names),
                      "seed": cfg.seed, "config": json.dumps(cfg.to_dict())}}


def write_annotations(demo_group: h5py.Group, annotations: dict) -> None:
    """(Re)write the `annotations` group of one demo."""
    if "annotations" in demo_group:
        del demo_group["annotations"]
    group = demo_group.create_group("annotations")
    text = h5py.string_dtype("utf-8")
    for key in ("language", "visual"):
        group.create_dataset(key, data=np.array(annotations[key], dtype=object), dtype=text)
    for key in ("foresight_index", "bboxes_px", "flow_px", "affordance_mask"):
        store(group, key, annotations[key])
    group.attrs.update(annotations["attrs"])


# ----------------------------------------------------------------------------- whole files

def annotate_file(path: str | os.PathLike, cfg: AnnotationConfig, progress: bool = True) -> int:
    """Add or replace the annotations of every demo in a kit file, atomically. Returns the demo count."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.annotate.tmp")  # fixed name: a killed run's leftover gets overwritten
    with DemoFile(path) as demos:
        if demos.is_libero:
            raise ValueError(f"{path}: annotations need the kit's saved simulator states; this is a LIBERO file")
        config, names = demos.env_config, demos.demo_names
        envs = {}
        shutil.copyfile(path, tmp)
        try:
            with h5py.File(tmp, "r+") as out:
                for name in tqdm(names, desc=f"annotate {path.name}", disable=not progress):
                    task = demos.task(name)
                    if task not in envs:
                        envs[task] = make_env(get_task(task), config)
                    annotations = annotate_demo(envs[task], demos.demo(name), demos.seed(name), cfg)
                    write_annotations(out["data"][name], annotations)
                if "collect" in out["data"].attrs:  # so a later collect with these settings reuses the file
                    stored = json.loads(out["data"].attrs["collect"])
                    stored["settings"]["annotation"] = cfg.to_dict()
                    out["data"].attrs["collect"] = json.dumps(stored)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    return len(names)


def main(argv: list[str]) -> int:
    defaults = AnnotationConfig()
    parser = argparse.ArgumentParser(prog="python -m vlaos_core annotate",
                                     description="add (or replace) planning annotations in a demo file")
    parser.add_argument("file", help="demo file written by `python -m vlaos_core collect`")
    parser.add_argument("--P", type=int, default=defaults.P, help="loc grid size (must divide the image size)")
    parser.add_argument("--K", type=int, default=defaults.K, help="foresight horizon in control steps")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="seed for the reasoning wording")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    cfg = AnnotationConfig(P=args.P, K=args.K, seed=args.seed)
    try:
        paths.output_file("file", paths.input_file("file", args.file))  # read, then rewritten in its folder
        count = annotate_file(args.file, cfg, progress=not args.no_progress)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(json.dumps({"file": args.file, "demos": count, **cfg.to_dict()}))
    return 0
