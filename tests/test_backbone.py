import pytest
import torch
import torch.nn.functional as F

from vlaos_core.model.backbone import (SIZES, VLM, VLMConfig, load_vlm, param_table, save_vlm, vlm_contexts)

VOCAB = 60
TINY = dict(image_size=32, patch=8, vit_dim=32, vit_layers=1, vit_heads=2, conv_dim=32, n_layers=2, d_model=64,
            n_heads=4, n_kv_heads=2, mlp_hidden=176, vocab_size=VOCAB)


def batch(b=2, n=2, length=7, image_size=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(b, n, 3, image_size, image_size, generator=g)
    ids = torch.randint(4, VOCAB, (b, length), generator=g)
    ids[:, 0] = 1  # BOS
    return images, ids, torch.ones(b, length, dtype=torch.bool)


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

    def caption_loss():
        out = vlm(images, ids, mask)
        logits = vlm.lm_logits(out.hidden[:, out.image_tokens:-1])  # last image token predicts text token 1
        return F.cross_entropy(logits.reshape(-1, VOCAB), ids[:, 1:].reshape(-1))

    first = caption_loss()
    first.backward()
    for part in (vlm.vit, vlm.conv, vlm.projector):  # the ensemble and projector are really in the graph
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())
    for _ in range(120):
        opt.step()
        opt.zero_grad()
        loss = caption_loss()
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


def test_missing_transformers_gives_install_hint():
    try:
        import transformers  # noqa: F401
        pytest.skip("transformers is installed; the missing-package message cannot be exercised")
    except ImportError:
        pass
    with pytest.raises(ImportError, match="pip install transformers to use decoder='hf'"):
        VLM(VLMConfig(**TINY, decoder="hf"))
