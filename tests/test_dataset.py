"""DemoDataset: items in the batch layout, history and chunk padding, q01/q99 normalisation, plan targets, errors.

The demo files are small synthetic ones written here in the demo-file layout (h5py + the annotator's own
writer), with values that encode (demo, step) so every slice can be checked exactly.
"""
import dataclasses
import json

import h5py
import numpy as np
import pytest
import torch

from vlaos_core.data.annotate import write_annotations
from vlaos_core.data.dataset import (
    DatasetConfig,
    DatasetError,
    DemoDataset,
    NormStats,
    collate,
    observation_batch,
    shift_frames,
    text_corpus,
)
from vlaos_core.data.replay import TaskBatches, replay_buffer, task_samples
from vlaos_core.data.visual_plan import draw_visual_plan, format_visual_plan, parse_visual_plan
from vlaos_core.model.tokenizer import Tokenizer

IMAGE, P, K = 16, 4, 3


def pixel_code(demo: int, step: int) -> int:
    return (step * 7 + demo * 31) % 251


def write_demo_file(path, tasks=("suite/a", "suite/b"), demos_per_task=2, length=10, annotate=True):
    """A demo file in the kit's layout: frame (d, t) is filled with pixel_code(d, t) (eye_in_hand with 255 minus it);
    action dim 0 is the step, dim 1 the demo, dim 4 the gripper (-1 open / +1 closed); ee_states encode t."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs.update({"format": "vlaos-kit/1", "env_args": json.dumps({"image_size": IMAGE}), "suite": "suite",
                           "tasks": json.dumps(list(tasks)), "seed": 0, "num_demos": len(tasks) * demos_per_task,
                           "total": len(tasks) * demos_per_task * length,
                           "problem_info": json.dumps({"language_instruction": "pick up a"})})
        for d in range(len(tasks) * demos_per_task):
            task = tasks[d // demos_per_task]
            t = np.arange(length)
            g = data.create_group(f"demo_{d}")
            actions = np.stack([t, np.full(length, d), np.sin(t), np.cos(d + t), np.where(t < 5, -1, 1)], 1)
            g["actions"] = actions.astype(np.float32)
            g["abs_actions"] = (actions * 0.1).astype(np.float32)
            g["states"] = np.zeros((length, 6))
            g["dones"] = (t == length - 1).astype(np.uint8)
            g["rewards"] = (t == length - 1).astype(np.float32)
            g["subtask_index"] = (t >= length // 2).astype(np.int32)
            codes = np.array([pixel_code(d, s) for s in t], dtype=np.uint8)
            g["obs/agentview_rgb"] = np.broadcast_to(codes[:, None, None, None], (length, IMAGE, IMAGE, 3)).copy()
            g["obs/eye_in_hand_rgb"] = 255 - g["obs/agentview_rgb"][()]
            ee = np.stack([t * 0.01, np.full(length, d * 0.01), 0.1 + 0.001 * t, 0.05 * t], 1).astype(np.float32)
            g["obs/ee_states"], g["obs/ee_pos"], g["obs/ee_ori"] = ee, ee[:, :3], ee[:, 3:]
            g["obs/gripper_states"] = np.stack([0.04 - 0.004 * t, 0.04 - 0.004 * t], 1).astype(np.float32)
            g.attrs.update({"task": task, "language_instruction": f"pick up {task[-1]}", "seed": d,
                            "task_spec": "{}", "num_samples": length})
            if annotate:
                plans = [{"bboxes": {"cube": (s % (P * P), P * P - 1)}, "flow": [s % (P * P)], "affordance": [d]}
                         for s in t]
                write_annotations(g, {
                    "language": [f"TASK: pick up {task[-1]}. MOVE: move left {s}" for s in t],
                    "visual": [format_visual_plan(p) for p in plans],
                    "foresight_index": np.minimum(t + K, length - 1).astype(np.int32),
                    "bboxes_px": np.zeros((length, 1, 4), np.float32), "flow_px": np.zeros((length, 16, 2), np.float32),
                    "affordance_mask": np.zeros((length, P, P), np.uint8),
                    "attrs": {"P": P, "image_size": IMAGE, "K": K, "object_names": json.dumps(["cube"]), "seed": 0}})
    return path


@pytest.fixture(scope="module")
def demo_path(tmp_path_factory):
    return write_demo_file(tmp_path_factory.mktemp("demos") / "suite.hdf5")


@pytest.fixture(scope="module")
def tokenizer(demo_path):
    texts, grid = text_corpus(demo_path)
    return Tokenizer.fit(texts, loc_grid=grid)


def test_items_have_contract_shapes_history_and_chunk_padding(demo_path, tokenizer):
    ds = DemoDataset(demo_path, DatasetConfig(chunk=4, n_hist=3), tokenizer)
    assert len(ds) == 4 * 10 and ds.num_demos == 4 and ds.tasks == ["suite/a", "suite/b"]
    item = ds[0]
    assert item["images"].shape == (3, 2, 3, IMAGE, IMAGE) and item["images"].dtype == torch.float32
    assert item["proprio"].shape == (3, 5) and item["actions"].shape == (4, 5)
    assert item["text_ids"].dtype == torch.long and item["text_mask"].dtype == torch.bool
    assert tokenizer.decode(item["text_ids"][item["text_mask"]].tolist()) \
        == "what action should the robot take to pick up a?"

    def codes(images):  # [n_hist, V, 3, H, W] -> the (demo, step) code of each history frame's first view
        return (images[:, 0, 0, 0, 0] * 255).round().long().tolist()

    # demo 1 occupies samples 10..19; its step 1 has history (0, 0, 1): the first frame repeats.
    assert codes(ds[11]["images"]) == [pixel_code(1, 0), pixel_code(1, 0), pixel_code(1, 1)]
    assert codes(ds[15]["images"]) == [pixel_code(1, 3), pixel_code(1, 4), pixel_code(1, 5)]
    assert torch.allclose(ds[15]["images"][:, 1], 1 - ds[15]["images"][:, 0])  # eye_in_hand is 255 - agentview
    # demo 1 step 8: chunk steps 8, 9 are real, then two pads repeating the last action.
    last = ds[18]
    assert last["action_is_pad"].tolist() == [False, False, True, True]
    assert torch.equal(last["actions"][2], last["actions"][1]) and torch.equal(last["actions"][3], last["actions"][1])
    steps = ds.unnormalize_actions(last["actions"])[:2, 0]
    assert torch.allclose(steps, torch.tensor([8.0, 9.0]), atol=1e-4)
    assert torch.equal(collate([ds[i] for i in (3, 18, 7)])["actions"], ds.get_batch([3, 18, 7])["actions"])


def test_normalisation_maps_q01_q99_to_unit_range_and_round_trips(demo_path, tokenizer):
    ds = DemoDataset(demo_path, DatasetConfig(chunk=1), tokenizer)
    raw = np.concatenate([np.asarray(h5py.File(demo_path)["data"][f"demo_{d}/actions"]) for d in range(4)])
    low, high = np.quantile(raw, 0.01, axis=0), np.quantile(raw, 0.99, axis=0)
    assert np.allclose(ds.stats.action_low, low) and np.allclose(ds.stats.action_high, high)
    normed = ds.actions
    assert normed.min() >= -1 and normed.max() <= 1
    assert np.allclose(ds.unnormalize_actions(normed), np.clip(raw, low, high), atol=1e-5)
    # torch and numpy agree, and stats survive a JSON round trip
    stats = NormStats.from_dict(json.loads(json.dumps(ds.stats.to_dict())))
    assert torch.allclose(stats.unnormalize_actions(torch.from_numpy(normed)),
                          torch.from_numpy(ds.unnormalize_actions(normed)))
    # a constant dimension maps to 0 and back to its value (no division by a zero range)
    const = NormStats([1.0, 2.0], [1.0, 4.0], [0.0], [1.0])
    assert np.allclose(const.normalize_actions(np.array([[1.0, 3.0]])), [[0.0, 0.0]])
    assert np.allclose(const.unnormalize_actions(np.array([[0.0, 0.0]])), [[1.0, 3.0]])
    with pytest.raises(DatasetError, match="last dimension is 3, expected 2"):
        const.normalize_actions(np.zeros((1, 3)))
    # given stats are used as they are (an evaluation set normalised like its training set)
    other = DemoDataset(demo_path, DatasetConfig(chunk=1, tasks=("suite/b",)), tokenizer, stats=ds.stats)
    assert other.stats is ds.stats and np.allclose(other.actions, ds.actions[20:])


def test_plan_targets_come_from_the_annotations(demo_path, tokenizer):
    cfg = DatasetConfig(chunk=2, plans=("L", "V", "IF"), visual_plan_image=True)
    ds = DemoDataset(demo_path, cfg, tokenizer)
    batch = ds.get_batch([12, 19])  # demo 1, steps 2 and 9
    with h5py.File(demo_path) as f:
        ann = f["data/demo_1/annotations"]
        language, visual = ann["language"].asstr()[()], ann["visual"].asstr()[()]
    ids = batch["lang_ids"][0][batch["lang_mask"][0]].tolist()
    assert ids[0] == tokenizer.bos_id and ids[-1] == tokenizer.eos_id
    assert tokenizer.decode(ids[1:-1]) == language[2].lower()
    ids = batch["visual_ids"][1][batch["visual_mask"][1]].tolist()
    assert tokenizer.decode(ids[1:-1]) == visual[9].lower()
    goal_codes = (batch["goal_image"][:, 0, 0, 0] * 255).round().long().tolist()
    assert goal_codes == [pixel_code(1, 2 + K), pixel_code(1, 9)]  # K ahead, clipped at the episode end
    expected = draw_visual_plan(parse_visual_plan(visual[2], P), IMAGE, P).transpose(2, 0, 1) / 255.0
    assert batch["visual_plan_image"].shape == (2, 3, IMAGE, IMAGE)
    assert np.allclose(batch["visual_plan_image"][0].numpy(), expected)


def test_missing_annotations_fail_at_construction_naming_the_plan_and_the_fix(tmp_path, tokenizer):
    bare = write_demo_file(tmp_path / "bare.hdf5", annotate=False)
    DemoDataset(bare, DatasetConfig(), tokenizer)  # action-only training needs no annotations
    with pytest.raises(DatasetError) as error:
        DemoDataset(bare, DatasetConfig(plans=("V",)), tokenizer)
    message = str(error.value)
    assert "plan 'V' needs data/demo_0/annotations/visual" in message
    assert f"python -m vlaos_core annotate {bare}" in message


def test_bad_configs_name_the_field(demo_path, tokenizer):
    cases = [(DatasetConfig(plans=("L", "X")), "plans contains \\['X'\\]"),
             (DatasetConfig(action_key="delta"), "action_key='delta'"),
             (DatasetConfig(data_fraction=0.0), "data_fraction=0.0"),
             (DatasetConfig(visual_plan_image=True), r"plans must include a spatial plan \(\['V'\]\)"),
             (DatasetConfig(tasks=("suite/zzz",)),
              "tasks \\['suite/zzz'\\] are not in .* available: \\['suite/a', 'suite/b'\\]"),
             (DatasetConfig(views=("agentview", "wrist")), "obs has no \\['wrist_rgb'\\]")]
    for cfg, message in cases:
        with pytest.raises(DatasetError, match=message):
            DemoDataset(demo_path, cfg, tokenizer)
    with pytest.raises(DatasetError, match="not found"):
        DemoDataset(demo_path.with_name("absent.hdf5"), DatasetConfig(), tokenizer)


def test_task_subset_data_fraction_and_resizing(tmp_path, tokenizer):
    path = write_demo_file(tmp_path / "many.hdf5", demos_per_task=6, length=4, annotate=False)
    half = [DemoDataset(path, DatasetConfig(data_fraction=0.5, seed=s), tokenizer) for s in (0, 0, 1)]
    assert half[0].num_demos == 6 and half[0].demo_task.count("suite/a") == 3  # half of each task
    demo_ids = [(h.actions[h.demo_start, 1]).tolist() for h in half]  # action dim 1 encodes the demo index
    assert demo_ids[0] == demo_ids[1] and demo_ids[0] != demo_ids[2]  # deterministic per seed
    one = DemoDataset(path, DatasetConfig(tasks=("suite/b",), image_size=8), tokenizer)
    assert one.tasks == ["suite/b"] and one[0]["images"].shape[-2:] == (8, 8)
    assert DemoDataset(path, DatasetConfig(tasks=("b",)), tokenizer).tasks == ["suite/b"]   # the name alone
    assert one.instructions == {"suite/b": "pick up b"}


def test_observation_batch_matches_training_items(demo_path, tokenizer):
    ds = DemoDataset(demo_path, DatasetConfig(chunk=2), tokenizer)
    with h5py.File(demo_path) as f:
        obs = {k: f[f"data/demo_2/obs/{k}"][4][None] for k in ("agentview_rgb", "eye_in_hand_rgb", "ee_states",
                                                               "gripper_states")}
    live = observation_batch(obs, ["pick up b"], tokenizer, ds.stats)
    item = ds.get_batch([24])  # demo 2, step 4
    for key in ("images", "proprio", "text_ids", "text_mask"):
        assert torch.allclose(live[key].to(item[key].dtype), item[key]), key
    with pytest.raises(DatasetError, match="observation keys \\['ee_states'\\] are missing"):
        observation_batch({k: v for k, v in obs.items() if k != "ee_states"}, ["pick up b"], tokenizer, ds.stats)


def test_a_real_collected_and_annotated_file_gives_consistent_batches(tmp_path):
    """One scripted demo from the real simulator, annotated by the real annotator, through every plan."""
    from vlaos_core.data.annotate import AnnotationConfig
    from vlaos_core.data.collect import collect
    from vlaos_core.sim import EnvConfig, get_suite

    task = get_suite("spatial")[0]
    path = tmp_path / "real.hdf5"
    collect("spatial", 1, path, config=EnvConfig(image_size=32), tasks=[task.name], progress=False,
            annotation_config=AnnotationConfig(P=8, K=4))
    texts, grid = text_corpus(path)
    assert grid == 8
    cfg = DatasetConfig(chunk=8, n_hist=2, plans=("L", "V", "IF"), visual_plan_image=True)
    ds = DemoDataset(path, cfg, Tokenizer.fit(texts, loc_grid=grid))
    with h5py.File(path) as f:
        demo = f["data/demo_0"]
        raw_actions, frames = demo["actions"][()], demo["obs/agentview_rgb"][()]
        foresight = demo["annotations/foresight_index"][()]
    assert len(ds) == len(raw_actions) and ds.instructions == {task.name: task.instruction}
    batch = ds.get_batch(np.arange(len(ds)))
    assert batch["images"].shape == (len(ds), 2, 2, 3, 32, 32)
    assert torch.equal(batch["images"][:, -1, 0], torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255)
    assert torch.equal(batch["goal_image"], torch.from_numpy(frames[foresight]).permute(0, 3, 1, 2).float() / 255)
    low, high = np.asarray(ds.stats.action_low), np.asarray(ds.stats.action_high)
    first = ds.unnormalize_actions(batch["actions"][:, 0].numpy())
    assert np.allclose(first, np.clip(raw_actions, low, high), atol=1e-5)
    assert batch["action_is_pad"][-1].tolist() == [False] + [True] * 7
    assert batch["visual_plan_image"].amax() == 1.0 and batch["lang_mask"].sum(1).min() > 2


def test_point_clouds_are_recorded_with_the_demos_and_batched_and_a_file_without_them_is_refused_by_name(tmp_path):
    from vlaos_core.data.collect import collect, collect_settings
    from vlaos_core.sim import EnvConfig, get_suite

    task = get_suite("spatial")[0]
    path = tmp_path / "points.hdf5"
    collect("spatial", 1, path, config=EnvConfig(image_size=32, point_cloud=64), tasks=[task.name], progress=False,
            annotate=False)
    ds = DemoDataset(path, DatasetConfig(point_cloud=True), Tokenizer.fit(text_corpus(path)[0], loc_grid=16))
    batch = ds.get_batch([0, len(ds) - 1])
    assert batch["points"].shape == (2, 1, 64, 6) and batch["points"].dtype == torch.float32
    with h5py.File(path) as f:
        stored = f["data/demo_0/obs/point_cloud"][()]
    assert stored.shape == (len(ds), 64, 6) and torch.equal(batch["points"][0, 0], torch.from_numpy(stored[0]))
    assert (stored[..., 2] > -0.01).all() and (0 <= stored[..., 3:]).all() and (stored[..., 3:] <= 1).all()
    plain = tmp_path / "plain.hdf5"
    # a task by its name within the suite, as eval --tasks takes it
    collect("spatial", 1, plain, config=EnvConfig(image_size=32), tasks=[task.name.split("/")[1]], progress=False,
            annotate=False)
    with pytest.raises(DatasetError, match=r"demo_0 has no obs/point_cloud.*collect --point-cloud N"):
        DemoDataset(plain, DatasetConfig(point_cloud=True), Tokenizer.fit(text_corpus(plain)[0], loc_grid=16))
    # files collected before the field existed keep matching: a config without points has no point_cloud key
    assert "point_cloud" not in collect_settings("spatial", [task], EnvConfig(), 0, 1, 1e-4, 0.0, None)["env"]


# ---------------------------------------------------------------- random-shift augmentation

def test_shift_frames_is_an_edge_padded_translation():
    frames = torch.randint(0, 256, (3, 2, 3, 12, 12), dtype=torch.uint8)
    shifts = torch.tensor([[2, -3], [0, 0], [-4, 5]])
    out = shift_frames(frames, shifts)
    for i, (dy, dx) in enumerate(shifts.tolist()):
        padded = np.pad(frames[i].numpy(), [(0, 0)] * 2 + [(4, 4), (5, 5)], mode="edge")
        expected = padded[..., 4 - dy:4 - dy + 12, 5 - dx:5 - dx + 12]   # out[y, x] = in[y - dy, x - dx]
        assert np.array_equal(out[i].numpy(), expected)
    assert out.dtype == torch.uint8


def cell_coded_dataset(demo_path, tokenizer, **cfg):
    """The fixture dataset with agentview frames whose every loc cell holds its own value (cell index + 1)."""
    ds = DemoDataset(demo_path, DatasetConfig(chunk=2, plans=("V", "IF"), **cfg), tokenizer)
    cell = IMAGE // P
    grid = (np.arange(P * P).reshape(P, P) + 1).repeat(cell, 0).repeat(cell, 1).astype(np.uint8)
    ds.images[:, 0] = grid[None, None]   # every frame, every channel; goal frames are a view into these
    return ds


def loc_cells(ids, first):
    return [i - first for i in ids.tolist() if first <= i < first + P * P]


def test_shift_moves_visual_plan_targets_and_goal_image_with_the_agentview(demo_path, tokenizer):
    ds = cell_coded_dataset(demo_path, tokenizer)
    cell, first = IMAGE // P, ds.loc_first
    steps = [0, 13, 27]
    plain = ds.get_batch(steps, shifts=torch.zeros(3, 2, 2, dtype=torch.long))
    assert all(torch.equal(plain[k], v) for k, v in ds.get_batch(steps).items())   # shift 0 changes nothing
    shifts = torch.tensor([[[-cell, -cell], [3, 1]], [[cell, 0], [0, 0]], [[0, 2 * cell], [-2, -2]]])
    moved = ds.get_batch(steps, shifts=shifts)
    for row in range(3):
        image = (moved["images"][row, 0, 0, 0] * 255).round().long()        # the shifted agentview, channel 0
        goal = (moved["goal_image"][row, 0] * 255).round().long()
        assert torch.equal(goal, image)   # goal frames of these cell-coded frames move exactly as the agentview
        dr, dc = (shifts[row, 0] // cell).tolist()
        before, after = loc_cells(plain["visual_ids"][row], first), loc_cells(moved["visual_ids"][row], first)
        assert len(before) == len(after) > 0
        for old, new in zip(before, after):
            row_old, col_old = divmod(old, P)
            expected = min(max(row_old + dr, 0), P - 1) * P + min(max(col_old + dc, 0), P - 1)
            assert new == expected
            unclipped = 0 <= row_old + dr < P and 0 <= col_old + dc < P
            if unclipped:   # the content of the token's old cell is now under the token's new cell
                r, c = divmod(new, P)
                assert image[r * cell + cell // 2, c * cell + cell // 2] == old + 1
    # the eye-in-hand view moved by its own shift, the agentview's targets did not follow it
    assert torch.equal(moved["images"][0, :, 1], shift_frames(plain["images"][0:1, :, 1], shifts[0:1, 1])[0])


def test_shift_within_a_cell_moves_loc_tokens_to_the_nearest_cell(demo_path, tokenizer):
    ds = cell_coded_dataset(demo_path, tokenizer)
    cell, first = IMAGE // P, ds.loc_first
    for d in range(-cell, cell + 1):
        moved = ds.get_batch([5], shifts=torch.tensor([[[d, -d], [0, 0]]]))
        plain = ds.get_batch([5])
        for old, new in zip(loc_cells(plain["visual_ids"][0], first), loc_cells(moved["visual_ids"][0], first)):
            (r0, c0), (r1, c1) = divmod(old, P), divmod(new, P)
            centre_moved = np.array([r0 * cell + cell / 2 + d, c0 * cell + cell / 2 - d])
            if 0 <= centre_moved.min() and centre_moved.max() < IMAGE:
                assert np.abs(np.array([r1, c1]) * cell + cell / 2 - centre_moved).max() <= cell / 2


def test_drawn_shifts_are_seeded_bounded_and_move_the_drawn_visual_plan(demo_path, tokenizer):
    ds = DemoDataset(demo_path, DatasetConfig(chunk=2, plans=("V",), visual_plan_image=True, shift=2), tokenizer)
    torch.manual_seed(0)
    a = ds.get_batch(list(range(16)))
    torch.manual_seed(0)
    b = ds.get_batch(list(range(16)))
    assert all(torch.equal(a[k], b[k]) for k in a)
    torch.manual_seed(0)
    drawn = torch.randint(-2, 3, (16, 2, 2))    # what get_batch drew
    assert torch.equal(a["images"], ds.get_batch(list(range(16)), shifts=drawn)["images"])
    plain = ds.get_batch(list(range(16)), shifts=torch.zeros(16, 2, 2, dtype=torch.long))
    expected = shift_frames((plain["visual_plan_image"] * 255).round().to(torch.uint8), drawn[:, 0])
    assert torch.equal((a["visual_plan_image"] * 255).round().to(torch.uint8), expected)
    with pytest.raises(DatasetError, match="shift=8"):
        DatasetConfig(shift=8, image_size=16).validate()
    with pytest.raises(DatasetError, match="shift=-1"):
        DatasetConfig(shift=-1).validate()


def test_proprio_dropout_zeroes_whole_samples_seeded_and_leaves_the_rest(demo_path, tokenizer):
    plain = DemoDataset(demo_path, DatasetConfig(chunk=2, n_hist=2), tokenizer)
    dropped = DemoDataset(demo_path, DatasetConfig(chunk=2, n_hist=2, proprio_dropout=0.5), tokenizer,
                          stats=plain.stats)
    indices = list(range(len(plain)))
    torch.manual_seed(3)
    a = dropped.get_batch(indices)
    torch.manual_seed(3)
    assert torch.equal(a["proprio"], dropped.get_batch(indices)["proprio"])        # seeded by torch's generator
    reference = plain.get_batch(indices)
    zero = (a["proprio"] == 0).flatten(1).all(1)
    assert 0 < zero.sum() < len(indices)                                         # about half of the samples
    assert torch.equal(a["proprio"][~zero], reference["proprio"][~zero])         # the others are untouched
    assert (reference["proprio"][zero] != 0).any()                               # the zeros are the dropout's
    assert torch.equal(a["images"], reference["images"]) and torch.equal(a["actions"], reference["actions"])
    with pytest.raises(DatasetError, match=r"proprio_dropout=1.5; expected a share of samples in \[0, 1\]"):
        DatasetConfig(proprio_dropout=1.5).validate()


def test_task_batches_join_each_batch_with_an_equal_batch_from_the_earlier_tasks_buffer(demo_path, tokenizer):
    cfg = DatasetConfig(plans=("L", "V"))
    memory = DemoDataset(demo_path, cfg, tokenizer)   # the whole suite, as continual.py passes
    samples = task_samples(memory, ["suite/b"])
    assert samples.tolist() == list(range(20, 40))   # task b: demos 2 and 3, 10 steps each
    buffer = replay_buffer(memory, ["suite/a"], per_task=3)
    assert buffer.tolist() == [0, 1, 2]   # the first three samples of task a: demo 0, steps 0-2
    mixed = TaskBatches(memory, samples, dataclasses.replace(cfg, tasks=("suite/b",)), buffer)
    assert len(mixed) == len(samples) and mixed.stats is memory.stats and mixed.cfg.tasks == ("suite/b",)
    torch.manual_seed(0)
    batch = mixed.get_batch([0, 1, 2, 3])
    assert all(len(v) == 8 for v in batch.values())
    codes = (batch["images"][:, 0, 0, 0, 0, 0] * 255).round().int().tolist()
    assert codes[:4] == [pixel_code(2, s) for s in range(4)]               # task b starts at demo 2
    assert set(codes[4:]) <= {pixel_code(0, s) for s in range(3)}          # replayed from the buffer only
    torch.manual_seed(0)
    assert torch.equal(mixed.get_batch([0, 1, 2, 3])["images"], batch["images"])   # drawn from torch's generator
    plain = TaskBatches(memory, samples, cfg).get_batch([0, 1, 2, 3])       # no buffer: the task's samples only
    assert torch.equal(plain["images"], batch["images"][:4])
    with pytest.raises(DatasetError, match="replay per_task=0"):
        replay_buffer(memory, ["suite/a"], per_task=0)
    with pytest.raises(DatasetError, match=r"missing \['suite/z'\]"):
        replay_buffer(memory, ["suite/z"], per_task=3)


def test_a_replayed_batch_is_the_one_datasets_own_so_its_token_tensors_share_one_width(demo_path, tokenizer):
    memory = DemoDataset(demo_path, DatasetConfig(plans=("L", "V")), tokenizer)
    mixed = TaskBatches(memory, task_samples(memory, ["suite/b"]), memory.cfg, replay_buffer(memory, ["suite/a"], 3))
    torch.manual_seed(0)
    batch = mixed.get_batch([0, 1])
    torch.manual_seed(0)
    drawn = np.array([0, 1, 2])[torch.randint(3, (2,)).numpy()]
    expected = memory.get_batch(np.concatenate([[20, 21], drawn]))
    for key in ("lang_ids", "lang_mask", "visual_ids", "visual_mask", "text_ids"):
        assert batch[key].shape[1] == expected[key].shape[1] and torch.equal(batch[key], expected[key]), key
