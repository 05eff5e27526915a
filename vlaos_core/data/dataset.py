"""Demonstration files (data/demos.py's layout) -> model batches (the layout below).

A `DemoDataset` reads every selected demo of one or more HDF5 files into memory once (uint8 images,
float32 actions and proprioception, pre-tokenised text), so an item is a few numpy slices and never an
HDF5 read. Each (demo, step) pair is one sample:
  - `images` [n_hist, n_views, 3, H, W] in [0, 1]: the current frame and the n_hist-1 before it; before the
    episode start the first frame is repeated;
  - `proprio` [n_hist, E+1]: ee_states plus the gripper opening (|finger 0| + |finger 1|, which is the gap
    for the kit's two positive finger slides and for LIBERO's +q/-q pair alike), normalised;
  - `actions` [chunk, A]: this step's action and the next chunk-1, normalised; past the episode end the last
    action is repeated and `action_is_pad` is True, so losses can mask it;
  - `privileged` [n_hist, S] (with `privileged=True`): the objects' positions and articulation angles replayed
    from the demo's simulator `states` (data/privileged.py; the state oracle's input), raw;
  - `text_ids`/`text_mask`: "What action should the robot take to {instruction}?" (BOS, no EOS: it is a
    prompt the VLM continues, not a finished sentence);
  - per requested plan (spec.REPRESENTATIONS): a token plan's `<name>_ids`/`<name>_mask` (`lang_*` for "L",
    `visual_*` for "V") with BOS and EOS (the planning heads generate until EOS), tokenised from its
    annotation; an image plan's `goal_image` [3, H, W] ("IF": the agentview frame at the annotated foresight
    index).

Shapes come from the files, not from the code: `action_dim` A is the width of the file's actions, 5 for the
kit's (dx, dy, dz, dyaw, gripper) and 7 for LIBERO's (position and axis-angle deltas, gripper); `proprio_dim`
E+1 follows one rule for both layouts, ee_states plus the opening: 5 from the kit's ee_states [x, y, z, yaw],
7 from LIBERO's [x, y, z, axis-angle]. LIBERO's joint_states are left out: the rule keeps to what both layouts
(and the kit's closed-loop observations) carry, so each proprio dimension means the same on either. Views and
image size are the file's cameras at the configured (or the file's) size; train/build.py copies these shapes
into the model config.

Normalisation follows OpenVLA / VLA-OS: per dimension, the 1st and 99th percentiles over the training
actions (and proprio) map to -1 and +1 and values outside are clipped. The bounds (`NormStats`) are computed
once per dataset from its selected demos; the trainer saves them in its checkpoint and in
`<out_dir>/norm_stats.json`, and an evaluator passes them back (`stats=`) or uses `observation_batch` so
that closed-loop inputs are normalised exactly like training inputs.
"""
import contextlib
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from vlaos_core.config import Config
from vlaos_core.data.demos import DemoFile, DemoFormatError
from vlaos_core.data.privileged import demo_privileged, state_names
from vlaos_core.data.visual_plan import draw_visual_plan, parse_visual_plan
from vlaos_core.spec import REPRESENTATIONS, plans_of_kind, prompt

ACTION_KEYS = ("actions", "abs_actions")
QUANTILES = (0.01, 0.99)
MIN_SPAN = 1e-6  # a dimension whose q01..q99 range is narrower than this is constant: it maps to 0


class DatasetError(ValueError):
    """A demo file or dataset config that cannot give the requested batches; the message says how to fix it."""


def gripper_opening(gripper_states: np.ndarray) -> np.ndarray:
    """[..., 2] finger joint positions -> [..., 1] opening."""
    return np.abs(gripper_states).reshape(*gripper_states.shape[:-1], -1, 2).sum(axis=-1)   # one per arm


def proprio_vector(ee_states: np.ndarray, gripper_states: np.ndarray) -> np.ndarray:
    """[..., E] + [..., 2] -> [..., E+1] float32, the raw (unnormalised) proprioception."""
    return np.concatenate([ee_states, gripper_opening(gripper_states)], axis=-1).astype(np.float32)


