import numpy as np
import pytest
import torch

from vlaos_core.model.backbone import SIZES, VLM, VLMConfig, load_vlm, param_table, save_vlm, vlm_contexts
from vlaos_core.model.blocks import spatial_softmax
from vlaos_core.model.tokenizer import Tokenizer
from vlaos_core.train import pretrain as pretrain_module
from vlaos_core.train.pretrain import (
    CaptionSet,
    PretrainConfig,
    adapt_vocabulary,
    caption_loss,
    describe_frame,
    init_from_pretrained,
    pretrained_vlm,
    scene_captions,
)

VOCAB = 60
TINY = dict(image_size=32, patch=8, vit_dim=32, vit_layers=1, vit_heads=2, conv_dim=32, n_layers=2, d_model=64,
            n_heads=4, n_kv_heads=2, mlp_hidden=176, vocab_size=VOCAB)


def batch(b=2, n=2, length=7, image_size=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(b, n, 3, image_size, image_size, generator=g)
    ids = torch.randint(4, VOCAB, (b, length), generator=g)
    ids[:, 0] = 1  # BOS
    return images, ids, torch.ones(b, length, dtype=torch.bool)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    # The CI box has 2 cores shared by many processes; more threads only spin. Restored afterwards.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def vlm_s():
    torch.manual_seed(0)
    return VLM(VLMConfig.for_size("S", vocab_size=VOCAB)).eval()


def test_output_shapes_at_size_s(vlm_s):
    cfg = vlm_s.cfg
    images, ids, mask = batch(b=2, n=3, length=7)
    with torch.no_grad():
        out = vlm_s(images, ids, mask)
    t = 1 + 3 * cfg.tokens_per_image + 6
    assert out.image_tokens == 3 * 16 and out.mask.shape == (2, t) and out.mask.all()
    assert out.hidden.shape == (2, t, cfg.d_model)
    assert len(out.kv) == cfg.n_layers == 4
    for k, v in out.kv:
        assert k.shape == v.shape == (2, cfg.n_kv_heads, t, cfg.head_dim)
    assert vlm_s.kv_dim == cfg.n_kv_heads * cfg.head_dim == 64
    contexts = vlm_contexts(out)
    assert len(contexts) == cfg.n_layers and all(len(c) == 1 and c[0][2] is out.mask for c in contexts)
    assert vlm_s.lm_logits(out.hidden).shape == (2, t, VOCAB)


def test_keypoint_tokens_follow_each_image_and_place_what_they_see():
    torch.manual_seed(0)
    vlm = VLM(VLMConfig(**{**TINY, "keypoints": 4})).eval()
    images, ids, mask = batch(b=2, n=2, length=5, image_size=32)
    with torch.no_grad():
        out = vlm(images, ids, mask)
    assert vlm.cfg.tokens_per_image == 16 + 1 and out.image_tokens == 2 * 17
    # a keypoint is where its map's mass lies: a peak in the top-right corner reads (y, x) = (-1, +1)
    maps = torch.zeros(1, 2, 8, 8)
    maps[0, 0, 0, 7] = maps[0, 1, 4, 0] = 50.0
    np.testing.assert_allclose(spatial_softmax(maps)[0].numpy(), [[-1.0, 1.0], [1 / 7, -1.0]], atol=1e-4)
    # the token is the image's: changing the second image changes its own keypoint token's output
    changed = images.clone()
    changed[:, 1] = 1.0 - changed[:, 1]
    with torch.no_grad():
        other = vlm(changed, ids, mask).hidden
    first_image_end = 1 + 17
    assert torch.allclose(out.hidden[:, :first_image_end], other[:, :first_image_end], atol=1e-6)
    assert not torch.allclose(out.hidden[:, first_image_end + 16], other[:, first_image_end + 16])
    with pytest.raises(ValueError, match="VLMConfig.keypoints"):
        VLMConfig(**{**TINY, "keypoints": -1}).validate()


def test_parameter_counts_grow_like_qwen25():
    rows = param_table(vocab_size=1000)
    total = {size: n for size, part, n in rows if part == "total"}
    assert total["S"] < total["B"] < total["M"] < total["L"]
    assert 1e6 < total["S"] < 5e6  # a few M parameters: trainable on a CPU in minutes
    vision = {(size, part): n for size, part, n in rows if part.startswith("vision")}
    assert len({n for (s, p), n in vision.items() if p == "vision_vit"}) == 1  # same encoders for every size
    for size in SIZES:
        parts = sum(n for s, p, n in rows if s == size and p != "total")
        assert parts == total[size]


def test_later_text_tokens_never_change_earlier_keys_values(vlm_s):
    images, ids, mask = batch(length=8)
    changed = ids.clone()
    changed[:, 5] = (changed[:, 5] + 1 - 4) % (VOCAB - 4) + 4
    with torch.no_grad():
        a, b = vlm_s(images, ids, mask), vlm_s(images, changed, mask)
    pos = a.image_tokens + 5  # sequence position of text token 5
    for (ka, va), (kb, vb) in zip(a.kv, b.kv):
        torch.testing.assert_close(ka[:, :, :pos], kb[:, :, :pos])
        torch.testing.assert_close(va[:, :, :pos], vb[:, :, :pos])
    assert not torch.allclose(a.kv[-1][0][:, :, pos:], b.kv[-1][0][:, :, pos:])


def test_prefix_attention_lets_image_tokens_read_the_instruction_and_captions_stay_causal():
    torch.manual_seed(0)
    prefix = VLM(VLMConfig(**TINY, prefix_attention=True)).eval()
    images, ids, mask = batch(length=6, image_size=32)
    changed = ids.clone()
    changed[:, 3] = (changed[:, 3] + 1 - 4) % (VOCAB - 4) + 4   # another instruction word
    with torch.no_grad():
        a, b = prefix(images, ids, mask), prefix(images, changed, mask)
        c, d = prefix(images, ids, mask, causal=True), prefix(images, changed, mask, causal=True)
    images_end = 1 + a.image_tokens
    assert not torch.allclose(a.kv[-1][0][:, :, 1:images_end], b.kv[-1][0][:, :, 1:images_end])   # they see it
    torch.testing.assert_close(c.kv[-1][0][:, :, :images_end], d.kv[-1][0][:, :, :images_end])   # causal: not
    assert "prefix_attention" not in VLMConfig(**TINY).to_dict()   # the default keeps earlier configs' dicts
    with pytest.raises(ValueError, match="prefix_attention"):
        VLMConfig(**TINY, prefix_attention=True, decoder="hf").validate()


def test_a_vlm_without_patches_reads_each_image_as_its_keypoint_token():
    torch.manual_seed(0)
    vlm = VLM(VLMConfig(**TINY, keypoints=4, patches=False)).eval()
    assert not hasattr(vlm, "vit") and vlm.cfg.tokens_per_image == 1
    images, ids, mask = batch(n=3, length=5, image_size=32)
    out = vlm(images, ids, mask)
    assert out.image_tokens == 3 and out.keypoints.shape == (2, 3, 8)
    assert out.hidden.shape == (2, 1 + 3 + 4, TINY["d_model"])
    with pytest.raises(ValueError, match="patches"):
        VLMConfig(**TINY, patches=False).validate()   # no keypoints: an image would have no token


def test_images_come_after_bos_and_views_are_distinguishable(vlm_s):
    images, ids, mask = batch(n=2)
    second_changed = images.clone()
    second_changed[:, 1] = torch.rand_like(second_changed[:, 1])
    same_views = images[:, :1].repeat(1, 2, 1, 1, 1)
    with torch.no_grad():
        a, b, same = vlm_s(images, ids, mask), vlm_s(second_changed, ids, mask), vlm_s(same_views, ids, mask)
    first_image_end = 1 + 16
    torch.testing.assert_close(a.hidden[:, :first_image_end], b.hidden[:, :first_image_end])
    assert not torch.allclose(a.hidden[:, first_image_end:], b.hidden[:, first_image_end:])
    # Two identical frames in two view slots still give different tokens (per-image embedding).
    assert not torch.allclose(same.kv[0][1][:, :, 1:17], same.kv[0][1][:, :, 17:33])


def test_padding_does_not_change_real_tokens(vlm_s):
    images, ids, mask = batch(b=2, length=6)
    padded_ids = torch.cat([ids, torch.zeros(2, 5, dtype=torch.long)], dim=1)
    padded_mask = torch.cat([mask, torch.zeros(2, 5, dtype=torch.bool)], dim=1)
    padded_ids[1, 3:], padded_mask[1, 3:] = 0, False  # second row: a shorter text inside the same batch
    with torch.no_grad():
        full = vlm_s(images, ids, mask)
        padded = vlm_s(images, padded_ids, padded_mask)
        short = vlm_s(images[1:], ids[1:, :3], mask[1:, :3])
    t = full.hidden.shape[1]
    assert padded.mask[0].sum() == t and not padded.mask[0, t:].any()
    torch.testing.assert_close(padded.hidden[0, :t], full.hidden[0], atol=1e-5, rtol=1e-5)
    for (kp, vp), (kf, vf) in zip(padded.kv, full.kv):
        torch.testing.assert_close(kp[0, :, :t], kf[0], atol=1e-5, rtol=1e-5)
    t_short = short.hidden.shape[1]
    torch.testing.assert_close(padded.hidden[1, :t_short], short.hidden[0], atol=1e-5, rtol=1e-5)


def test_overfits_a_tiny_caption_batch_through_both_encoders():
    torch.manual_seed(0)
    vlm = VLM(VLMConfig(**TINY))
    images, ids, mask = batch(b=4, n=1, length=12, image_size=32, seed=1)
    opt = torch.optim.AdamW(vlm.parameters(), lr=3e-3)

    first = caption_loss(vlm, images, ids, mask)
    first.backward()
    for part in (vlm.vit, vlm.conv, vlm.projector):  # the ensemble and projector are really in the graph
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())
    for _ in range(120):
        opt.step()
        opt.zero_grad()
        loss = caption_loss(vlm, images, ids, mask)
        loss.backward()
    assert loss.item() < first.item() / 10
    # Every caption's first word follows the same BOS: only the image can tell which caption it is.
    with torch.no_grad():
        out = vlm(images, ids[:, :1], mask[:, :1])
    assert torch.equal(vlm.lm_logits(out.hidden[:, -1]).argmax(-1), ids[:, 1])


