"""ActionHead: block-causal mask rules, padding, L1 / flow-matching overfitting, a bimodal flow toy."""
import pytest
import torch

from vlaos_core.model.action_head import ActionHead, ActionHeadConfig

torch.set_num_threads(1)  # tiny ops on a shared 2-core machine: one thread is fastest
N_LAYERS, CTX_HEADS, CTX_DIM = 2, 2, 16


def random_contexts(b, t=6, generator=None):
    """One VLM-like context per layer: k, v [B, 2, T, 16] and a mask with the last token hidden."""
    mask = torch.ones(b, t, dtype=torch.bool)
    mask[:, -1] = False
    return [[(torch.randn(b, CTX_HEADS, t, CTX_DIM, generator=generator),
              torch.randn(b, CTX_HEADS, t, CTX_DIM, generator=generator), mask)] for _ in range(N_LAYERS)]


def repeat_batch(contexts, times):
    return [[tuple(x.repeat(times, *[1] * (x.dim() - 1)) for x in ctx) for ctx in layer] for layer in contexts]


def make_head(**overrides):
    torch.manual_seed(0)
    cfg = ActionHeadConfig(**{"n_layers": N_LAYERS, "dim": 32, "n_heads": 4, "chunk": 4, "dropout": 0.0,
                              **overrides})
    return ActionHead(cfg, [CTX_HEADS * CTX_DIM])


def test_block_causal_mask_rules():
    head = make_head(n_hist=2).eval()
    b, n_extra = 3, 2
    contexts = random_contexts(b)
    originals = [[tuple(x.clone() for x in ctx) for ctx in layer] for layer in contexts]
    proprio, actions = torch.randn(b, 2, 5), torch.randn(b, 4, 5)
    extra, t = torch.randn(b, n_extra, 32), torch.rand(b)
    hidden = lambda ctx, p, a, e: head.hidden_states(head.project_contexts(ctx), p, a, t, e)  # noqa: E731
    base = hidden(contexts, proprio, actions, extra)
    n_before_actions = 1 + n_extra + 2

    # A changed action token changes nothing in the time, extra and proprio blocks, but the action block.
    changed = actions.clone()
    changed[:, 0] += 1.0
    out = hidden(contexts, proprio, changed, extra)
    torch.testing.assert_close(out[:, :n_before_actions], base[:, :n_before_actions], rtol=0, atol=0)
    assert (out[:, n_before_actions:] - base[:, n_before_actions:]).abs().max() > 1e-3

    # A changed proprio token leaves time and extra tokens alone and reaches the actions.
    out = hidden(contexts, proprio + 1.0, actions, extra)
    torch.testing.assert_close(out[:, :1 + n_extra], base[:, :1 + n_extra], rtol=0, atol=0)
    assert (out[:, -4:] - base[:, -4:]).abs().max() > 1e-3

    # Extra observation tokens are seen by proprio and actions, not by the time token.
    out = hidden(contexts, proprio, actions, extra + torch.randn(b, n_extra, 32))
    torch.testing.assert_close(out[:, :1], base[:, :1], rtol=0, atol=0)
    assert (out[:, -4:] - base[:, -4:]).abs().max() > 1e-3

    # Masked context tokens are invisible; visible ones reach every head token.
    hidden_ctx = [[(k.clone(), v.clone(), m) for k, v, m in layer] for layer in contexts]
    hidden_ctx[0][0][1][:, :, -1] += 5.0
    torch.testing.assert_close(hidden(hidden_ctx, proprio, actions, extra), base, rtol=0, atol=0)
    seen_ctx = [[(k.clone(), v.clone(), m) for k, v, m in layer] for layer in contexts]
    seen_ctx[0][0][1][:, :, 0] += 5.0
    assert (hidden(seen_ctx, proprio, actions, extra) - base).abs().amax(dim=(0, 2)).min() > 1e-4

    # The head never writes into the context it reads (information flows VLM -> head only).
    for layer, layer0 in zip(contexts, originals):
        for ctx, ctx0 in zip(layer, layer0):
            for x, x0 in zip(ctx, ctx0):
                assert torch.equal(x, x0)


def test_padded_steps_do_not_count():
    head = make_head().eval()
    contexts, proprio = random_contexts(2), torch.randn(2, 1, 5)
    actions = torch.rand(2, 4, 5) * 2 - 1
    is_pad = torch.tensor([[False, False, True, True], [False, False, False, False]])
    other = actions.clone()
    other[0, 2:] = 0.9  # only padded steps differ
    assert head.loss(contexts, proprio, actions, is_pad) == head.loss(contexts, proprio, other, is_pad)
    assert head.loss(contexts, proprio, actions, ~is_pad) != head.loss(contexts, proprio, other, ~is_pad)