@dataclass
class NormStats:
    """q01/q99 bounds per dimension; `normalize_*` maps them to [-1, 1] (clipped), `unnormalize_*` inverts."""
    action_low: list[float]
    action_high: list[float]
    proprio_low: list[float]
    proprio_high: list[float]

    @classmethod
    def compute(cls, actions: np.ndarray, proprio: np.ndarray) -> "NormStats":
        a_lo, a_hi = np.quantile(actions.astype(np.float64), QUANTILES, axis=0)
        p_lo, p_hi = np.quantile(proprio.astype(np.float64), QUANTILES, axis=0)
        return cls(a_lo.tolist(), a_hi.tolist(), p_lo.tolist(), p_hi.tolist())

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "NormStats":
        return cls(**{k: list(map(float, d[k])) for k in ("action_low", "action_high", "proprio_low", "proprio_high")})

    def normalize_actions(self, x):
        return _to_unit(x, self.action_low, self.action_high)

    def unnormalize_actions(self, x):
        return _from_unit(x, self.action_low, self.action_high)

    def normalize_proprio(self, x):
        return _to_unit(x, self.proprio_low, self.proprio_high)


def _bounds(low: list[float], high: list[float], x):
    """(array module, low, high) matching x: the same code serves numpy arrays and torch tensors."""
    if isinstance(x, torch.Tensor):
        lo, hi = (torch.tensor(b, dtype=x.dtype, device=x.device) for b in (low, high))
        xp = torch
    else:
        dtype = x.dtype if x.dtype.kind == "f" else np.float32
        lo, hi, xp = np.asarray(low, dtype=dtype), np.asarray(high, dtype=dtype), np
    if x.shape[-1] != lo.shape[0]:
        raise DatasetError(f"(un)normalisation: last dimension is {x.shape[-1]}, expected {lo.shape[0]}")
    return xp, lo, hi


def _to_unit(x, low, high):
    xp, lo, hi = _bounds(low, high, x)
    span = hi - lo
    wide = span > MIN_SPAN
    y = 2 * (x - lo) / xp.where(wide, span, xp.ones_like(span)) - 1
    return xp.where(wide, xp.clip(y, -1, 1), xp.zeros_like(y))


def _from_unit(y, low, high):
    _, lo, hi = _bounds(low, high, y)
    return (y + 1) / 2 * (hi - lo) + lo


@dataclass
class DatasetConfig(Config):
    chunk: int = 8
    n_hist: int = 1
    views: tuple[str, ...] = ("agentview", "eye_in_hand")
    image_size: int | None = None          # None: the file's; otherwise frames are resized once at load
    action_key: str = "actions"            # or "abs_actions" (absolute ee targets)
    plans: tuple[str, ...] = ()            # planning representations (keys of spec.REPRESENTATIONS)
    visual_plan_image: bool = False        # also `visual_plan_image` (the H paradigm's drawn visual plan); needs a
                                           # spatial plan ("V")
    tasks: tuple[str, ...] | None = None   # None: every task in the files
    data_fraction: float = 1.0             # fraction of each task's demos, chosen by `seed`
    seed: int = 0
    shift: int = 0                         # random-shift augmentation: up to this many pixels (0: off)
    proprio_dropout: float = 0.0           # share of samples whose proprio (all history steps) reads 0
    point_cloud: bool = False              # also `points` [n_hist, N, 6] from obs/point_cloud (a 3D model's input)
    privileged: bool = False               # also `privileged` [n_hist, S]: object positions replayed from `states`
    mask_padding: bool = True              # chunk steps past a demo's end left out of the loss (False: learned as
                                           # the last action repeated, so "open and stay" after a release)

    def validate(self) -> "DatasetConfig":
        if self.chunk < 1 or self.n_hist < 1:
            raise DatasetError(f"chunk and n_hist must be >= 1, got chunk={self.chunk} n_hist={self.n_hist}")
        if not self.views:
            raise DatasetError("views is empty; expected camera names such as ('agentview', 'eye_in_hand')")
        if self.action_key not in ACTION_KEYS:
            raise DatasetError(f"action_key={self.action_key!r}; expected one of {ACTION_KEYS}")
        unknown = [p for p in self.plans if p not in REPRESENTATIONS]
        if unknown:
            raise DatasetError(f"plans contains {unknown}; expected a subset of {tuple(REPRESENTATIONS)}")
        if self.visual_plan_image and not plans_of_kind(self.plans, "drawn"):
            raise DatasetError("visual_plan_image=True draws the visual plan, so plans must include a spatial "
                               f"plan ({[k for k, r in REPRESENTATIONS.items() if r.spatial]})")
        if not 0.0 < self.data_fraction <= 1.0:
            raise DatasetError(f"data_fraction={self.data_fraction}; expected 0 < data_fraction <= 1")
        if self.image_size is not None and self.image_size < 8:
            raise DatasetError(f"image_size={self.image_size}; expected None (the file's) or >= 8 pixels")
        if not isinstance(self.shift, int) or self.shift < 0 or (self.image_size and 2 * self.shift >= self.image_size):
            raise DatasetError(f"shift={self.shift!r}; expected an integer number of pixels >= 0 and below half "
                               f"the image size ({self.image_size})")
        if not isinstance(self.proprio_dropout, (int, float)) or not 0.0 <= self.proprio_dropout <= 1.0:
            raise DatasetError(f"proprio_dropout={self.proprio_dropout!r}; expected a share of samples in [0, 1]")
        return self


