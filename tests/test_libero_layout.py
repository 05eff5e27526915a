"""A LIBERO-layout file (and one with robomimic's key names) trains end to end: shapes (7-D actions, 7-D
proprio, views, image size) come from the file through the real train CLI, the trained model predicts 7-D
chunks, and planning heads, which need annotations a LIBERO file does not carry, are refused by name."""
import json
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from vlaos_core.data.dataset import DatasetConfig, DemoDataset, NormStats, proprio_vector
from vlaos_core.data.demos import ROBOMIMIC_OBS, DemoFile
from vlaos_core.evaluate.policy import Policy
from vlaos_core.model.tokenizer import Tokenizer
from vlaos_core.model.vla import VLAConfig, build_vla
from vlaos_core.train import cli as train_cli
from vlaos_core.train.trainer import CHECKPOINT, load_weights

sys.path.insert(0, str(Path(__file__).parent))
from test_demos import write_libero_file  # noqa: E402

T, SIZE, IMAGE_SIZE, CHUNK = 12, 128, 32, 4
INSTRUCTION = "put the black bowl on the plate"
TINY_VLM = json.dumps({"n_layers": 2, "d_model": 32, "n_heads": 2, "n_kv_heads": 1, "mlp_hidden": 64,
                       "vit_dim": 32, "vit_layers": 1, "conv_dim": 32})


@pytest.fixture(scope="module")
def libero_file(tmp_path_factory):
    torch.set_num_threads(1)
    return write_libero_file(tmp_path_factory.mktemp("libero") / "libero_spatial_demo.hdf5", T=T, size=SIZE,
                             instruction=INSTRUCTION, task_file="libero_spatial/put_the_black_bowl_on_the_plate.bddl",
                             follow_ee=True)


def common_args(path):
    return ["--data", str(path), "--vlm", TINY_VLM, "--chunk", str(CHUNK), "--image-size", str(IMAGE_SIZE),
            "--steps", "4", "--batch-size", "4", "--warmup-steps", "1", "--log-every", "2", "--no-progress"]


