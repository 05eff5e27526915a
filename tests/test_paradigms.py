"""The four paradigms: composition rules, gradient isolation, plan dependence, overfitting, save/load, configs,
and the 3D action head (point tokens reach every paradigm's actions)."""
import copy

import numpy as np
import pytest
import torch

from vlaos_core.bench.model import VARIANTS
from vlaos_core.data.dataset import NormStats
from vlaos_core.evaluate.policy import Policy, targets_to_deltas
from vlaos_core.model.diffusion_policy import DiffusionPolicy
from vlaos_core.model.image_tokenizer import ImageTokenizer, ImageTokenizerConfig
from vlaos_core.model.planning_heads import ForesightHead, TokenPlanHead
from vlaos_core.model.point_encoder import POINT_TOKENS, PointEncoder
from vlaos_core.model.samples import inference_inputs, synthetic_batch
from vlaos_core.model.tokenizer import Tokenizer
from vlaos_core.model.vla import (
    HierarchicalVLA,
    IntegratedVLA,
    VLAConfig,
    build_vla,
    head_ratios,
    param_counts,
    trunk_state,
)
from vlaos_core.sim.env import ACTION_SCALE
from vlaos_core.spec import PARADIGM_PARTS, PLANS, REPRESENTATIONS, ConfigError

INSTRUCTION = "pick up the red cube"
LANGUAGE = "SUBTASK: pick up the red cube. MOVE: move left."
VISUAL = "VISUAL OBJECT BBOXES: red cube <loc_9><loc_18> VISUAL EE FLOW: <loc_3><loc_4> VISUAL AFFORDANCE: <loc_10>"
OTHER_LANGUAGE = "SUBTASK: stop. MOVE: stop."
OTHER_VISUAL = "VISUAL OBJECT BBOXES: red cube <loc_50><loc_63> VISUAL EE FLOW: <loc_60> VISUAL AFFORDANCE: <loc_55>"
TINY_VLM = dict(n_layers=2, d_model=32, n_heads=2, n_kv_heads=1, mlp_hidden=64, vit_dim=16, vit_layers=1,
                vit_heads=2, conv_dim=16, patch=8)
TEXTS = dict(instruction=INSTRUCTION, language=LANGUAGE, visual=VISUAL)
POINTS = 32   # points per cloud of the 3D models


@pytest.fixture(scope="module")
def tokenizer():
    torch.set_num_threads(1)
    return Tokenizer.fit([f"What action should the robot take to {INSTRUCTION}?", LANGUAGE, VISUAL,
                          OTHER_LANGUAGE, OTHER_VISUAL], loc_grid=8)


@pytest.fixture(scope="module")
def image_tokenizer():
    torch.manual_seed(0)
    return ImageTokenizer(ImageTokenizerConfig(image_size=32, latent=4, scales=(1, 2, 4), channels=16)).freeze()


def tiny_cfg(paradigm, plans=(), **overrides) -> VLAConfig:
    base = dict(paradigm=paradigm, plans=plans, image_size=32, loc_grid=8, head_dim=32, head_heads=2, chunk=4,
                dropout=0.0, bsc_max_flip=0.0, lang_max_len=24, visual_max_len=24, vlm=TINY_VLM)
    return VLAConfig(**{**base, **overrides})


def tiny_model(tokenizer, image_tokenizer, paradigm, plans=(), seed=0, **overrides):
    torch.manual_seed(seed)
    return build_vla(tiny_cfg(paradigm, plans, **overrides), tokenizer, image_tokenizer)


def batch_for(model, tokenizer, size=4, seed=0, **texts):
    return synthetic_batch(model.cfg, tokenizer, size, seed=seed, **{**TEXTS, **texts})


def variant_id(variant):
    paradigm, plans = variant
    return paradigm + ("/" + "+".join(plans) if plans else "")


@pytest.mark.parametrize("variant", VARIANTS, ids=variant_id)
def test_every_paradigm_and_representation_overfits_one_batch(variant, tokenizer, image_tokenizer):
    """Total loss falls >= 10x and the action loss >= 4x within 300 Adam steps (most need under 100)."""
    model = tiny_model(tokenizer, image_tokenizer, *variant)
    batch = batch_for(model, tokenizer, size=2)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=5e-3)
    first = {k: v.item() for k, v in model(batch).items()}
    assert set(first) == {"loss", "action"} | {{"L": "lang", "V": "visual", "IF": "foresight"}[p] for p in variant[1]}
    for _ in range(300):
        out = model(batch)
        if out["loss"].item() <= first["loss"] / 10 and out["action"].item() <= first["action"] / 4:
            break
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
    last = {k: v.item() for k, v in out.items()}
    assert last["loss"] <= first["loss"] / 10 and last["action"] <= first["action"] / 4, (first, last)