def _paths(path_or_paths) -> list[Path]:
    paths = [Path(path_or_paths)] if isinstance(path_or_paths, (str, Path)) else [Path(p) for p in path_or_paths]
    if not paths:
        raise DatasetError("no demo files given; expected one or more .hdf5 paths")
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise DatasetError(f"demo file(s) not found: {missing}; collect them with `python -m vlaos_core collect`")
    return paths


def select_demos(path_or_paths, cfg: DatasetConfig = DatasetConfig()) -> list[tuple[Path, str, str, str]]:
    """(path, demo name, task, instruction) of the demos a dataset with `cfg` trains on: the task filter,
    then a seeded fraction of each task's demos (at least one per task)."""
    paths = _paths(path_or_paths)
    by_task: dict[str, list] = {}
    for path in paths:
        with DemoFile(path) as demos:
            for name in demos.demo_names:
                task = demos.task(name)
                by_task.setdefault(task, []).append((path, name, task, demos.instruction(name)))
    if cfg.tasks is not None:
        # A task is named '<suite>/<name>' as in the files, or by its name alone where one suite has it.
        full = {t: [f for f in by_task if f == t or ("/" not in t and f.split("/", 1)[-1] == t)] for t in cfg.tasks}
        unknown = [t for t, found in full.items() if len(found) != 1]
        if unknown:
            raise DatasetError(f"tasks {unknown} are not in {[str(p) for p in paths]} (or name more than one); "
                               f"available: {sorted(by_task)}")
        by_task = {found[0]: by_task[found[0]] for found in full.values()}
    rng = np.random.default_rng(cfg.seed)
    selected = []
    for task in sorted(by_task):
        demos = by_task[task]
        keep = max(1, math.ceil(cfg.data_fraction * len(demos)))
        chosen = sorted(rng.permutation(len(demos))[:keep]) if keep < len(demos) else range(len(demos))
        selected += [demos[i] for i in chosen]
    return selected


def _annotations(demos: DemoFile, name: str, plans: tuple[str, ...]) -> dict:
    """The demo's annotations, or an error naming the plan that needs them and how to make them."""
    fix = (f"run `python -m vlaos_core annotate {demos.path}`" if not demos.is_libero else
           "a LIBERO file carries none and the annotator cannot add them (it replays the kit's simulator states); "
           "train paradigm A or DP on it")
    if not demos.has_annotations(name):
        plan = plans[0]
        raise DatasetError(f"plan {plan!r} needs data/{name}/annotations/{REPRESENTATIONS[plan].annotation}, "
                           f"missing in {demos.path}; {fix}")
    try:
        return demos.annotations(name)
    except DemoFormatError as error:
        raise DatasetError(f"plans {list(plans)} need complete annotations: {error}; {fix}") from None


def text_corpus(path_or_paths, cfg: DatasetConfig = DatasetConfig()) -> tuple[list[str], int | None]:
    """Every distinct text the dataset would tokenise (prompts, language and visual plans) and the loc grid P
    of the annotations (None when unannotated): what `Tokenizer.fit(texts, loc_grid)` needs."""
    cfg.validate()
    texts, grid = set(), None
    for path, name, _, instruction in select_demos(path_or_paths, cfg):
        texts.add(prompt(instruction))
        with DemoFile(path) as demos:
            if demos.has_annotations(name):
                ann = demos.annotations(name)
                for representation in REPRESENTATIONS.values():
                    if not representation.image:
                        texts.update(ann[representation.annotation])
                grid = int(ann["P"])
    return sorted(texts), grid


