"""Demo files: the HDF5 layout (LIBERO / robomimic), its reader (also for real LIBERO files and files with
robomimic's key names) and its writer.

Collection, which runs the scripted experts into such files, is `collect.py`.

Layout of a kit file (format "vlaos-kit/1"), one file per suite:
  data.attrs: format, env_args (EnvConfig JSON), suite, tasks (JSON list), num_demos, total, seed,
              problem_info (JSON with the first task's language_instruction, as LIBERO has), action_range
              ([low, high] of every action), collect (JSON: the settings that made the file, per-task counts)
  data/demo_i/{actions [T,5], abs_actions [T,5], states [T,S], dones [T], rewards [T], subtask_index [T]}
  data/demo_i/obs/{agentview_rgb, eye_in_hand_rgb [T,H,W,3] uint8, ee_states [T,4], ee_pos [T,3],
                   ee_ori [T,1] (yaw), gripper_states [T,2]}
  data/demo_i/annotations/...  (vlaos_core.data.annotate)
  demo attrs: task, language_instruction, task_spec (JSON), seed, num_samples
states[t] is the simulator state in which obs[t] was seen and actions[t] chosen; rewards[t] and dones[t] follow
actions[t]. Large arrays are gzip-compressed (level 4), images in chunks of 16 frames: measured here, that is
both the smallest and the fastest to read of lzf / gzip 1 / gzip 4 with automatic or frame chunks.

Reading checks every demo at the door: the layout, one length T for every key, finite floats, actions in the
declared range. A violation is a DemoFormatError naming the file, the demo and the key.
"""
import json
import os
import sys
from pathlib import Path

import h5py
import numpy as np

FORMAT = "vlaos-kit/1"
STEP_KEYS = ("actions", "abs_actions", "states", "dones", "rewards", "subtask_index")
OBS_KEYS = ("agentview_rgb", "eye_in_hand_rgb", "ee_states", "ee_pos", "ee_ori", "gripper_states")
EXTRA_OBS_KEYS = ("point_cloud",)   # recorded when the env observes them (EnvConfig.point_cloud): [T, N, 6]

# key -> (trailing shape (None = any size), allowed dtype kinds or exact dtype); T must agree across keys.
KIT_SPEC = {
    "actions": ((5,), "f"), "abs_actions": ((5,), "f"), "states": ((None,), "f"), "dones": ((), "iub"),
    "rewards": ((), "f"), "subtask_index": ((), "iu"),
    "obs/agentview_rgb": ((None, None, 3), "uint8"), "obs/eye_in_hand_rgb": ((None, None, 3), "uint8"),
    "obs/ee_states": ((4,), "f"), "obs/ee_pos": ((3,), "f"), "obs/ee_ori": ((1,), "f"),
    "obs/gripper_states": ((2,), "f"),
}
# The kit's own files' widths: the model configs' defaults, for models built without a demo file.
KIT_ACTION_DIM = KIT_SPEC["actions"][0][0]
KIT_PROPRIO_DIM = KIT_SPEC["obs/ee_states"][0][0] + 1   # + the gripper opening (data.dataset.proprio_vector)
PER_ARM = ("actions", "abs_actions", "obs/ee_states", "obs/ee_pos", "obs/ee_ori", "obs/gripper_states")


def kit_spec(arms: int = 1) -> dict:
    """KIT_SPEC for a task with `arms` grippers: each per-arm key that many times as wide, arm by arm."""
    return {key: ((shape[0] * arms,), kind) if key in PER_ARM else (shape, kind)
            for key, (shape, kind) in KIT_SPEC.items()}


LIBERO_SPEC = {
    "actions": ((7,), "f"),
    "obs/agentview_rgb": ((None, None, 3), "uint8"), "obs/eye_in_hand_rgb": ((None, None, 3), "uint8"),
    "obs/ee_states": ((6,), "f"), "obs/gripper_states": ((2,), "f"), "obs/joint_states": ((7,), "f"),
}
LIBERO_OPTIONAL = ("states", "robot_states", "rewards", "dones", "obs/ee_pos", "obs/ee_ori")
# robomimic's names (its own datasets and robosuite-collected files) for what LIBERO stores: such a file reads as
# LIBERO's layout; obs/ee_states is robot0_eef_pos with the axis-angle of robot0_eef_quat (x, y, z, w).
ROBOMIMIC_OBS = {"obs/agentview_rgb": "obs/agentview_image", "obs/eye_in_hand_rgb": "obs/robot0_eye_in_hand_image",
                 "obs/gripper_states": "obs/robot0_gripper_qpos", "obs/joint_states": "obs/robot0_joint_pos"}