def overfit(head, contexts, proprio, actions, steps, lr=3e-3):
    is_pad = torch.zeros(actions.shape[:2], dtype=torch.bool)

    def fixed_eval():  # the same t / noise draws before and after, so the two numbers are comparable
        state = torch.get_rng_state()
        torch.manual_seed(123)
        with torch.no_grad():
            value = sum(head.loss(contexts, proprio, actions, is_pad) for _ in range(8)).item() / 8
        torch.set_rng_state(state)
        return value

    opt = torch.optim.AdamW(head.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    before = fixed_eval()
    for _ in range(steps):
        loss = head.loss(contexts, proprio, actions, is_pad)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return before, fixed_eval()


@pytest.mark.parametrize("loss", ["l1", "flow"])
def test_overfits_one_batch(loss):
    head = make_head(loss=loss)
    g = torch.Generator().manual_seed(1)
    # Four distinct samples, repeated so every step sees several flow times per sample.
    contexts = repeat_batch(random_contexts(4, generator=g), 4)
    proprio = torch.randn(4, 1, 5, generator=g).repeat(4, 1, 1)
    actions = (torch.rand(4, 4, 5, generator=g) * 2 - 1).repeat(4, 1, 1)
    before, after = overfit(head, contexts, proprio, actions, steps=300 if loss == "l1" else 600)
    assert after < before / 10, (before, after)
    head.eval()
    error = (head.sample(contexts, proprio) - actions).abs().mean().item()
    assert error < 0.1, error


def test_flow_matching_learns_two_modes():
    """Same observation, actions -0.8 or +0.8 at random: samples must show both modes, not their mean."""
    head = make_head(loss="flow", chunk=1, action_dim=1, proprio_dim=1, flow_steps=10)
    one = random_contexts(1)
    contexts = repeat_batch(one, 64)
    proprio, is_pad = torch.zeros(64, 1, 1), torch.zeros(64, 1, dtype=torch.bool)
    opt = torch.optim.AdamW(head.parameters(), lr=3e-3)
    for _ in range(300):
        actions = (torch.randint(0, 2, (64, 1, 1)).float() * 2 - 1) * 0.8
        loss = head.loss(contexts, proprio, actions, is_pad)
        opt.zero_grad()
        loss.backward()
        opt.step()
    head.eval()
    samples = head.sample(repeat_batch(one, 256), torch.zeros(256, 1, 1)).flatten()
    near_low = ((samples + 0.8).abs() < 0.25).float().mean().item()
    near_high = ((samples - 0.8).abs() < 0.25).float().mean().item()
    between = (samples.abs() < 0.3).float().mean().item()
    assert near_low > 0.25 and near_high > 0.25 and between < 0.15, (near_low, near_high, between)


def test_l1_sample_is_deterministic_and_flow_uses_given_noise():
    contexts, proprio = random_contexts(2), torch.randn(2, 1, 5)
    l1 = make_head().eval()
    torch.testing.assert_close(l1.sample(contexts, proprio), l1.sample(contexts, proprio), rtol=0, atol=0)
    flow = make_head(loss="flow").eval()
    noise = torch.randn(2, 4, 5)
    first, again = flow.sample(contexts, proprio, noise=noise), flow.sample(contexts, proprio, noise=noise)
    torch.testing.assert_close(first, again, rtol=0, atol=0)
    assert (flow.sample(contexts, proprio, noise=-noise) - first).abs().max() > 1e-4


def test_bad_inputs_name_the_problem():
    with pytest.raises(ValueError, match="loss"):
        ActionHeadConfig(n_layers=2, dim=32, n_heads=4, loss="l2")
    with pytest.raises(ValueError, match="n_heads"):
        ActionHeadConfig(n_layers=2, dim=30, n_heads=4)
    head = make_head()
    with pytest.raises(ValueError, match="layers"):
        head.loss(random_contexts(2)[:1], torch.randn(2, 1, 5), torch.zeros(2, 4, 5),
                  torch.zeros(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="proprio"):
        head.sample(random_contexts(2), torch.randn(2, 3, 5))
    with pytest.raises(ValueError, match="actions"):
        head.loss(random_contexts(2), torch.randn(2, 1, 5), torch.zeros(2, 8, 5), torch.zeros(2, 8, dtype=torch.bool))
