"""The reference policies (blind, oracle, pixel): what each reads, the oracle's privileged state from the demos'
simulator states and from the evaluator's environments, the same Policy and evaluator path as the VLAs, the
train CLI and `bench learn --references`, and their errors."""
import csv
import json
import shutil
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from vlaos_core.bench import learn, learn_config
from vlaos_core.data.collect import collect
from vlaos_core.data.dataset import DatasetConfig, DatasetError
from vlaos_core.data.privileged import privileged_vector, state_names, state_width
from vlaos_core.evaluate.policy import Policy
from vlaos_core.evaluate.rollouts import evaluate
from vlaos_core.experiment.profiles import get_profile
from vlaos_core.experiment.run_folder import load_run
from vlaos_core.experiment.runner import run_spec
from vlaos_core.model.reference import ReferenceConfig, ReferencePolicy
from vlaos_core.model.vla import VLAConfig
from vlaos_core.sim import EnvConfig, get_suite, make_env
from vlaos_core.spec import ConfigError, prompt
from vlaos_core.train import cli as train_cli
from vlaos_core.train.build import build_run

sys.path.insert(0, str(Path(__file__).parent))
from test_demos import write_libero_file  # noqa: E402

TASKS = [t.name for t in get_suite("goal")[:2]]


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("reference") / "goal.hdf5"
    collect("goal", 1, path, config=EnvConfig(image_size=32), tasks=TASKS, progress=False, annotate=False)
    return path


def built(demo_file, paradigm, tmp_path, reference_head="mlp", **data):
    cfg = VLAConfig(paradigm=paradigm, image_size=32, chunk=4, reference_head=reference_head)
    return build_run(str(demo_file), cfg, DatasetConfig(action_key="abs_actions", **data), tmp_path)


def test_state_layout_and_vector():
    names = state_names(TASKS)
    assert names[:2] == ("blue cube/pos", "bowl/pos") and names[-1] == "drawer_open"
    env = make_env(TASKS[0], EnvConfig(image_size=32))
    env.reset(seed=3)
    vector = privileged_vector(env.privileged(), names + ("no such prop/pos",))
    assert vector.shape == (state_width(names) + 3,) == (3 * (len(names) - 1) + 1 + 3,)
    red = names.index("red cube/pos")
    np.testing.assert_allclose(vector[3 * red:3 * red + 3], env.object_pos("red cube"), atol=1e-6)
    assert vector[-3:].tolist() == [0.0, 0.0, 0.0]   # a prop this scene lacks reads 0
    env.close()


def test_oracle_dataset_replays_the_demo_states(demo_file, tmp_path):
    run = built(demo_file, "oracle", tmp_path)
    dataset, model = run.dataset, run.model
    assert run.data_cfg.privileged and model.cfg.state_names == dataset.state_names
    batch = dataset.get_batch([0, len(dataset) - 1])
    assert batch["privileged"].shape == (2, 1, state_width(dataset.state_names))
    # the first sample's vector is the first demo's initial scene, as the env gives it at that seed
    with h5py.File(demo_file) as f:
        seed = int(f["data/demo_0"].attrs["seed"])
    env = make_env(TASKS[0], EnvConfig(image_size=32))
    env.reset(seed=seed)
    np.testing.assert_allclose(batch["privileged"][0, 0].numpy(),
                               privileged_vector(env.privileged(), dataset.state_names), atol=1e-5)
    env.close()
    assert (model.state_low < model.state_high).any() and model.cfg.state_dim == batch["privileged"].shape[-1]


def test_oracle_refuses_a_demo_file_without_states(demo_file, tmp_path):
    bare = tmp_path / "no_states.hdf5"
    with h5py.File(demo_file) as src, h5py.File(bare, "w") as dst:
        src.copy("data", dst)
        del dst["data/demo_0/states"]
    with pytest.raises(ValueError, match="demo_0/states is missing"):
        built(bare, "oracle", tmp_path / "run")
    libero = write_libero_file(tmp_path / "libero.hdf5", T=8, size=32, instruction="put the bowl on the plate",
                               task_file="libero_goal/put_the_bowl_on_the_plate.bddl")
    with pytest.raises(DatasetError, match="LIBERO file; privileged=True"):   # its states are not the kit's
        build_run(str(libero), VLAConfig(paradigm="oracle", image_size=32, chunk=4), DatasetConfig(), tmp_path / "l")
    assert build_run(str(libero), VLAConfig(paradigm="blind", image_size=32, chunk=4), DatasetConfig(),
                     tmp_path / "b").model.cfg.action_dim == 7   # the blind reads what every file has