def test_save_load_gives_identical_outputs(vlm_s, tmp_path):
    images, ids, mask = batch()
    path = tmp_path / "vlm.pt"
    save_vlm(vlm_s, path, note="kept")
    loaded, saved = load_vlm(path)
    loaded.eval()
    assert saved["note"] == "kept" and loaded.cfg == vlm_s.cfg
    assert [p.name for p in tmp_path.iterdir()] == ["vlm.pt"]
    with torch.no_grad():
        a, b = vlm_s(images, ids, mask), loaded(images, ids, mask)
    assert torch.equal(a.hidden, b.hidden)
    assert all(torch.equal(x[0], y[0]) and torch.equal(x[1], y[1]) for x, y in zip(a.kv, b.kv))


def test_bad_inputs_and_configs_name_what_was_expected(vlm_s):
    images, ids, mask = batch()
    with pytest.raises(ValueError, match=r"images: expected float images \[B, N, 3, 64, 64\]"):
        vlm_s(images[..., :32, :32], ids, mask)
    with pytest.raises(ValueError, match="N <= 8"):
        vlm_s(torch.rand(2, 9, 3, 64, 64), ids, mask)
    with pytest.raises(ValueError, match="tokenizer.vocab_size"):
        vlm_s(images, ids + VOCAB, mask)
    with pytest.raises(ValueError, match="text_mask: expected bool"):
        vlm_s(images, ids, mask.long())
    with pytest.raises(ValueError, match=r"n_kv_heads = 3: expected a divisor of n_heads \(4\)"):
        VLM(VLMConfig(n_kv_heads=3))
    with pytest.raises(ValueError, match="image_size = 60: expected a multiple of patch"):
        VLM(VLMConfig(image_size=60))
    with pytest.raises(ValueError, match="size must be one of"):
        VLMConfig.for_size("XL")
    assert VLMConfig.from_dict(VLMConfig.for_size("M").to_dict()) == VLMConfig.for_size("M")