def _fit(frames: np.ndarray, size: int) -> np.ndarray:
    """uint8 [T, H, W, 3] -> uint8 [T, size, size, 3] (area averaging when shrinking); as is when it fits."""
    if frames.shape[1:3] == (size, size):
        return frames
    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float()
    mode = "area" if size < frames.shape[1] else "bilinear"
    x = F.interpolate(x, size=(size, size), mode=mode)
    return x.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy()


def _canvases(visual: list[str], image_size: int, P: int) -> tuple[np.ndarray, np.ndarray]:
    """Distinct visual plans drawn once: canvases uint8 [U, 3, H, W] and each step's canvas index [N]."""
    distinct = {text: i for i, text in enumerate(dict.fromkeys(visual))}
    canvases = [draw_visual_plan(parse_visual_plan(text, P), image_size, P).transpose(2, 0, 1) for text in distinct]
    return np.stack(canvases), np.asarray([distinct[text] for text in visual])


def _tokenize(tokenizer, texts: list[str], bos: bool, eos: bool) -> tuple[np.ndarray, np.ndarray]:
    """Right-padded ids [N, L] int64 and mask [N, L] bool; each distinct string is encoded once."""
    cache: dict[str, list[int]] = {}
    for text in texts:
        if text not in cache:
            cache[text] = tokenizer.encode(text, bos=bos, eos=eos)
    encoded = [cache[text] for text in texts]
    width = max(len(e) for e in encoded)
    ids = np.full((len(texts), width), tokenizer.pad_id, dtype=np.int64)
    mask = np.zeros((len(texts), width), dtype=bool)
    for row, e in enumerate(encoded):
        ids[row, :len(e)] = e
        mask[row, :len(e)] = True
    return ids, mask