def test_blind_never_reads_an_image(demo_file, tmp_path):
    run = built(demo_file, "blind", tmp_path)
    batch = run.dataset.get_batch([0, 1, 2])
    del batch["images"]
    out = run.model(batch)
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and run.model.predict_chunk(batch).shape == (3, 4, 5)
    policy = Policy(run.model, run.tokenizer, run.dataset.stats, action_key="abs_actions")
    assert policy.needs_images is False   # the evaluator renders nothing for it
    seen = []
    predict = run.model.predict_chunk
    run.model.predict_chunk = lambda b, **kw: seen.append(sorted(b)) or predict(b)
    results = evaluate(policy, TASKS[:1], 1, n_envs=1, config=EnvConfig(image_size=32), max_steps=8, progress=False)
    assert results[0].length == 8 and seen and all("images" not in keys for keys in seen)


def test_pixel_reads_each_camera_and_its_gradient_reaches_the_convs(demo_file, tmp_path):
    run = built(demo_file, "pixel", tmp_path)
    batch = run.dataset.get_batch([0, 1])
    run.model(batch)["loss"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in run.model.encoders.parameters())
    changed = {**batch, "images": batch["images"].clone()}
    changed["images"][:, :, 1] = 1.0 - changed["images"][:, :, 1]   # the wrist camera only
    assert not torch.allclose(run.model.predict_chunk(batch), run.model.predict_chunk(changed))


def test_the_action_head_variant_reads_each_input_as_a_token_and_its_gradient_reaches_the_convs(demo_file, tmp_path):
    run = built(demo_file, "pixel", tmp_path, reference_head="action_head")
    assert not hasattr(run.model, "mlp") and run.model.cfg.head_layers == 4   # A-S's decoder layers
    assert len(run.model.tokens) == 1 + 2                                   # the task, then each camera
    batch = run.dataset.get_batch([0, 1])
    run.model(batch)["loss"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in run.model.encoders.parameters())
    run.model.eval()
    changed = {**batch, "images": batch["images"].clone()}
    changed["images"][:, :, 0] = 1.0 - changed["images"][:, :, 0]
    chunk = run.model.predict_chunk(batch)
    assert chunk.shape == (2, 4, run.dataset.action_dim) and not torch.allclose(chunk, run.model.predict_chunk(changed))
    assert ReferenceConfig.from_dict(run.model.cfg.to_dict()) == run.model.cfg
    assert "head" not in built(demo_file, "pixel", tmp_path / "mlp").model.cfg.to_dict()   # the MLP's dict as before
    with pytest.raises(ConfigError, match=r"VLAConfig.reference_head='action_head': expected 'mlp' for paradigm 'A'"):
        VLAConfig(paradigm="A", reference_head="action_head").validate()


def test_oracle_in_closed_loop_reads_the_bound_environments(demo_file, tmp_path):
    run = built(demo_file, "oracle", tmp_path)
    policy = Policy(run.model, run.tokenizer, run.dataset.stats, action_key="abs_actions")
    seen = []
    predict = run.model.predict_chunk
    run.model.predict_chunk = lambda b, **kw: seen.append(b["privileged"].clone()) or predict(b)
    results = evaluate(policy, TASKS, 1, n_envs=2, config=EnvConfig(image_size=32), max_steps=4, progress=False)
    assert [r.length for r in results] == [4, 4]
    for row, task in enumerate(TASKS):   # the wave's first request: each row its own env's initial state (seed 0)
        env = make_env(task, EnvConfig(image_size=32))
        env.reset(seed=0)
        np.testing.assert_allclose(seen[0][row, 0].numpy(), privileged_vector(env.privileged(), policy.state_names),
                                   atol=1e-5)
        env.close()
    with pytest.raises(ConfigError, match="bind_envs"):   # outside evaluate() it has no state to read
        Policy(run.model, run.tokenizer, run.dataset.stats).select_action(
            make_env(TASKS[0], EnvConfig(image_size=32)).reset(seed=0).observation, "put the red cube in the bowl")