def test_hugging_face_decoder_gives_the_same_interface():
    pytest.importorskip("transformers", reason="transformers is optional: pip install transformers")
    torch.manual_seed(0)
    vlm = VLM(VLMConfig(**TINY, decoder="hf", hf_config={"model_type": "llama", "num_hidden_layers": 3})).eval()
    assert vlm.cfg.n_layers == 3  # the HF config's own value wins and is reflected in cfg
    images, ids, mask = batch(n=2, image_size=32)
    changed = ids.clone()
    changed[:, 4] = 5 if ids[0, 4] != 5 else 6
    with torch.no_grad():
        a, b = vlm(images, ids, mask), vlm(images, changed, mask)
    t = 1 + 2 * 16 + 6
    assert len(a.kv) == 3 and a.hidden.shape == (2, t, 64)
    assert all(k.shape == (2, 2, t, 16) for k, _ in a.kv)
    pos = a.image_tokens + 4
    torch.testing.assert_close(a.kv[-1][0][:, :, :pos], b.kv[-1][0][:, :, :pos])
    assert vlm.lm_logits(a.hidden).shape == (2, t, VOCAB)


CAUSAL_LM_TYPES = ("llama", "mistral", "qwen2", "qwen3", "gemma", "phi3", "gpt2", "gpt_neox", "opt")


