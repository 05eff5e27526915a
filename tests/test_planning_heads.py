"""TokenPlanHead (language / visual plans) and ForesightHead (coarse-to-fine bitwise goal image)."""
import pytest
import torch

from vlaos_core.model.blocks import KVCache
from vlaos_core.model.image_tokenizer import ImageTokenizer, ImageTokenizerConfig
from vlaos_core.model.planning_heads import ForesightHead, ForesightHeadConfig, PlanHeadConfig, TokenPlanHead

torch.set_num_threads(1)  # tiny ops on a shared 2-core machine: one thread is fastest
N_LAYERS, VOCAB, BOS, EOS, PAD = 2, 24, 1, 2, 0


def random_contexts(b, t=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.ones(b, t, dtype=torch.bool)
    mask[:, -1] = False
    return [[(torch.randn(b, 2, t, 16, generator=g), torch.randn(b, 2, t, 16, generator=g), mask)]
            for _ in range(N_LAYERS)]


def pad_batch(seqs):
    ids = torch.full((len(seqs), max(map(len, seqs))), PAD, dtype=torch.long)
    mask = torch.zeros(ids.shape, dtype=torch.bool)
    for i, s in enumerate(seqs):
        ids[i, :len(s)], mask[i, :len(s)] = torch.tensor(s), True
    return ids, mask


def token_head(**overrides):
    torch.manual_seed(0)
    cfg = PlanHeadConfig(**{"n_layers": N_LAYERS, "dim": 32, "n_heads": 4, "vocab_size": VOCAB, "max_len": 16,
                            "dropout": 0.0, **overrides})
    return TokenPlanHead(cfg, [32])


def test_token_head_overfits_and_generate_reproduces_the_plans():
    seqs = [[BOS, 5, 6, 7, 8, EOS], [BOS, 9, 9, 3, EOS], [BOS, 4, 11, 12, 13, 14, 15, 20, 21, EOS]]
    ids, mask = pad_batch(seqs)
    contexts, head = random_contexts(3), token_head()
    opt = torch.optim.AdamW(head.parameters(), lr=3e-3)
    first = head.loss(contexts, ids, mask).item()
    for _ in range(200):
        loss = head.loss(contexts, ids, mask)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < first / 10
    head.eval()
    out_ids, out_mask = head.generate(contexts, BOS, EOS, max_len=16)
    assert torch.equal(out_mask, mask)
    assert torch.equal(out_ids, ids)  # positions after EOS hold pad_id, as in the padded batch


def test_kv_cache_generation_equals_full_recomputation():
    head = token_head().eval()
    contexts = random_contexts(4, seed=3)
    cached, _ = head.generate(contexts, BOS, eos_id=-1, max_len=12)  # -1: never stop early
    ids = torch.full((4, 1), BOS, dtype=torch.long)
    while ids.shape[1] < 12:
        with torch.no_grad():
            logits = head.logits(contexts, ids, torch.ones_like(ids, dtype=torch.bool))
        ids = torch.cat([ids, logits[:, -1].argmax(-1, keepdim=True)], dim=1)
    assert torch.equal(cached, ids)


def test_kv_cache_refuses_more_tokens_than_it_holds():
    context = random_contexts(2)[0][0]
    cache = KVCache(context, capacity=3)
    keys, values, allowed = cache.append(torch.randn(2, 2, 2, 16), torch.randn(2, 2, 2, 16))
    assert keys.shape == (2, 2, 8, 16) and torch.equal(keys[:, :, :6], context[0])
    assert allowed.tolist() == [[[[True] * 5 + [False] + [True] * 2]]] * 2   # the context's padding stays hidden
    with pytest.raises(ValueError, match="2 more tokens exceed its capacity"):
        cache.append(torch.randn(2, 2, 2, 16), torch.randn(2, 2, 2, 16))


def test_causal_padding_and_plan_contexts():
    head = token_head().eval()
    contexts = random_contexts(2)
    ids, mask = pad_batch([[BOS, 5, 6, EOS], [BOS, 7, EOS]])
    later = ids.clone()
    later[:, 2] = 9
    with torch.no_grad():
        torch.testing.assert_close(head.logits(contexts, later, mask)[:, :2], head.logits(contexts, ids, mask)[:, :2],
                                   rtol=0, atol=0)
        junk = ids.clone()
        junk[1, 3] = 17  # a padding position: not scored
        assert head.loss(contexts, junk, mask) == head.loss(contexts, ids, mask)
    plan = head.plan_contexts(contexts, ids, mask)
    assert len(plan) == N_LAYERS
    k, v, plan_mask = plan[0]
    assert k.shape == v.shape == (2, 4, 4, 8) and torch.equal(plan_mask, mask)
    with pytest.raises(ValueError, match="max_len"):
        head.loss(contexts, torch.ones(2, 20, dtype=torch.long), torch.ones(2, 20, dtype=torch.bool))
    with pytest.raises(ValueError, match="vocab_size"):
        head.loss(contexts, torch.full((2, 3), VOCAB), torch.ones(2, 3, dtype=torch.bool))


@pytest.fixture(scope="module")
def frozen_tokenizer():
    # Untrained but frozen: its labels are still a fixed function of the image, which is all the head needs.
    torch.manual_seed(0)
    return ImageTokenizer(ImageTokenizerConfig(image_size=32, latent=8, bits=8, channels=16)).freeze()


def foresight_head(tokenizer, **overrides):
    torch.manual_seed(0)
    cfg = ForesightHeadConfig(**{"n_layers": N_LAYERS, "dim": 32, "n_heads": 4, "dropout": 0.0, **overrides})
    return ForesightHead(cfg, [32], tokenizer)


def test_foresight_loss_falls_on_one_batch(frozen_tokenizer):
    head = foresight_head(frozen_tokenizer)
    contexts, goal = random_contexts(3), torch.rand(3, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    trainable = [p for p in head.parameters() if p.requires_grad]
    assert trainable and all(not p.requires_grad for p in frozen_tokenizer.parameters())
    opt = torch.optim.AdamW(trainable, lr=3e-3)
    head.eval()
    before = head.loss(contexts, goal).item()
    head.train()
    assert not frozen_tokenizer.training  # stays frozen inside a head in training mode
    for _ in range(150):
        loss = head.loss(contexts, goal)
        opt.zero_grad()
        loss.backward()
        opt.step()
    head.eval()
    after = head.loss(contexts, goal).item()
    assert after < 0.5 * before, (before, after)


def test_foresight_generation_is_consistent_with_teacher_forcing(frozen_tokenizer):
    """Feeding generate's own labels back through one block-causal pass predicts the same labels:
    the scale-by-scale KV cache matches the full pass, and no scale looked at a later one."""
    head = foresight_head(frozen_tokenizer).eval()
    contexts = random_contexts(2, seed=5)
    labels, image = head.generate(contexts)
    tok = frozen_tokenizer
    assert [x.shape for x in labels] == [(2, s * s, 8) for s in tok.cfg.scales]
    assert image.shape == (2, 3, 32, 32) and 0 <= image.min() and image.max() <= 1
    partial, inputs = 0, []
    for k, bits in enumerate(labels[:-1]):
        partial = partial + tok.upsample(tok.code(bits, k))
        inputs.append(tok.next_scale_input(partial, k + 1))
    with torch.no_grad():
        logits, kv = head.run(head.project_contexts(contexts), head.start_token(contexts), inputs)
    assert torch.equal(logits.argmax(-1), torch.cat(labels, dim=1))
    assert kv[0][0].shape == (2, 4, 85, 8)
    plan = head.plan_contexts(contexts, image)
    assert len(plan) == N_LAYERS and plan[0][2].shape == (2, 85) and bool(plan[0][2].all())


def test_bsc_flips_change_later_scale_labels_only_in_training(frozen_tokenizer):
    head = foresight_head(frozen_tokenizer, bsc_max_flip=0.3)
    contexts, goal = random_contexts(4), torch.rand(4, 3, 32, 32)
    clean = frozen_tokenizer.encode(goal)
    torch.manual_seed(1)
    head.train()
    _, flipped, _ = head.teacher_forced(contexts, goal)
    assert torch.equal(flipped[0], clean[0])  # the first scale's labels never depend on flips
    assert any(not torch.equal(a, b) for a, b in zip(flipped[1:], clean[1:]))
    head.eval()
    _, eval_labels, _ = head.teacher_forced(contexts, goal)
    assert all(torch.equal(a, b) for a, b in zip(eval_labels, clean))


def test_foresight_rejects_bad_setup(frozen_tokenizer):
    with pytest.raises(ValueError, match="frozen"):
        ForesightHead(ForesightHeadConfig(N_LAYERS, 32, 4), [32], ImageTokenizer(ImageTokenizerConfig(image_size=32)))
    with pytest.raises(ValueError, match="bsc_max_flip"):
        ForesightHeadConfig(N_LAYERS, 32, 4, bsc_max_flip=0.9)
    head = foresight_head(frozen_tokenizer)
    with pytest.raises(ValueError, match="images have shape"):
        head.loss(random_contexts(2), torch.rand(2, 3, 64, 64))