class DemoDataset(torch.utils.data.Dataset):
    """All (demo, step) samples of the selected demos, held in memory. See the module docstring."""

    def __init__(self, path_or_paths, cfg: DatasetConfig = DatasetConfig(), tokenizer=None,
                 stats: NormStats | None = None):
        if tokenizer is None:
            raise DatasetError("DemoDataset needs a tokenizer (encode(text, bos, eos) and pad_id); fit one with "
                               "Tokenizer.fit(*text_corpus(paths))")
        self.cfg = cfg.validate()
        self.paths = _paths(path_or_paths)
        demos = select_demos(self.paths, cfg)
        self.tasks = sorted({task for _, _, task, _ in demos})
        self.loc_grid = None
        self.loc_first = tokenizer.loc_id(0) if hasattr(tokenizer, "loc_id") else None  # id of <loc_0>
        frames, proprio, actions, goal_frames, prompts, points, privileged = [], [], [], [], [], [], []
        self.state_names = ()
        plan_texts = {p: [] for p in plans_of_kind(cfg.plans, "drawn", "text")}
        goal_index, starts, size = [], [0], cfg.image_size
        with contextlib.ExitStack() as stack:
            files = {path: stack.enter_context(DemoFile(path)) for path in self.paths}
            if cfg.privileged:
                self.state_names = self._state_layout(files.values())
            for path, name, _, instruction in demos:
                demo = files[path].demo(name)
                ann = _annotations(files[path], name, cfg.plans) if cfg.plans else None
                size = size or demo["obs"][f"{cfg.views[0]}_rgb"].shape[1]  # the first demo's, unless configured
                frames.append(self._frames(demo, path, name, size))
                proprio.append(proprio_vector(demo["obs"]["ee_states"], demo["obs"]["gripper_states"]))
                if cfg.point_cloud:
                    if "point_cloud" not in demo["obs"]:
                        raise DatasetError(f"{path}: {name} has no obs/point_cloud, which point_cloud=True (a 3D "
                                           "model) reads; collect the demos with `collect --point-cloud N`")
                    points.append(demo["obs"]["point_cloud"].astype(np.float32))
                if cfg.privileged:
                    privileged.append(self._privileged(files[path], name))
                actions.append(demo[cfg.action_key].astype(np.float32))
                prompts.append(prompt(instruction))
                n = len(actions[-1])
                if ann is not None:
                    self.loc_grid = int(ann["P"])
                    for plan, texts in plan_texts.items():
                        texts += ann[REPRESENTATIONS[plan].annotation]
                    goal_index.append(starts[-1] + np.clip(ann["foresight_index"], 0, n - 1))
                    if "agentview" not in cfg.views:  # otherwise goal frames are a view into self.images
                        goal_frames.append(_fit(demo["obs"]["agentview_rgb"], size).transpose(0, 3, 1, 2))
                starts.append(starts[-1] + n)

        self.images = np.ascontiguousarray(np.concatenate(frames))
        self.image_size = self.images.shape[-1]
        raw_actions, raw_proprio = np.concatenate(actions), np.concatenate(proprio)
        self.stats = stats or NormStats.compute(raw_actions, raw_proprio)
        self.actions = self.stats.normalize_actions(raw_actions).astype(np.float32)
        self.proprio = self.stats.normalize_proprio(raw_proprio).astype(np.float32)
        if cfg.point_cloud:
            counts = sorted({p.shape[1] for p in points})
            if len(counts) != 1:
                raise DatasetError(f"the demos' point clouds have {counts} points; expected one count in every file")
            self.points = np.concatenate(points)
        if cfg.privileged:
            self.privileged = np.concatenate(privileged)
        self.action_dim, self.proprio_dim = raw_actions.shape[1], raw_proprio.shape[1]
        self.demo_start, self.demo_end = np.asarray(starts[:-1]), np.asarray(starts[1:])
        self.step_demo = np.repeat(np.arange(len(demos)), self.demo_end - self.demo_start)
        self.demo_task = [task for _, _, task, _ in demos]
        self.instructions = {task: instruction for _, _, task, instruction in demos}
        self.prompt_ids, self.prompt_mask = _tokenize(tokenizer, prompts, bos=True, eos=False)
        self.plan_tokens = {plan: _tokenize(tokenizer, texts, bos=True, eos=True) for plan, texts in plan_texts.items()}
        if plans_of_kind(cfg.plans, "image"):
            self.goal_index = np.concatenate(goal_index)
            self.goal_frames = (self.images[:, cfg.views.index("agentview")] if "agentview" in cfg.views
                                else np.ascontiguousarray(np.concatenate(goal_frames)))
        if cfg.visual_plan_image:
            # Drawn from the plan *text*, the same path a generated plan takes at inference (H paradigm).
            drawn = plan_texts[plans_of_kind(cfg.plans, "drawn")[0]]
            canvases, self.plan_canvas_index = _canvases(drawn, self.image_size, self.loc_grid)
            self.plan_canvases = canvases

    def _frames(self, demo: dict, path: Path, name: str, size: int) -> np.ndarray:
        """The configured views of one demo, uint8 [T, V, 3, size, size]."""
        if self.cfg.action_key not in demo:
            raise DatasetError(f"{path}: data/{name} has no {self.cfg.action_key!r} (a LIBERO file has only "
                               f"'actions'); expected action_key in {[k for k in ACTION_KEYS if k in demo]}")
        obs = demo["obs"]
        missing = [v for v in self.cfg.views if f"{v}_rgb" not in obs]
        if missing:
            raise DatasetError(f"{path}: data/{name}/obs has no {[f'{v}_rgb' for v in missing]}; views "
                               f"available: {sorted(k[:-4] for k in obs if k.endswith('_rgb'))}")
        views = [_fit(obs[f"{v}_rgb"], size) for v in self.cfg.views]
        return np.stack(views, axis=1).transpose(0, 1, 4, 2, 3)

    def _state_layout(self, files) -> tuple[str, ...]:
        """The privileged vector's entries (data/privileged.py) for this dataset's tasks."""
        libero = [str(f.path) for f in files if f.is_libero]
        if libero:
            raise DatasetError(f"{libero[0]}: a LIBERO file; privileged=True (the state oracle) replays the kit's "
                               "simulator states, expected a demo file collected by the kit")
        return state_names(self.tasks)

    def _privileged(self, demos: DemoFile, name: str) -> np.ndarray:
        try:
            return demo_privileged(demos, name, self.state_names)
        except ValueError as error:
            raise DatasetError(str(error)) from None

    def __len__(self) -> int:
        return len(self.step_demo)

    @property
    def num_demos(self) -> int:
        return len(self.demo_start)

    def unnormalize_actions(self, actions):
        return self.stats.unnormalize_actions(actions)

    def get_batch(self, indices, shifts=None) -> dict[str, torch.Tensor]:
        """Samples `indices` stacked into one batch, with vectorised numpy indexing.

        With `cfg.shift > 0` every sample's views are randomly shifted (see `shift_frames`); `shifts`
        int [B, n_views, 2] (dy, dx pixels) sets the shifts instead of drawing them from torch's generator.
        With `cfg.proprio_dropout > 0` that share of the samples (drawn from torch's generator after the shifts)
        get an all-zero proprio, the middle of its normalised range: a policy that can lean on the gripper's
        own state copies it instead of reading the images (the "copycat" failure of behaviour cloning)."""
        steps = np.asarray(indices, dtype=np.int64)
        if steps.ndim != 1 or (len(steps) and (steps.min() < -len(self) or steps.max() >= len(self))):
            raise IndexError(f"indices must be a 1-D list within [0, {len(self)}), got {indices!r}")
        steps = steps % len(self)
        demo = self.step_demo[steps]
        start, end = self.demo_start[demo][:, None], self.demo_end[demo][:, None]
        hist = np.maximum(steps[:, None] + np.arange(1 - self.cfg.n_hist, 1), start)
        future = steps[:, None] + np.arange(self.cfg.chunk)
        batch = {
            "images": torch.from_numpy(self.images[hist]),
            "proprio": torch.from_numpy(self.proprio[hist]),
            **({"points": torch.from_numpy(self.points[hist])} if self.cfg.point_cloud else {}),
            **({"privileged": torch.from_numpy(self.privileged[hist])} if self.cfg.privileged else {}),
            "text_ids": torch.from_numpy(self.prompt_ids[demo]),
            "text_mask": torch.from_numpy(self.prompt_mask[demo]),
            "actions": torch.from_numpy(self.actions[np.minimum(future, end - 1)]),
            "action_is_pad": torch.from_numpy((future >= end) & self.cfg.mask_padding),
        }
        for plan, (ids, mask) in self.plan_tokens.items():
            name = REPRESENTATIONS[plan].name
            batch[f"{name}_ids"], batch[f"{name}_mask"] = torch.from_numpy(ids[steps]), torch.from_numpy(mask[steps])
        if plans_of_kind(self.cfg.plans, "image"):
            batch["goal_image"] = torch.from_numpy(self.goal_frames[self.goal_index[steps]])
        if self.cfg.visual_plan_image:
            batch["visual_plan_image"] = torch.from_numpy(self.plan_canvases[self.plan_canvas_index[steps]])
        if shifts is None and self.cfg.shift:
            s = self.cfg.shift
            shifts = torch.randint(-s, s + 1, (len(steps), len(self.cfg.views), 2))
        if shifts is not None:
            self._shift(batch, torch.as_tensor(shifts, dtype=torch.int64))
        if self.cfg.proprio_dropout:
            batch["proprio"][torch.rand(len(steps)) < self.cfg.proprio_dropout] = 0.0
        for key in ("images", "goal_image", "visual_plan_image"):   # uint8 until here: shifting bytes is cheaper
            if key in batch:
                batch[key] = batch[key].float().div_(255)
        return batch

    def _shift(self, batch: dict, shifts: torch.Tensor) -> None:
        """Shift each view by its own (dy, dx); the targets drawn in the agentview frame (goal image, visual
        plan canvas, visual plan loc tokens) move with the agentview. Language plans keep their pixel numbers."""
        images = batch["images"]   # a fresh copy (fancy indexing of self.images): shifted in place
        for v in range(images.shape[2]):
            images[:, :, v] = shift_frames(images[:, :, v], shifts[:, v])
        if "agentview" not in self.cfg.views:
            return
        agent = shifts[:, self.cfg.views.index("agentview")]
        for key in ("goal_image", "visual_plan_image"):
            if key in batch:
                batch[key] = shift_frames(batch[key], agent)
        for plan in plans_of_kind(self.cfg.plans, "drawn"):
            key = f"{REPRESENTATIONS[plan].name}_ids"
            batch[key] = shift_loc_ids(batch[key], agent, self.loc_first, self.loc_grid,
                                       self.image_size // self.loc_grid)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return {key: value[0] for key, value in self.get_batch([index]).items()}


def shift_frames(frames: torch.Tensor, shifts: torch.Tensor) -> torch.Tensor:
    """Translate image i by shifts[i] = (dy, dx) pixels, filling with the edge pixels: DrQ's pad-and-random-crop,
    the augmentation that made learning from pixels work. frames [N, ..., H, W] (any dtype) -> the same shape,
    out[..., y, x] = frames[..., y - dy, x - dx] with indices clamped to the image."""
    n, h, w = frames.shape[0], frames.shape[-2], frames.shape[-1]
    rows = (torch.arange(h) - shifts[:, :1]).clamp(0, h - 1)          # [N, H]
    cols = (torch.arange(w) - shifts[:, 1:]).clamp(0, w - 1)          # [N, W]
    index = (rows[:, :, None] * w + cols[:, None, :]).reshape(n, 1, h * w)
    flat = frames.reshape(n, -1, h * w)
    return flat.gather(2, index.expand(-1, flat.shape[1], -1)).reshape(frames.shape)


def shift_loc_ids(ids: torch.Tensor, shifts: torch.Tensor, first: int, P: int, cell: int) -> torch.Tensor:
    """Loc token ids (`<loc_i>`, i = row * P + col, ids first .. first + P*P - 1) moved with an image shifted by
    shifts [N, 2] (dy, dx) pixels: a cell's centre moves to the cell round(d / cell) away, clipped to the grid.
    Exact for shifts in whole cells, within half a cell otherwise. Other ids are left alone."""
    is_loc = (ids >= first) & (ids < first + P * P)
    cells = torch.floor(shifts.float() / cell + 0.5).long()
    i = (ids - first).clamp(0, P * P - 1)
    row = (i // P + cells[:, :1]).clamp(0, P - 1)
    col = (i % P + cells[:, 1:]).clamp(0, P - 1)
    return torch.where(is_loc, first + row * P + col, ids)


def collate(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack per-sample dicts (from `dataset[i]`) into a batch; every item must have the same keys."""
    keys = items[0].keys()
    if any(item.keys() != keys for item in items):
        raise DatasetError(f"collate: items have different keys; expected all to have {sorted(keys)}")
    return {key: torch.stack([item[key] for item in items]) for key in keys}


def observation_keys(views, point_cloud: bool = False) -> list[str]:
    """The env observation keys observation_batch reads for a model of these views (and, 3D, its clouds)."""
    return [f"{v}_rgb" for v in views] + ["ee_states", "gripper_states"] + (["point_cloud"] if point_cloud else [])


def observation_batch(obs: dict, instructions: list[str], tokenizer, stats: NormStats,
                      views=("agentview", "eye_in_hand")) -> dict[str, torch.Tensor]:
    """Closed-loop observations -> the model inputs of a batch, normalised exactly as in training.

    obs: the evaluator's stacked observation dict, `{view}_rgb` uint8 [n, h, H, W, 3] (or [n, H, W, 3]),
    `ee_states` [n, (h,) E], `gripper_states` [n, (h,) 2], and `point_cloud` [n, (h,) N, 6] when the env
    observes one (it becomes the batch's `points`, as in training); instructions: n task instructions.
    views=() gives no `images` (a model that reads none).
    """
    missing = [k for k in observation_keys(views) if k not in obs]
    if missing:
        raise DatasetError(f"observation_batch: observation keys {missing} are missing; got {sorted(obs)}")
    proprio = stats.normalize_proprio(proprio_vector(np.asarray(obs["ee_states"]), np.asarray(obs["gripper_states"])))
    history = proprio.ndim == 3
    ids, mask = _tokenize(tokenizer, [prompt(i) for i in instructions], bos=True, eos=False)
    batch = {
        "proprio": torch.from_numpy((proprio if history else proprio[:, None]).astype(np.float32)),
        "text_ids": torch.from_numpy(ids),
        "text_mask": torch.from_numpy(mask),
    }
    if views:   # none for a model that reads no image
        frames = np.stack([np.asarray(obs[f"{v}_rgb"]) for v in views], axis=-4)  # [n, (h,) V, H, W, 3]
        frames = frames if history else frames[:, None]
        batch["images"] = torch.from_numpy(np.ascontiguousarray(frames.transpose(0, 1, 2, 5, 3, 4))).float().div_(255)
    if "point_cloud" in obs:
        points = np.asarray(obs["point_cloud"], np.float32)
        batch["points"] = torch.from_numpy(points[:, None] if points.ndim == 3 else points)
    return batch