@pytest.mark.parametrize("model_type", CAUSAL_LM_TYPES)
def test_any_causal_lm_type_builds_offline_and_gives_its_own_cache_shape(model_type):
    transformers = pytest.importorskip("transformers", reason="transformers is optional: pip install transformers")
    if model_type not in transformers.CONFIG_MAPPING:
        pytest.skip(f"transformers {transformers.__version__} has no {model_type}")
    torch.manual_seed(0)
    vlm = VLM(VLMConfig(**TINY, decoder="hf", hf_config={"model_type": model_type})).eval()
    images, ids, mask = batch(n=2, image_size=32)
    changed = ids.clone()
    changed[:, 4] = 5 if ids[0, 4] != 5 else 6
    with torch.no_grad():
        a, b = vlm(images, ids, mask), vlm(images, changed, mask)
    t = 1 + 2 * 16 + 6                                                # BOS, two images, the other 6 ids
    kv_heads, head_dim = a.kv[0][0].shape[1], a.kv[0][0].shape[3]
    assert len(a.kv) == 2 and vlm.kv_dim == kv_heads * head_dim          # what the heads are built for
    assert all(k.shape == v.shape == (2, kv_heads, t, head_dim) for k, v in a.kv)
    assert kv_heads == (4 if model_type in ("gpt2", "gpt_neox", "opt") else 2)   # MHA ignores n_kv_heads
    pos = a.image_tokens + 4                                          # causal: the change is invisible before it
    torch.testing.assert_close(a.kv[-1][0][:, :, :pos], b.kv[-1][0][:, :, :pos])
    assert vlm.lm_logits(a.hidden).shape == (2, t, VOCAB)


def test_a_vla_trains_on_a_multi_head_attention_lm():
    pytest.importorskip("transformers", reason="transformers is optional: pip install transformers")
    from vlaos_core.model.samples import synthetic_batch
    from vlaos_core.model.tokenizer import Tokenizer
    from vlaos_core.model.vla import VLAConfig, build_vla
    tokenizer = Tokenizer.fit(["What action should the robot take to pick up the cube?", "SUBTASK: pick."],
                              loc_grid=8)
    vlm = dict(n_layers=2, d_model=32, n_heads=2, n_kv_heads=1, mlp_hidden=64, vit_dim=16, vit_layers=1,
               vit_heads=2, conv_dim=16, patch=8, decoder="hf", hf_config={"model_type": "gpt2"})
    cfg = VLAConfig(paradigm="I-I", plans=("L",), image_size=32, loc_grid=8, head_dim=32, head_heads=2, chunk=4,
                    lang_max_len=24, vlm=vlm)
    model = build_vla(cfg, tokenizer)
    batch = synthetic_batch(model.cfg, tokenizer, 2, seed=0, instruction="pick up the cube",
                            language="SUBTASK: pick.", visual="")
    out = model(batch)
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and model.vlm.kv_dim == 2 * 16    # gpt2: 2 heads of 16, not 1 kv head