def test_hierarchical_action_loss_never_reaches_the_high_level_model(tokenizer, image_tokenizer):
    model = tiny_model(tokenizer, image_tokenizer, "H", ("L", "V", "IF"))
    out = model(batch_for(model, tokenizer))
    out["action"].backward()
    high = list(model.high.named_parameters())
    assert high and all(p.grad is None or not p.grad.any() for _, p in high), \
        [name for name, p in high if p.grad is not None and p.grad.any()]
    low_grads = [p.grad for p in model.low.parameters()]
    assert all(g is not None for g in low_grads) and any(g.any() for g in low_grads)


def count_head_calls(heads):
    calls = []
    for module in heads.modules():
        module.register_forward_hook(lambda *_: calls.append(1))
    return calls


def test_implicit_planning_runs_no_planning_head_at_inference(tokenizer, image_tokenizer):
    implicit = tiny_model(tokenizer, image_tokenizer, "I-I", ("L", "V", "IF")).eval()
    # Its own copy of the frozen image tokenizer, so the hooks on implicit's heads do not see explicit's calls.
    explicit = tiny_model(tokenizer, copy.deepcopy(image_tokenizer), "I-E", ("L", "V", "IF")).eval()
    implicit_calls, explicit_calls = count_head_calls(implicit.heads), count_head_calls(explicit.heads)
    obs = inference_inputs(batch_for(implicit, tokenizer, size=2))
    assert implicit.predict_chunk(obs).shape == (2, 4, 5)
    explicit.predict_chunk(obs)
    assert len(implicit_calls) == 0 and implicit.last_timing["planning_ms"] < explicit.last_timing["planning_ms"]
    assert len(explicit_calls) > 0                       # the hooks do see planning heads when they run
    implicit.train()
    implicit(batch_for(implicit, tokenizer, size=2))      # ... and I-I trains them
    assert len(implicit_calls) > 0


def plans_from(model, tokenizer, language, visual, goal_seed):
    batch = batch_for(model, tokenizer, size=2, language=language, visual=visual, seed=goal_seed)
    return {"L": (batch["lang_ids"], batch["lang_mask"]), "V": (batch["visual_ids"], batch["visual_mask"]),
            "IF": batch["goal_image"]}


@pytest.mark.parametrize("paradigm", ["I-E", "H"])
@pytest.mark.parametrize("changed", ["L", "V", "IF"])
def test_explicit_and_hierarchical_actions_depend_on_the_plan(paradigm, changed, tokenizer, image_tokenizer):
    model = tiny_model(tokenizer, image_tokenizer, paradigm, ("L", "V", "IF")).eval()
    obs = inference_inputs(batch_for(model, tokenizer, size=2))
    plans = plans_from(model, tokenizer, LANGUAGE, VISUAL, goal_seed=0)
    other = plans_from(model, tokenizer, OTHER_LANGUAGE, OTHER_VISUAL, goal_seed=1)
    changed_plans = {**plans, changed: other[changed]}
    same = model.predict_chunk(obs, plans=plans)
    assert torch.equal(same, model.predict_chunk(obs, plans=plans))
    assert not torch.allclose(same, model.predict_chunk(obs, plans=changed_plans), atol=1e-6)


def test_generated_plans_feed_the_actions(tokenizer, image_tokenizer):
    model = tiny_model(tokenizer, image_tokenizer, "H", ("L", "V", "IF")).eval()
    obs = inference_inputs(batch_for(model, tokenizer, size=2))
    actions = model.predict_chunk(obs)
    assert actions.shape == (2, 4, 5) and torch.isfinite(actions).all()
    ids, mask = model.last_plans["L"]
    assert ids.shape[0] == 2 and (ids[:, 0] == tokenizer.bos_id).all()
    assert model.last_plans["IF"].shape == (2, 3, 32, 32)
    assert set(model.last_timing) == {"backbone_ms", "planning_ms", "action_ms"}
    assert torch.equal(actions, model.predict_chunk(obs, plans=model.last_plans))