ACTION_RANGE = (-1.0, 1.0)   # the env's action_spec; collect declares it in data.attrs['action_range']
ANNOTATION_KEYS = ("language", "visual", "foresight_index", "bboxes_px", "flow_px", "affordance_mask")


class DemoFormatError(ValueError):
    """A demo file that cannot be read as the kit's or LIBERO's layout; the message names file, key, expectation."""


# ----------------------------------------------------------------------------- reading

class DemoFile:
    """Reader for kit demo files, real LIBERO files and robomimic-layout files (read as LIBERO's: `layout`).

    LIBERO stores its frames upside down and mirrored (robosuite's renderer); with upright=True (default) they
    are rotated 180 degrees, as OpenVLA does, so every frame this reader returns is upright like the kit's.
    """

    def __init__(self, path: str | os.PathLike, upright: bool = True):
        self.path, self.upright = Path(path), upright
        if not self.path.is_file():
            raise FileNotFoundError(f"demo file {self.path} does not exist")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as error:
            raise DemoFormatError(f"{self.path}: not a readable HDF5 file (corrupt or truncated?): {error}; "
                                  f"expected a file from `python -m vlaos_core collect` or a LIBERO .hdf5") from None
        if "data" not in self._file or not isinstance(self._file["data"], h5py.Group):
            keys = list(self._file.keys())
            self._file.close()
            raise DemoFormatError(f"{self.path}: foreign HDF5 file, no /data group (top-level keys: {keys}); "
                                  f"expected the LIBERO/robomimic layout data/demo_i/...")
        self._data = self._file["data"]
        fmt = self._data.attrs.get("format")
        self.is_libero = fmt is None
        if fmt is not None and fmt != FORMAT:
            self.close()
            raise DemoFormatError(f"{self.path}: data.attrs['format'] is {fmt!r}; this reader knows {FORMAT!r}")
        self.demo_names = sorted((k for k in self._data if k.startswith("demo_")), key=demo_number)
        if not self.demo_names:
            self.close()
            raise DemoFormatError(f"{self.path}: /data holds no demo_i groups (keys: {list(self._data)[:10]})")
        first_obs = self._data[self.demo_names[0]].get("obs", {})
        self.layout = ("kit" if not self.is_libero else
                       "robomimic" if ROBOMIMIC_OBS["obs/agentview_rgb"][4:] in first_obs else "LIBERO")
        if not self.is_libero:
            for key in ("env_args", "tasks", "suite"):
                self._attr(self._data, key)
        # LIBERO's controller takes actions in [-1, 1]; a kit file declares its range (files written before
        # collect did, and hand-made ones, declare none and get no range check).
        declared = ACTION_RANGE if self.is_libero else self._data.attrs.get("action_range")
        self.action_range = None if declared is None else tuple(float(x) for x in declared)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self._file.close()

    def __len__(self) -> int:
        return len(self.demo_names)

    def _attr(self, node, key: str):
        if key not in node.attrs:
            raise DemoFormatError(f"{self.path}: missing attribute {key!r} on {node.name}")
        value = node.attrs[key]
        return value.decode() if isinstance(value, bytes) else value

    def _group(self, name: str) -> h5py.Group:
        if name not in self._data:
            raise DemoFormatError(f"{self.path}: no demo {name!r}; it has {self.demo_names[:5]}...")
        return self._data[name]

    @property
    def attrs(self) -> dict:
        """File-level attributes, JSON ones decoded."""
        out = {}
        for key, value in self._data.attrs.items():
            value = value.decode() if isinstance(value, bytes) else value
            if key in ("env_args", "tasks", "problem_info") and isinstance(value, str):
                value = json.loads(value)
            out[key] = value.item() if isinstance(value, np.generic) else value
        return out

    @property
    def env_config(self):
        from vlaos_core.sim import EnvConfig  # here: the simulator (mujoco, dm_control) adds 0.3 s to a reader's import
        if self.is_libero:
            raise DemoFormatError(f"{self.path}: a LIBERO file has no kit EnvConfig")
        return EnvConfig.from_dict(json.loads(self._attr(self._data, "env_args")))

    def instruction(self, name: str) -> str:
        group = self._group(name)
        if "language_instruction" in group.attrs:
            return self._attr(group, "language_instruction")
        if self.layout == "robomimic" and "problem_info" not in self._data.attrs:
            return self.attrs["env_args"]["env_name"]   # robomimic's datasets name their task, no instruction
        return json.loads(self._attr(self._data, "problem_info"))["language_instruction"]

    def arms(self, name: str) -> int:
        """Grippers in the demo's task (its task_spec's "arms", absent for one)."""
        if self.is_libero:
            return 1
        return int(json.loads(self._attr(self._group(name), "task_spec")).get("arms", 1))

    def task(self, name: str) -> str:
        group = self._group(name)
        if not self.is_libero:
            return self._attr(group, "task")
        for key in ("bddl_file_name", "env_name"):  # LIBERO names tasks by their BDDL file
            if key in self._data.attrs:
                return Path(self._attr(self._data, key)).stem
        return self.instruction(name)

    def seed(self, name: str) -> int:
        return int(self._attr(self._group(name), "seed"))

    def demo(self, name: str) -> dict:
        """{step keys: arrays, "obs": {obs key: arrays}}, checked against the layout, for one length T, for
        finite floats and for actions in the file's declared action_range; a violation is a DemoFormatError naming
        demo and key."""
        group = self._group(name)
        spec = LIBERO_SPEC if self.is_libero else kit_spec(self.arms(name))
        keys = list(spec) + [k for k in LIBERO_OPTIONAL if self.is_libero and k in group]
        if not self.is_libero and "obs" in group:  # extra kit views (depth, segmentation) come along
            keys += [f"obs/{k}" for k in group["obs"] if f"obs/{k}" not in spec]
        arrays = {key: self._read(group, key, spec.get(key)) for key in keys}
        lengths = {key: len(a) for key, a in arrays.items()}
        if len(set(lengths.values())) != 1:
            raise DemoFormatError(f"{self.path}: {name} has datasets of different lengths {lengths}; "
                                  f"expected one length T for every per-step key")
        for key, array in arrays.items():
            self._check_values(name, key, array)
        demo = {"obs": {}}
        for key, array in arrays.items():
            if key.startswith("obs/"):
                if self.is_libero and self.upright and array.ndim == 4:
                    array = np.ascontiguousarray(array[:, ::-1, ::-1])
                demo["obs"][key[4:]] = array
            else:
                demo[key] = array
        return demo

    def _read(self, group: h5py.Group, key: str, spec) -> np.ndarray:
        """group[key] checked against its (shape, dtype) spec (None: not checked); a robomimic file's under its
        own names."""
        if self.layout == "robomimic" and key == "obs/ee_states":
            pos, quat = (self._read(group, k, None) for k in ("obs/robot0_eef_pos", "obs/robot0_eef_quat"))
            return self._checked(f"{self.path}: {group.name}/obs/robot0_eef_pos and _quat",
                                 np.concatenate([pos, quat_to_axis_angle(quat)], axis=-1), spec)
        if self.layout == "robomimic":
            key = ROBOMIMIC_OBS.get(key, key)
        where = f"{self.path}: {group.name}/{key}"
        if key not in group:
            raise DemoFormatError(f"{where} is missing (expected by the {self.layout} layout)")
        try:
            array = group[key][()]
        except OSError as error:
            raise DemoFormatError(f"{where} cannot be read (corrupt or truncated file?): {error}") from None
        return self._checked(where, array, spec)

    @staticmethod
    def _checked(where: str, array: np.ndarray, spec) -> np.ndarray:
        if spec is None:
            return array
        shape, dtype = spec
        bad_shape = array.ndim != 1 + len(shape) or any(s is not None and s != a
                                                        for s, a in zip(shape, array.shape[1:]))
        bad_dtype = array.dtype != np.dtype(dtype) if dtype == "uint8" else array.dtype.kind not in dtype
        if bad_shape or bad_dtype:
            want = "[T" + "".join(f", {'*' if s is None else s}" for s in shape) + "]"
            kinds = {"f": "float", "iu": "integer", "iub": "integer/bool", "uint8": "uint8"}[dtype]
            raise DemoFormatError(f"{where} has shape {list(array.shape)} dtype {array.dtype}; "
                                  f"expected shape {want} of {kinds}")
        return array

    def _check_values(self, name: str, key: str, array: np.ndarray) -> None:
        """Refuse non-finite numbers in any float dataset and actions outside the declared range: a NaN that got
        in would otherwise train silently (its normalised target is 0) and come back out as a NaN action."""
        where = f"{self.path}: {name}/{key}"
        if array.dtype.kind == "f":
            bad = ~np.isfinite(array.reshape(len(array), -1)).all(axis=1)
            if bad.any():
                raise DemoFormatError(f"{where} has non-finite values at {int(bad.sum())} step(s), the first "
                                      f"at step {int(bad.argmax())}; expected finite numbers (a corrupt file?)")
        if key == "actions" and self.action_range is not None:
            low, high = self.action_range
            outside = ((array < low) | (array > high)).any(axis=1)
            if outside.any():
                t = int(outside.argmax())
                raise DemoFormatError(f"{where} at step {t} is {array[t].tolist()}; expected every action in the "
                                      f"declared range [{low:g}, {high:g}]")

    def has_annotations(self, name: str) -> bool:
        return "annotations" in self._group(name)

    def annotations(self, name: str) -> dict:
        """The demo's planning annotations: arrays, text lists and the group's attrs (object_names decoded)."""
        group = self._group(name)
        if "annotations" not in group:
            raise DemoFormatError(f"{self.path}: {name} has no annotations; "
                                  f"run `python -m vlaos_core annotate {self.path}`")
        ann = group["annotations"]
        out = {}
        for key in ANNOTATION_KEYS:
            if key not in ann:
                raise DemoFormatError(f"{self.path}: {ann.name}/{key} is missing")
            out[key] = list(ann[key].asstr()[()]) if key in ("language", "visual") else ann[key][()]
        out.update({key: ann.attrs[key] for key in ann.attrs})
        out["object_names"] = json.loads(out["object_names"])
        return out


