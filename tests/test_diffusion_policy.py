"""The Diffusion Policy baseline: overfitting, padding, DDIM determinism, size next to VLA-OS-A-S, closed loop
through Policy and the evaluator, the train CLI with --paradigm DP, config errors."""
import json
import sys
from pathlib import Path

import pytest
import torch

from vlaos_core.data.dataset import NormStats
from vlaos_core.evaluate.policy import Policy
from vlaos_core.evaluate.rollouts import evaluate
from vlaos_core.model.diffusion_policy import DiffusionPolicy, DPConfig
from vlaos_core.model.samples import inference_inputs, sample_tokenizer, synthetic_batch
from vlaos_core.model.vla import VLAConfig, build_vla
from vlaos_core.sim import EnvConfig, get_suite, make_env
from vlaos_core.spec import ConfigError
from vlaos_core.train import cli as train_cli

sys.path.insert(0, str(Path(__file__).parent))
from test_dataset import write_demo_file  # noqa: E402

TINY = dict(chunk=4, image_size=16, width=32, layers=2, heads=2, channels=(16, 32), keypoints=8, dropout=0.0)


@pytest.fixture(scope="module")
def tokenizer():
    torch.set_num_threads(1)
    return sample_tokenizer()


def tiny_model(tokenizer, seed=0, **overrides) -> DiffusionPolicy:
    torch.manual_seed(seed)
    return DiffusionPolicy(DPConfig(**{**TINY, **overrides}), tokenizer)


def loss_at_seed(model, batch, seed=123, draws=8) -> float:
    """The mean loss over `draws` fixed (step, noise, crop) draws, so two calls are comparable."""
    state = torch.get_rng_state()
    torch.manual_seed(seed)
    with torch.no_grad():
        value = sum(model(batch)["loss"].item() for _ in range(draws)) / draws
    torch.set_rng_state(state)
    return value


def test_overfits_one_small_batch_tenfold(tokenizer):
    model = tiny_model(tokenizer)
    # Two samples, each repeated 8 times, so every step sees several diffusion steps per sample.
    batch = {k: v.repeat(8, *[1] * (v.dim() - 1)) for k, v in synthetic_batch(model.cfg, tokenizer, 2).items()}
    before, steps = loss_at_seed(model, batch), 300
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    for step in range(1, steps + 1):
        out = model(batch)
        assert set(out) == {"loss", "action"}
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        sched.step()
        if step % 25 == 0 and loss_at_seed(model, batch) <= before / 10:
            break
    assert loss_at_seed(model, batch) <= before / 10, (before, loss_at_seed(model, batch), step)


def test_padded_steps_do_not_count(tokenizer):
    model = tiny_model(tokenizer).eval()
    batch = synthetic_batch(model.cfg, tokenizer, 2)
    batch["action_is_pad"] = torch.tensor([[False, False, True, True], [False, False, False, False]])
    padded_changed = {**batch, "actions": batch["actions"].clone()}
    padded_changed["actions"][0, 2:] = 0.9
    valid_changed = {**batch, "actions": batch["actions"].clone()}
    valid_changed["actions"][0, 1] = 0.9
    reference = loss_at_seed(model, batch, draws=1)
    assert loss_at_seed(model, padded_changed, draws=1) == pytest.approx(reference, rel=1e-6)
    assert abs(loss_at_seed(model, valid_changed, draws=1) - reference) > 1e-4


def test_predict_chunk_shape_and_determinism(tokenizer):
    model = tiny_model(tokenizer, dropout=0.1).eval()
    obs = inference_inputs(synthetic_batch(model.cfg, tokenizer, 3))
    torch.manual_seed(7)
    first = model.predict_chunk(obs)
    torch.manual_seed(7)
    again = model.predict_chunk(obs)
    torch.manual_seed(8)
    other = model.predict_chunk(obs)
    assert first.shape == (3, 4, 5) and first.abs().max() <= 1.0   # DDIM's last step is the clipped clean chunk
    assert torch.equal(first, again)
    assert (first - other).abs().max() > 1e-4                        # it does start from fresh noise
    noise = torch.randn(3, 4, 5)
    assert torch.equal(model.predict_chunk(obs, noise=noise), model.predict_chunk(obs, noise=noise))