@pytest.mark.parametrize("variant", [("A", ()), ("I-E", ("L", "V", "IF")), ("H", ("L", "V", "IF"))], ids=variant_id)
def test_state_dict_round_trip_gives_identical_outputs(variant, tokenizer, image_tokenizer, tmp_path):
    model = tiny_model(tokenizer, image_tokenizer, *variant, seed=0).eval()
    batch = batch_for(model, tokenizer, size=2)
    torch.save(model.state_dict(), tmp_path / "model.pt")
    loaded = tiny_model(tokenizer, image_tokenizer, *variant, seed=1).eval()
    assert not torch.equal(model.predict_chunk(inference_inputs(batch)),
                           loaded.predict_chunk(inference_inputs(batch)))
    loaded.load_state_dict(torch.load(tmp_path / "model.pt", weights_only=True))
    assert torch.equal(model.predict_chunk(inference_inputs(batch)), loaded.predict_chunk(inference_inputs(batch)))
    assert torch.equal(model(batch)["loss"], loaded(batch)["loss"])


@pytest.mark.parametrize("variant", [("A", ()), ("I-E", ("V", "IF")), ("H", ("L", "V")), ("DP", ())], ids=variant_id)
def test_action_and_proprio_widths_come_from_the_config(variant, tokenizer, image_tokenizer):
    """Any widths (a LIBERO file's 7-D actions here, and a proprio width unlike it, so a swap shows): every
    paradigm trains on them and predicts chunks of that width; inputs of the kit's widths are refused by name."""
    model = tiny_model(tokenizer, image_tokenizer, *variant, action_dim=7, proprio_dim=6)
    batch = batch_for(model, tokenizer, size=2)
    assert batch["actions"].shape[-1] == 7 and batch["proprio"].shape[-1] == 6
    model(batch)["loss"].backward()
    assert model.eval().predict_chunk(inference_inputs(batch)).shape == (2, 4, 7)
    kit_widths = batch_for(tiny_model(tokenizer, image_tokenizer, *variant), tokenizer, size=2)
    with pytest.raises(ValueError, match="expected \\[B, n_hist=1, proprio_dim=6\\]"):
        model.predict_chunk(inference_inputs(kit_widths))


def test_from_integrated_copies_the_trunk_and_rejects_other_plans(tokenizer, image_tokenizer):
    integrated = tiny_model(tokenizer, image_tokenizer, "I-E", ("L", "V"), seed=0)
    hierarchical = tiny_model(tokenizer, image_tokenizer, "H", ("L", "V"), seed=1)
    hierarchical.from_integrated(integrated.state_dict())
    for name, value in hierarchical.high.state_dict().items():
        assert torch.equal(value, integrated.state_dict()[name]), name
    with pytest.raises(ConfigError, match="from_integrated"):
        tiny_model(tokenizer, image_tokenizer, "H", ("L",)).from_integrated(integrated.state_dict())


def test_param_counts_split_the_model_into_its_parts(tokenizer, image_tokenizer):
    for paradigm, plans in VARIANTS:
        model = tiny_model(tokenizer, image_tokenizer, paradigm, plans)
        counts = param_counts(model)
        parts = {k: v for k, v in counts.items() if k not in ("total", "frozen")}
        assert sum(parts.values()) == counts["total"] == sum(p.numel() for p in model.parameters() if p.requires_grad)
        assert ("lowlevel" in counts) == (paradigm == "H") and ("plan_foresight" in counts) == ("IF" in plans)
        assert counts["frozen"] == (sum(p.numel() for p in image_tokenizer.parameters()) if "IF" in plans else 0)
        assert set(head_ratios(counts)) == set(parts) - {"vlm"}
    assert isinstance(build_vla(tiny_cfg("H", ("V",)), tokenizer), HierarchicalVLA)
    assert isinstance(build_vla(tiny_cfg("I-I", ("L",)), tokenizer), IntegratedVLA)