def quat_to_axis_angle(quat: np.ndarray) -> np.ndarray:
    """[..., 4] quaternions (x, y, z, w: robosuite's order) -> [..., 3] axis-angle vectors, as robosuite's
    quat2axisangle (LIBERO's ee_states orientation); the identity gives zeros."""
    w = np.clip(quat[..., 3:], -1.0, 1.0)
    sine = np.sqrt(1.0 - w * w)
    scale = np.divide(2.0 * np.arccos(w), sine, out=np.zeros_like(sine), where=sine > 1e-8)
    return quat[..., :3] * scale


def demo_number(name: str) -> int:
    suffix = name[len("demo_"):]
    return int(suffix) if suffix.isdigit() else sys.maxsize


# ----------------------------------------------------------------------------- writing

def store(group: h5py.Group, key: str, array: np.ndarray) -> None:
    """One dataset; arrays over 16 KB are compressed (images chunked by frames, the unit a loader reads)."""
    if array.nbytes <= 1 << 14:
        group.create_dataset(key, data=array)
        return
    chunks = (min(len(array), 16),) + array.shape[1:] if array.ndim == 4 else True
    group.create_dataset(key, data=array, compression="gzip", compression_opts=4, chunks=chunks)


def write_demo(data: h5py.Group, name: str, demo: dict, task, seed: int) -> h5py.Group:
    group = data.create_group(name)
    for key in STEP_KEYS:
        store(group, key, demo[key])
    obs = group.create_group("obs")
    for key, array in demo["obs"].items():
        store(obs, key, array)
    group.attrs.update({"task": task.name, "language_instruction": task.instruction,
                        "task_spec": json.dumps(task.to_dict()), "seed": seed, "num_samples": len(demo["actions"])})
    return group