def test_paradigm_a_trains_on_a_libero_file_and_predicts_7d_chunks(libero_file, tmp_path, capsys):
    out = tmp_path / "a"
    assert train_cli.main([*common_args(libero_file), "--out", str(out)]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["step"] == 4
    config = json.loads((out / "config.json").read_text())
    assert (config["model"]["action_dim"], config["model"]["proprio_dim"]) == (7, 7)   # from the file, not 5
    assert (config["model"]["image_size"], config["model"]["n_views"]) == (IMAGE_SIZE, 2)
    stats = NormStats.from_dict(json.loads((out / "norm_stats.json").read_text()))
    assert len(stats.action_low) == 7 and len(stats.proprio_low) == 7

    # The trained model, loaded back from the run folder alone.
    tokenizer = Tokenizer.load(out / "tokenizer.json")
    model = build_vla(VLAConfig.from_dict(config["model"]), tokenizer)
    load_weights(model, out / CHECKPOINT)
    model.eval()
    dataset = DemoDataset(str(libero_file), DatasetConfig.from_dict(config["data"]), tokenizer, stats=stats)
    assert (dataset.action_dim, dataset.proprio_dim, dataset.image_size) == (7, 7, IMAGE_SIZE)
    batch = dataset.get_batch([0, T - 1, T])
    inputs = {k: batch[k] for k in ("images", "proprio", "text_ids", "text_mask")}
    chunk = model.predict_chunk(inputs)
    assert chunk.shape == (3, CHUNK, 7) and torch.isfinite(chunk).all()

    # Proprio is ee_states (6) plus the gripper opening, normalised: the rule the dataset docstring states.
    with DemoFile(libero_file) as demos:
        obs = demos.demo("demo_1")["obs"]
    raw = proprio_vector(obs["ee_states"], obs["gripper_states"])
    np.testing.assert_allclose(dataset.proprio[T:2 * T], stats.normalize_proprio(raw), atol=1e-6)

    # Closed-loop inputs built from raw LIBERO observations give the chunk the training batch gives.
    frames = dataset.images[T].transpose(0, 2, 3, 1)   # step 0 of demo_1 at the model's size, [V, H, W, 3]
    observation = {"agentview_rgb": frames[None, 0], "eye_in_hand_rgb": frames[None, 1],
                   "ee_states": obs["ee_states"][:1], "gripper_states": obs["gripper_states"][:1]}
    actions = Policy(model, tokenizer, stats)(observation, [INSTRUCTION])
    expected = stats.unnormalize_actions(chunk[2:].clamp(-1, 1).numpy())
    assert actions.shape == (1, CHUNK, 7)
    np.testing.assert_allclose(actions, expected, atol=1e-5)


@pytest.mark.parametrize("plan, annotation", [("L", "language"), ("V", "visual"), ("IF", "foresight_index")])
def test_a_planning_head_on_a_libero_file_is_refused_naming_the_missing_annotation(libero_file, tmp_path, capsys,
                                                                                   plan, annotation):
    out = tmp_path / "planned"
    assert train_cli.main([*common_args(libero_file), "--out", str(out), "--paradigm", "I-I", "--plan", plan]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1
    assert f"plan {plan!r} needs data/demo_0/annotations/{annotation}" in err
    assert "a LIBERO file carries none" in err and "train paradigm A or DP" in err
    assert not (out / CHECKPOINT).exists()


def write_robomimic_file(path, T=T, size=SIZE):
    """test_demos' LIBERO file under robomimic's key names (its own datasets, robosuite-collected: frames rotated
    by 180 degrees), with no instruction (only env_args names the task) and the orientation as a quaternion (x,
    y, z, w): a quarter turn about z in the first half of each demo, the identity after."""
    write_libero_file(path, T=T, size=size, follow_ee=True)
    with h5py.File(path, "r+") as f:
        data = f["data"]
        del data.attrs["problem_info"], data.attrs["bddl_file_name"], data.attrs["env_name"]
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1})
        for demo in data.values():
            obs = demo["obs"]
            for libero, robomimic in ROBOMIMIC_OBS.items():
                obs.move(libero[4:], robomimic[4:])
            quat = np.tile([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)], (T, 1))
            quat[T // 2:] = [0.0, 0.0, 0.0, 1.0]
            obs["robot0_eef_pos"], obs["robot0_eef_quat"] = obs["ee_states"][:, :3], quat
            for key in ("ee_states", "ee_pos", "ee_ori"):
                del obs[key]
    return path


def test_a_robomimic_layout_file_reads_as_liberos_and_trains_a(tmp_path, capsys):
    path = write_robomimic_file(tmp_path / "lift_image.hdf5")
    with DemoFile(path) as demos:
        assert demos.layout == "robomimic" and demos.instruction("demo_0") == "Lift" == demos.task("demo_0")
        obs = demos.demo("demo_0")["obs"]
    assert obs["ee_states"].shape == (T, 6)
    np.testing.assert_allclose(obs["ee_states"][0, 3:], [0, 0, np.pi / 2], atol=1e-6)
    np.testing.assert_allclose(obs["ee_states"][-1, 3:], [0, 0, 0], atol=1e-6)
    with h5py.File(path) as f:   # frames come back upright, as LIBERO's
        np.testing.assert_array_equal(obs["agentview_rgb"][0], f["data/demo_0/obs/agentview_image"][0][::-1, ::-1])
    out = tmp_path / "a"
    assert train_cli.main([*common_args(path), "--out", str(out)]) == 0
    config = json.loads((out / "config.json").read_text())
    assert (config["model"]["action_dim"], config["model"]["proprio_dim"], config["model"]["n_views"]) == (7, 7, 2)
    capsys.readouterr()