def test_policy_protocol_and_select_action_queue(tokenizer, image_tokenizer):
    model = tiny_model(tokenizer, image_tokenizer, "I-E", ("L",), n_hist=2)
    stats = NormStats(action_low=[-0.1] * 5, action_high=[0.1] * 5, proprio_low=[-1.0] * 5, proprio_high=[1.0] * 5)
    policy = Policy(model, tokenizer, stats)
    rng = np.random.default_rng(0)

    def observation():
        return {"agentview_rgb": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                "eye_in_hand_rgb": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                "ee_states": rng.normal(size=4).astype(np.float32), "gripper_states": np.zeros(2, np.float32)}

    stacked = {k: np.stack([np.stack([observation()[k]] * 2)] * 3) for k in observation()}   # [n=3, h=2, ...]
    chunks = policy(stacked, [INSTRUCTION] * 3)
    assert chunks.shape == (3, 4, 5) and chunks.dtype == np.float32 and np.abs(chunks).max() <= 0.1 + 1e-6
    with pytest.raises(ConfigError, match="n_hist"):
        policy({k: v[:, 0] for k, v in stacked.items()}, [INSTRUCTION] * 3)
    predict, calls = model.predict_chunk, []
    model.predict_chunk = lambda batch: calls.append(batch["images"].shape) or predict(batch)
    actions = [policy.select_action(observation(), INSTRUCTION) for _ in range(6)]
    assert all(a.shape == (5,) for a in actions)
    assert calls == [(1, 2, 2, 3, 32, 32)] * 2   # 6 actions from 2 chunks of 4, each with a 2-step history
    with pytest.raises(ConfigError, match="views"):
        Policy(model, tokenizer, stats, views=("agentview",))
    # execute=k keeps the first k actions of each chunk, so the queue refills sooner
    short = Policy(model, tokenizer, stats, execute=2)
    assert np.array_equal(short(stacked, [INSTRUCTION] * 3), policy(stacked, [INSTRUCTION] * 3)[:, :2])
    with pytest.raises(ConfigError, match="execute=5"):
        Policy(model, tokenizer, stats, execute=5)
    with pytest.raises(ConfigError, match="action_key='joints'"):
        Policy(model, tokenizer, stats, action_key="joints")
    with pytest.raises(ConfigError, match="norm stats are for 7-D actions and 5-D proprio, the model for 5-D"):
        Policy(model, tokenizer, NormStats([-1.0] * 7, [1.0] * 7, [-1.0] * 5, [1.0] * 5))


def test_absolute_targets_become_the_deltas_that_reach_them():
    pose = np.array([[0.0, 0.1, 0.2, 0.0]])
    targets = np.array([[[0.02, 0.1, 0.2, 0.0, -1.0], [0.03, 0.05, 0.2, 0.3, 1.0], [0.2, 0.05, 0.2, 0.3, 1.0]]])
    deltas = targets_to_deltas(targets, pose)
    scale = ACTION_SCALE
    assert np.allclose(deltas[0, 0, :4], [0.02 / scale[0], 0, 0, 0])
    assert np.allclose(deltas[0, 1, :4], [0.01 / scale[0], -0.05 / scale[1], 0, 0.3 / scale[3]])
    assert deltas[0, 2, 0] == 1.0                      # a jump beyond one step's reach is clipped
    assert np.array_equal(deltas[..., 4], targets[..., 4])   # the gripper command passes through
    # following the deltas from the pose replays the targets (while no step is clipped)
    assert np.allclose(pose[0] + np.cumsum(deltas[0, :2, :4] * scale, axis=0), targets[0, :2, :4])


@pytest.mark.parametrize("overrides, field", [
    (dict(paradigm="X"), "paradigm"),
    (dict(paradigm="A", plans=("L",)), "plans"),
    (dict(paradigm="I-E", plans=()), "plans"),
    (dict(paradigm="H", plans=("L", "Q")), "plans"),
    (dict(paradigm="I-I", plans=("L", "L")), "plans"),
    (dict(image_size=60, loc_grid=16), "image_size"),
    (dict(size="XL"), "size"),
    (dict(chunk=0), "chunk"),
    (dict(action_dim=0), "action_dim"),
    (dict(proprio_dim=5.0), "proprio_dim"),
    (dict(action_loss="l2"), "action_loss"),
    (dict(head_dim=30, head_heads=4), "head_dim"),
    (dict(dropout=1.0), "dropout"),
    (dict(plan_weight=-1.0), "plan_weight"),
    (dict(action_keypoints=1, vlm={"keypoints": 8}), "action_keypoints"),
    (dict(action_keypoints=True), "action_keypoints"),
    (dict(paradigm="H", plans=("L",), action_keypoints=True, vlm={"keypoints": 8}), "action_keypoints"),
    (dict(paradigm="DP", action_keypoints=True, vlm={"keypoints": 8}), "action_keypoints"),
    (dict(paradigm="I-E", plans=("L",), action_head="mlp"), "action_head"),
    (dict(action_head="mlp", action_loss="flow"), "action_head"),
])
def test_config_errors_name_the_field(overrides, field):
    with pytest.raises(ConfigError, match=rf"VLAConfig\.{field}="):
        VLAConfig(**overrides).validate()