def test_the_users_hf_keys_win_and_bad_hf_configs_are_named():
    pytest.importorskip("transformers", reason="transformers is optional: pip install transformers")
    own = {"model_type": "gpt2", "n_embd": 48, "n_layer": 3, "n_head": 3, "n_positions": 512}
    vlm = VLM(VLMConfig(**TINY, decoder="hf", hf_config=own))
    hf = vlm.decoder.model.config
    assert (hf.n_embd, hf.n_layer, hf.n_head, hf.n_positions) == (48, 3, 3, 512)   # gpt2's own names, kept
    assert (vlm.cfg.d_model, vlm.cfg.n_layers, vlm.cfg.n_heads) == (48, 3, 3)        # and reflected in cfg
    phi3 = VLM(VLMConfig(**TINY, decoder="hf", hf_config={"model_type": "phi3"}))
    assert phi3.decoder.model.config.pad_token_id is None                  # its default 32000 is outside 60 ids
    with pytest.raises(ValueError, match=r"hf_config pad_token_id=32000 lies outside the vocabulary; expected an id "
                                         r"in 0\.\.59"):
        VLM(VLMConfig(**TINY, decoder="hf", hf_config={"model_type": "phi3", "pad_token_id": 32000}))
    with pytest.raises(ValueError, match="hf_config model_type='bert' is not a causal LM; expected a decoder-only"):
        VLM(VLMConfig(**TINY, decoder="hf", hf_config={"model_type": "bert"}))
    with pytest.raises(ValueError, match="hf_config model_type='nosuch' is not a model type transformers"):
        VLM(VLMConfig(**TINY, decoder="hf", hf_config={"model_type": "nosuch"}))


def test_missing_transformers_gives_install_hint():
    try:
        import transformers  # noqa: F401
        pytest.skip("transformers is installed; the missing-package message cannot be exercised")
    except ImportError:
        pass
    with pytest.raises(ImportError, match="pip install transformers to use decoder='hf'"):
        VLM(VLMConfig(**TINY, decoder="hf"))


def test_caption_words_and_loc_tokens_match_the_boxes():
    names = ["red cube", "bowl", "plate"]
    boxes = np.array([[8, 24, 15, 31], [40, 20, 55, 35], [-1, -1, -1, -1]], dtype=np.float32)  # plate hidden
    text = describe_frame(names, boxes, (33.0, 5.0), image_size=64, P=16, rng=np.random.default_rng(0))
    # red cube centre (12, 28) -> bin (col 3, row 7) = 115; bowl centre (48, 28) -> 7 * 16 + 12 = 124
    assert "the red cube is at <loc_115> in <loc_98><loc_115>" in text
    assert "the bowl is at <loc_124> in <loc_90><loc_141>" in text  # corners (40, 20), (55, 35)
    assert ("left of the bowl" in text) != ("right of the red cube" in text)  # one relation, the right way round
    assert "plate" not in text and text.endswith("the gripper is at <loc_24>.")
    off_image = describe_frame(names, boxes, (70.0, 5.0), image_size=64, P=16, rng=np.random.default_rng(0))
    assert "gripper" not in off_image


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    from vlaos_core.data.collect import collect
    from vlaos_core.sim import EnvConfig, get_suite

    path = tmp_path_factory.mktemp("demos") / "spatial.hdf5"
    collect("spatial", 1, path, config=EnvConfig(image_size=32), progress=False, tasks=get_suite("spatial")[:1])
    return path


def test_scene_captions_from_a_real_demo_file(demo_file):
    from vlaos_core.data.demos import DemoFile

    data = scene_captions(demo_file, frame_stride=4)
    with DemoFile(demo_file) as f:
        name = f.demo_names[0]
        frames = f.demo(name)["obs"]["agentview_rgb"]
        ann = f.annotations(name)
    assert data.loc_grid == int(ann["P"]) and np.array_equal(data.frames, frames[::4])
    assert len(data.captions) == len(data.frames)
    for t, caption in zip(range(0, len(frames), 4), data.captions):
        for j, obj in enumerate(ann["object_names"]):
            assert (f"the {obj} is at <loc_" in caption) == (ann["bboxes_px"][t, j, 0] >= 0)
    assert scene_captions(demo_file, frame_stride=4).captions == data.captions  # seeded: deterministic