def test_an_unknown_instruction_is_refused(demo_file, tmp_path):
    run = built(demo_file, "blind", tmp_path)
    batch = run.dataset.get_batch([0])
    ids = torch.tensor([run.tokenizer.encode(prompt("put the bowl"), bos=True, eos=False)])
    with pytest.raises(ValueError, match="not among the 2 it was trained on"):
        run.model.predict_chunk({**batch, "text_ids": ids, "text_mask": torch.ones_like(ids, dtype=torch.bool)})


def test_train_cli_trains_and_reloads_a_reference(demo_file, tmp_path, capsys):
    (tmp_path / "old" / "data").mkdir(parents=True)
    data = tmp_path / "old" / "data" / demo_file.name
    shutil.copy(demo_file, data)
    common = ["--data", str(data), "--paradigm", "oracle", "--chunk", "2", "--steps", "4", "--batch-size", "4",
              "--warmup-steps", "1", "--log-every", "2", "--no-progress", "--out", str(tmp_path / "old" / "oracle")]
    assert train_cli.main(common) == 0
    capsys.readouterr()
    (tmp_path / "old").rename(tmp_path / "moved")   # the folder with its data, moved whole
    run = load_run(tmp_path / "moved" / "oracle")
    assert len(run.dataset()) > 0 and Path(run.data_files[0]).resolve() == (tmp_path / "moved" / "data" /
                                                                           demo_file.name).resolve()
    assert isinstance(run.model, ReferencePolicy) and run.model_cfg.paradigm == "oracle"
    assert ReferenceConfig.from_dict(run.model_cfg.to_dict()) == run.model_cfg
    assert torch.equal(run.model.state_low, torch.load(tmp_path / "moved" / "oracle" / "checkpoint.pt",
                                                       weights_only=False)["model"]["state_low"])


@pytest.mark.parametrize("overrides, field", [
    (dict(paradigm="A"), "paradigm"), (dict(instructions=()), "instructions"), (dict(state_dim=3), "state_dim"),
    (dict(paradigm="oracle", state_dim=3, n_hist=2), "n_hist"), (dict(hidden=0), "hidden"),
])
def test_config_errors_name_the_field(overrides, field):
    cfg = {"instructions": ("pick up a",), **overrides}
    with pytest.raises(ConfigError, match=rf"ReferenceConfig\.{field}="):
        ReferenceConfig(**cfg).validate()


def test_bench_learn_references_train_evaluate_and_land_in_the_ablation(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(learn_config, "REFERENCE_STEPS", 6)
    args = ["--suite", "goal", "--tasks", "1", "--demos-per-task", "2", "--image-size", "32", "--evals", "2",
            "--episodes", "2", "--eval-max-steps", "8", "--n-envs", "2", "--probe-steps", "2", "--budget-min", "0.02",
            "--root", str(tmp_path), "--out", str(tmp_path / "out"), "--json",
            "--config", '{"name": "A-S", "batch_size": 4}', "--references"]
    assert learn.main(args) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    names = [c["name"] for c in report["configs"]]
    assert names == ["A-S", "blind reference", "oracle reference", "pixel reference"]
    steps = {c["name"]: c["steps"] for c in report["configs"]}
    assert steps["blind reference"] == steps["oracle reference"] == 6
    ablation = {r["config"]: r for r in csv.DictReader((tmp_path / "out" / "ablation.csv").open())}
    assert list(ablation) == names and ablation["oracle reference"]["note"].startswith("reference:")
    assert all(ablation[n]["final_success"].endswith("/2") for n in names)


@pytest.mark.parametrize("value, message", [("blind,nosuch", "unknown reference(s) ['nosuch']"), (",", "subset of")])
def test_bench_learn_refuses_an_unknown_reference(value, message, tmp_path, capsys):
    args = ["--suite", "goal", "--root", str(tmp_path), "--out", str(tmp_path / "out"), "--references", value]
    assert learn.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --references") and message in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("paradigm", ["blind", "oracle"])
def test_the_harness_runs_a_reference_spec_to_a_record(paradigm, tmp_path):
    profile = get_profile("smoke")
    record = run_spec(profile.spec("goal", paradigm), profile, root=tmp_path, progress=False)
    assert [t.episodes for t in record.tasks] == [1, 1] and record.latency_ms > 0 and record.planning_ms == 0.0
    model = record.resolved_config["model"]
    assert model["paradigm"] == paradigm and len(model["instructions"]) == 2
    assert bool(model["state_names"]) == (paradigm == "oracle")
    assert record.resolved_config["data"]["privileged"] == (paradigm == "oracle")