def test_config_round_trip_and_unknown_keys(tokenizer):
    cfg = VLAConfig(paradigm="H", plans="L+V+IF", size="B", chunk=4)
    assert cfg.plans == ("L", "V", "IF")
    assert VLAConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="paradigmm"):
        VLAConfig.from_dict({"paradigmm": "A"})
    with pytest.raises(ConfigError, match="image_tokenizer"):
        build_vla(tiny_cfg("I-I", ("IF",)), tokenizer)
    with pytest.raises(ConfigError, match="n_layer"):
        build_vla(tiny_cfg("A", vlm={"n_layer": 2}), tokenizer)


def test_point_tokens_are_one_per_centre_and_ignore_the_order_of_the_other_points():
    torch.manual_seed(0)
    encoder = PointEncoder(dim=16)
    cloud = torch.rand(2, 64, 6)
    tokens = encoder(cloud)
    assert tokens.shape == (2, POINT_TOKENS, 16)
    shuffled = torch.cat([cloud[:, :POINT_TOKENS], cloud[:, POINT_TOKENS:][:, torch.randperm(64 - POINT_TOKENS)]], 1)
    assert torch.allclose(encoder(shuffled), tokens, atol=1e-6)     # groups are sets: max-pooled
    moved = cloud.clone()
    moved[:, -1, :3] += 0.05                                        # one point moves 5 cm
    assert not torch.allclose(encoder(moved), tokens)
    with pytest.raises(ValueError, match=r"expected \[B, N, 6\].*N >= 16"):
        encoder(torch.rand(2, 8, 6))


@pytest.mark.parametrize("paradigm,plans", [("A", ()), ("I-E", ("L",)), ("H", ("V",))])
def test_every_paradigm_acts_on_the_points_and_trains_its_point_encoder(paradigm, plans, tokenizer, image_tokenizer):
    model = tiny_model(tokenizer, image_tokenizer, paradigm, plans, point_cloud=POINTS)
    batch = batch_for(model, tokenizer, size=2)
    assert batch["points"].shape == (2, 1, POINTS, 6)
    model(batch)["loss"].backward()
    encoder = getattr(model, "point_encoder", None) or model.low.point_encoder
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in encoder.parameters())
    assert "point_encoder" in param_counts(model)
    model.eval()
    obs = inference_inputs(batch)
    plans_given = {"L": (batch["lang_ids"], batch["lang_mask"])} if paradigm == "I-E" else None
    if paradigm == "H":
        plans_given = {"V": (batch["visual_ids"], batch["visual_mask"])}
    before = model.predict_chunk(obs, plans=plans_given) if plans_given else model.predict_chunk(obs)
    moved = {**obs, "points": obs["points"] + torch.tensor([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])}
    after = model.predict_chunk(moved, plans=plans_given) if plans_given else model.predict_chunk(moved)
    assert not torch.allclose(before, after)
    with pytest.raises(ValueError, match="without 'points'.*--point-cloud"):
        model.predict_chunk({k: v for k, v in obs.items() if k != "points"}, plans=plans_given)


def test_the_point_count_is_checked_and_left_out_of_rgb_configs():
    with pytest.raises(ConfigError, match=r"point_cloud=5: expected 0 \(RGB only\) or a number of points >= 16"):
        tiny_cfg("A", point_cloud=5).validate()
    with pytest.raises(ConfigError, match="point_cloud=64: expected 0 for paradigm 'DP'"):
        tiny_cfg("DP", point_cloud=64).validate()
    assert "point_cloud" not in VLAConfig().to_dict()   # RGB configs keep the keys of earlier runs
    assert VLAConfig.from_dict(VLAConfig(point_cloud=64).to_dict()).point_cloud == 64


def test_the_readout_head_reads_the_last_token_the_keypoints_and_the_proprio(tokenizer, image_tokenizer):
    model = tiny_model(tokenizer, image_tokenizer, "A", action_head="mlp", action_keypoints=True,
                       vlm={**TINY_VLM, "keypoints": 4})
    assert type(model.action_head).__name__ == "ReadoutHead" and "ActionHead" not in repr(model)
    batch = batch_for(model, tokenizer, size=2)
    model(batch)["loss"].backward()
    assert model.vlm.keypoint_encoder.convs[0].weight.grad.abs().sum() > 0             # through the keypoints
    assert model.vlm.decoder.embed_tokens.weight.grad.abs().sum() > 0                    # through the last token
    model.eval()
    obs = inference_inputs(batch)
    chunk = model.predict_chunk(obs)
    assert chunk.shape == (2, model.cfg.chunk, model.cfg.action_dim)
    moved = {**obs, "proprio": obs["proprio"] + 0.5}
    assert not torch.allclose(chunk, model.predict_chunk(moved))
    assert "action_head" not in VLAConfig().to_dict()   # the paper's head keeps earlier runs' configs and hashes