def test_pretrained_vlm_learns_is_cached_and_takes_any_tokenizer(demo_file, tmp_path, monkeypatch):
    data = scene_captions(demo_file)
    cfg = VLMConfig(**TINY)
    pcfg = PretrainConfig(steps=40, batch_size=8, lr=3e-3)
    vlm = pretrained_vlm(cfg, data, pcfg=pcfg, cache_dir=tmp_path, progress=False)
    (cached,) = tmp_path.iterdir()
    _, saved = load_vlm(cached)
    assert saved["losses"][-1] < saved["losses"][0] / 2

    def no_training(*args, **kwargs):
        raise AssertionError("the cached VLM should have been loaded, not trained again")
    monkeypatch.setattr(pretrain_module, "pretrain", no_training)
    again = pretrained_vlm(cfg, demo_file, pcfg=pcfg, cache_dir=tmp_path, progress=False)
    assert all(torch.equal(a, b) for a, b in zip(vlm.state_dict().values(), again.state_dict().values()))

    # A downstream tokenizer (other corpus, other ids): shared pieces keep their pretrained meaning.
    caption_tok = Tokenizer.from_dict(saved["tokenizer"])
    downstream = Tokenizer.fit(["pick up the red cube and place it in the bowl"], loc_grid=data.loc_grid)
    adapted = pretrained_vlm(cfg, data, pcfg=pcfg, cache_dir=tmp_path, tokenizer=downstream, progress=False)
    assert adapted.cfg.vocab_size == downstream.vocab_size != caption_tok.vocab_size
    text = "the red cube in the bowl <loc_3>."  # pieces both tokenizers know
    images = torch.from_numpy(data.frames[:1]).permute(0, 3, 1, 2)[:, None].float() / 255
    with torch.no_grad():
        outs = [model(images, *tok.encode_batch([text])) for model, tok in ((vlm, caption_tok), (adapted, downstream))]
    assert caption_tok.encode(text) != downstream.encode(text)  # different ids ...
    torch.testing.assert_close(outs[0].hidden, outs[1].hidden)  # ... same model
    with pytest.raises(ValueError, match="loc grid"):
        adapt_vocabulary(vlm, caption_tok, Tokenizer.fit(["x"], loc_grid=8))

    # What a VLA does with it: its own VLM (vocab = its tokenizer) initialised in place, from the cache.
    fresh = VLM(VLMConfig(**{**TINY, "vocab_size": downstream.vocab_size}))
    own_rows = fresh.decoder.embed_tokens.weight.detach().clone()
    init_from_pretrained(fresh, downstream, data, pcfg=pcfg, cache_dir=tmp_path, progress=False)
    for key, value in fresh.state_dict().items():
        if key != "decoder.embed_tokens.weight":
            assert torch.equal(value, adapted.state_dict()[key]), key
    known = torch.tensor([p in caption_tok.piece_to_id for p in downstream.id_to_piece])
    rows = fresh.decoder.embed_tokens.weight.detach()
    assert torch.equal(rows[known], adapted.decoder.embed_tokens.weight[known])
    assert torch.equal(rows[~known], own_rows[~known])
    with pytest.raises(ValueError, match="vocab_size=tokenizer.vocab_size"):
        init_from_pretrained(VLM(cfg), downstream, data, pcfg=pcfg, cache_dir=tmp_path, progress=False)


def test_held_out_episodes_get_a_localisation_report(demo_file, tmp_path):
    one = scene_captions(demo_file, frame_stride=4)
    n = len(one.frames)
    two = CaptionSet(np.concatenate([one.frames, one.frames[::-1]]), one.captions + one.captions[::-1],
                     one.loc_grid, np.repeat([0, 1], n))
    pcfg = PretrainConfig(steps=3, batch_size=4, holdout_every=2)
    _, _, record = pretrain_module.pretrain(VLMConfig(**TINY), two, pcfg, progress=False)
    report = record["heldout"]
    assert report["frames"] == n  # episode 1 only
    for key in ("loc_accuracy", "loc_accuracy_other_image"):
        assert 0.0 <= report[key] <= 1.0
    assert 0.0 <= report["loc_cell_error"] <= one.loc_grid - 1
    _, _, record = pretrain_module.pretrain(VLMConfig(**TINY), one, pcfg, progress=False)
    assert record["heldout"] is None  # a single episode cannot be held out


def test_pretraining_needs_annotations_and_matching_frames(tmp_path, demo_file):
    from vlaos_core.data.collect import collect
    from vlaos_core.data.demos import DemoFormatError
    from vlaos_core.sim import EnvConfig, get_suite

    bare = tmp_path / "bare.hdf5"
    collect("spatial", 1, bare, config=EnvConfig(image_size=32), annotate=False, progress=False,
            tasks=get_suite("spatial")[:1])
    with pytest.raises(DemoFormatError, match="annotate"):
        scene_captions(bare)
    data = CaptionSet(np.zeros((2, 48, 48, 3), np.uint8), ["a", "b"], 16)
    with pytest.raises(ValueError, match=r"uint8 \[N, 32, 32, 3\]"):
        pretrained_vlm(VLMConfig(**TINY), data, steps=1, cache_dir=tmp_path, progress=False)