def test_every_word_of_the_instruction_conditions_the_chunk_and_padding_does_not(tokenizer):
    model = tiny_model(tokenizer).eval()
    obs = inference_inputs(synthetic_batch(model.cfg, tokenizer, 2))
    noise = torch.randn(2, 4, 5)
    first = model.predict_chunk(obs, noise=noise)
    other_word = dict(obs, text_ids=obs["text_ids"].clone())
    other_word["text_ids"][:, 5] = (other_word["text_ids"][:, 5] + 1) % tokenizer.vocab_size   # one word differs
    assert (model.predict_chunk(other_word, noise=noise) - first).abs().max() > 1e-4
    padded = dict(obs, text_ids=torch.cat([obs["text_ids"], obs["text_ids"][:, :3]], dim=1),
                  text_mask=torch.cat([obs["text_mask"], torch.zeros_like(obs["text_mask"][:, :3])], dim=1))
    assert torch.allclose(model.predict_chunk(padded, noise=noise), first, atol=1e-5)   # padding is hidden
    too_long = dict(obs, text_ids=obs["text_ids"].repeat(1, 4), text_mask=obs["text_mask"].repeat(1, 4))
    with pytest.raises(ValueError, match=r"a prompt of \d+ tokens; expected at most DPConfig.max_prompt=48"):
        model.predict_chunk(too_long)


def test_parameter_count_matches_vla_os_a_s(tokenizer):
    torch.manual_seed(0)
    dp = build_vla(VLAConfig(paradigm="DP"), tokenizer)
    a_s = build_vla(VLAConfig(paradigm="A"), tokenizer)
    assert isinstance(dp, DiffusionPolicy) and dp.cfg.paradigm == "DP" and dp.cfg.chunk == a_s.cfg.chunk
    n_dp, n_a = (sum(p.numel() for p in m.parameters()) for m in (dp, a_s))
    assert 1 / 1.5 < n_dp / n_a < 1.5, (n_dp, n_a)


def test_policy_drives_the_simulator(tokenizer):
    model = tiny_model(tokenizer, image_size=32)
    stats = NormStats(action_low=[-1.0] * 5, action_high=[1.0] * 5, proprio_low=[-1.0] * 5, proprio_high=[1.0] * 5)
    predict, calls = model.predict_chunk, []
    model.predict_chunk = lambda batch: calls.append(batch["images"].shape) or predict(batch)
    task = get_suite("spatial")[0]
    results = evaluate(Policy(model, tokenizer, stats), [task], 1, n_envs=1, config=EnvConfig(image_size=32),
                       max_steps=10, progress=False)
    assert len(results) == 1 and results[0].task == task.name and results[0].length == 10
    assert calls == [(1, 1, 2, 3, 32, 32)] * 3   # 10 steps from chunks of 4
    env = make_env(task, EnvConfig(image_size=32))   # one env, LeRobot-style, as `eval` records its GIF
    policy = Policy(model, tokenizer, stats)
    assert policy.select_action(env.reset(seed=0).observation, task.instruction).shape == (5,)


def test_train_cli_trains_the_baseline(tmp_path, capsys):
    data = write_demo_file(tmp_path / "suite.hdf5", length=8, annotate=False)
    common = ["--data", str(data), "--paradigm", "DP", "--chunk", "2", "--steps", "4", "--batch-size", "4",
              "--warmup-steps", "1", "--log-every", "2", "--no-progress"]
    assert train_cli.main([*common, "--out", str(tmp_path / "dp")]) == 0
    summary = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert summary["step"] == 4 and {"loss", "action"} <= summary["metrics"].keys()
    model = json.loads((tmp_path / "dp" / "config.json").read_text())["model"]
    assert model["paradigm"] == "DP" and model["chunk"] == 2 and model["image_size"] == 16
    assert DPConfig.from_dict(model) == DPConfig(chunk=2, image_size=16)
    assert train_cli.main([*common, "--out", str(tmp_path / "bad"), "--plan", "L"]) == 2
    assert "VLAConfig.plans=('L',)" in capsys.readouterr().err


@pytest.mark.parametrize("overrides, field", [
    (dict(paradigm="A"), "paradigm"),
    (dict(chunk=0), "chunk"),
    (dict(width=30), "width"),
    (dict(channels=(24, 32)), "channels"),
    (dict(channels=32), "channels"),
    (dict(crop=0.0), "crop"),
    (dict(inference_steps=200), "inference_steps"),
    (dict(dropout=1.0), "dropout"),
])
def test_config_errors_name_the_field(overrides, field):
    with pytest.raises(ConfigError, match=rf"DPConfig\.{field}="):
        DPConfig(**overrides).validate()


def test_config_round_trip_and_unknown_keys():
    cfg = DPConfig(chunk=4, channels=(16, 32))
    assert DPConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ConfigError, match="widht"):
        DPConfig.from_dict({"widht": 64})