@pytest.mark.parametrize("paradigm,plans", [("A", ()), ("I-E", ("L",))])
def test_frame_keypoints_reach_the_actions_and_stay_out_of_the_trunk(paradigm, plans, tokenizer, image_tokenizer):
    model = tiny_model(tokenizer, image_tokenizer, paradigm, plans, action_keypoints=True,
                       vlm={**TINY_VLM, "keypoints": 4})
    batch = batch_for(model, tokenizer, size=2)
    assert model.observe(batch)[1].shape == (2, model.cfg.n_hist * model.cfg.n_views, model.cfg.head_dim)
    with torch.no_grad():   # the VLM's own keypoint token silenced: what reaches its encoder comes the new way
        model.vlm.keypoint_projector[0].weight.zero_()
    model(batch)["loss"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.frame_keypoints.parameters())
    assert model.vlm.keypoint_encoder.convs[0].weight.grad.abs().sum() > 0
    assert "frame_keypoints" in param_counts(model)
    # an action-side part: a pretrained trunk is loaded without it, and H's high level never gets it
    assert not any(k.startswith("frame_keypoints.") for k in trunk_state(model.state_dict()))
    model.eval()
    obs = inference_inputs(batch)
    plans_given = {"L": (batch["lang_ids"], batch["lang_mask"])} if plans else None
    before = model.predict_chunk(obs, plans=plans_given)
    with torch.no_grad():   # the keypoint tokens silenced, the VLM's view unchanged: the actions move
        for p in model.frame_keypoints.parameters():
            p.zero_()
    assert not torch.allclose(before, model.predict_chunk(obs, plans=plans_given))
    assert "action_keypoints" not in VLAConfig().to_dict()   # earlier runs' configs keep their keys and hashes
    given = VLAConfig(action_keypoints=True, vlm={"keypoints": 32})
    assert VLAConfig.from_dict(given.to_dict()).validate() == given


def test_direct_inputs_reach_every_action_token_and_need_the_keypoints(tokenizer, image_tokenizer):
    model = tiny_model(tokenizer, image_tokenizer, "A", action_keypoints=True, direct_inputs=True,
                       vlm={**TINY_VLM, "keypoints": 4})
    batch = batch_for(model, tokenizer, size=2)
    model(batch)["loss"].backward()
    assert model.action_head.direct_in.weight.grad.abs().sum() > 0
    model.eval()
    obs = inference_inputs(batch)
    before = model.predict_chunk(obs)
    with torch.no_grad():   # the attention path untouched: the direct read alone moves the actions
        model.action_head.direct_in.weight.zero_()
    assert not torch.allclose(before, model.predict_chunk(obs))
    with pytest.raises(ConfigError, match="direct_inputs=True: expected False unless action_keypoints is True"):
        tiny_cfg("A", direct_inputs=True).validate()
    assert "direct_inputs" not in VLAConfig().to_dict()


@pytest.mark.parametrize("paradigm", [k for k, p in PARADIGM_PARTS.items() if not p.reference])
def test_every_paradigm_is_built_from_its_registry_entry(paradigm, tokenizer, image_tokenizer):
    """build_vla composes what spec.PARADIGM_PARTS declares: a VLA has a VLM, its planning heads are the plan
    set's, an explicit action head reads each head's keys/values, a hierarchical one is a planner + a low level."""
    parts = PARADIGM_PARTS[paradigm]
    plans = PLANS if parts.planning else ()
    model = tiny_model(tokenizer, image_tokenizer, paradigm, plans)
    if not parts.vlm:
        assert isinstance(model, DiffusionPolicy)
        return
    trunk = model.high if parts.hierarchical else model
    assert isinstance(model, HierarchicalVLA if parts.hierarchical else IntegratedVLA)
    assert list(trunk.heads) == list(plans)
    assert all(isinstance(trunk.heads[p], ForesightHead if REPRESENTATIONS[p].image else TokenPlanHead)
               for p in plans)
    if not parts.hierarchical:
        assert len(model.action_head.context_dims) == 1 + (len(plans) if parts.explicit else 0)
    losses = model(batch_for(model, tokenizer))
    assert {REPRESENTATIONS[p].name for p in plans} <= set(losses)
