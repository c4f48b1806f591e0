"""Inter-DiT: sparse IG attention, streams, weight sharing and symmetry, diffusion sampling."""

import json
from dataclasses import asdict, replace

import numpy as np
import pytest
import torch

from interagent.diffusion import CosineSchedule, diffusion_loss, guidance_rescale, sample
from interagent.model.config import InterDiTConfig, config_names, named_config
from interagent.model.inter_dit import InterDiT
from interagent.model.sig_attention import SparseIGAttention

torch.set_num_threads(1)
TINY = dict(depth=1, width=32, heads=2, sig_heads=4, mlp_ratio=1.0)


def _cfg(name="sig3", **kw):
    from dataclasses import replace

    return replace(named_config(name), **{**TINY, **kw})


def _batch(cfg, b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = {k: torch.randn(b, 2, cfg.horizon, d, generator=g) for k, d in (("p", 223), ("e", cfg.extero_dim), ("a", 28))}
    hist = {k: torch.randn(b, 2, cfg.history_tokens, d, generator=g) for k, d in (("p", 223), ("e", cfg.extero_dim))}
    if cfg.clock_s > 0:
        hist["clock"] = torch.rand(b, generator=g) * cfg.clock_s
    return x, hist, torch.randn(b, cfg.text_dim, generator=g)


def _sampling_case(name: str = "fig3"):
    """A perturbed model in eval mode with a batch's history, text and window shapes."""
    cfg = _cfg(name)
    model = InterDiT(cfg).eval()
    _perturb(model)
    x, hist, text = _batch(cfg)
    return cfg, model, hist, text, {k: v.shape[1:] for k, v in x.items()}


def _perturb(model):
    """Give the zero-initialised layers weights, so outputs depend on the inputs."""
    torch.manual_seed(1)
    for p in model.parameters():
        if p.abs().sum() == 0 and p.dim() > 1:
            torch.nn.init.normal_(p, std=0.05)


@pytest.mark.parametrize("ratio", [1.0, 0.75, 0.5, 0.25, 0.125])
def test_sig_keeps_exactly_k_edges_per_query_row(ratio):
    attn = SparseIGAttention(32, heads=4, ratio=ratio).eval()
    attn.record = True
    f, edges = torch.randn(3, 4, 32), torch.randn(3, 4, 15, 15, 3)
    out = {}
    for grad in (True, False):  # with autograd (training's path) and without (sampling's)
        with torch.set_grad_enabled(grad):
            out[grad] = attn(f, edges)
        kept = (attn.last_attention > 0).flatten(2).sum(-1)  # (B, Lq)
        k = 225 if ratio == 1 else attn.keep_count(225)
        assert torch.all(kept == 4 * k)  # four heads, one frame each
        assert attn.last_attention.shape == (3, 4, 4, 15, 15)
    torch.testing.assert_close(out[False], out[True].detach(), rtol=0, atol=1e-6)


def test_sig_in_training_keeps_k_edges_of_gumbel_perturbed_scores():
    """Training draws Gumbel noise on the scores (fixed by torch's seed): still exactly k kept
    per row, and a different draw keeps different edges."""
    attn = SparseIGAttention(32, heads=4, ratio=0.5).train()
    attn.record = True
    f, edges = torch.randn(2, 4, 32), torch.randn(2, 4, 15, 15, 3)
    kept = []
    for seed in (0, 0, 1):
        torch.manual_seed(seed)
        attn(f, edges)
        kept.append(attn.last_attention > 0)
    assert torch.all(kept[0].flatten(2).sum(-1) == 4 * attn.keep_count(225))
    assert torch.equal(kept[0], kept[1]) and not torch.equal(kept[0], kept[2])


def test_sig_training_noise_scale_decides_how_far_the_kept_set_strays_from_the_logits():
    """sig_noise 0 keeps in training exactly what sampling keeps; a small scale keeps more of
    it than the standard Gumbel does; the config carries the scale into the model."""
    f, edges = torch.randn(2, 4, 32), torch.randn(2, 4, 15, 15, 3)
    ref = SparseIGAttention(32, heads=4, ratio=0.5).eval()
    ref.record = True
    ref(f, edges)
    noiseless = ref.last_attention > 0
    overlap = {}
    for scale in (0.0, 0.05, 1.0):
        attn = SparseIGAttention(32, heads=4, ratio=0.5, noise=scale)
        attn.load_state_dict(ref.state_dict())
        attn.train().record = True
        torch.manual_seed(0)
        attn(f, edges)
        overlap[scale] = float((attn.last_attention > 0)[noiseless].float().mean())
    assert overlap[0.0] == 1.0 and overlap[1.0] < overlap[0.05] <= 1.0
    assert named_config("sig3_quiet").sig_noise == 0.25 and named_config("sig3").sig_noise == 1.0
    assert {m.noise for m in InterDiT(_cfg("sig3_quiet")).sig_modules()} == {0.25}
    with pytest.raises(ValueError, match="sig_noise"):
        replace(named_config("sig3"), sig_noise=-1)


def test_gumbel_noise_has_the_gumbel_moments():
    from interagent.model.sig_attention import gumbel_like

    torch.manual_seed(0)
    g = gumbel_like(torch.empty(400_000, dtype=torch.float64))
    assert g.dtype == torch.float64 and g.shape == (400_000,)
    assert float(g.mean()) == pytest.approx(0.5772, abs=0.01)  # Euler's constant
    assert float(g.var()) == pytest.approx(np.pi**2 / 6, abs=0.02)


def test_sig_sampling_follows_weights_changed_after_a_call():
    """Sampling keeps the edge projections' derived weights between calls; loading or editing
    the weights must still take effect at the next call."""
    torch.manual_seed(0)
    m, fresh = SparseIGAttention(32, heads=4, ratio=0.5).eval(), SparseIGAttention(32, heads=4, ratio=0.5).eval()
    f, edges = torch.randn(3, 4, 32), torch.randn(3, 4, 15, 15, 3)
    with torch.no_grad():
        before = m(f, edges)
        m.load_state_dict(fresh.state_dict())  # copies in place
        torch.testing.assert_close(m(f, edges), fresh(f, edges))
        m.v.bias.add_(0.5)
        fresh.v.bias = torch.nn.Parameter(fresh.v.bias + 0.5)  # replaced, not edited
        torch.testing.assert_close(m(f, edges), fresh(f, edges))
    assert not torch.allclose(before, m(f, edges).detach())


@pytest.mark.parametrize("ratio", [1.0, 0.5])
def test_sig_equals_the_textbook_attention_with_materialised_keys_and_values(ratio):
    """Eqs. (logits), (logits mask), (sparse attn) computed literally: K and V projected from
    every edge, softmax over the head's edges, top-k mask, (M o A) V."""
    torch.manual_seed(0)
    m = SparseIGAttention(32, heads=4, ratio=ratio).eval()
    f, edges = torch.randn(3, 4, 32), torch.randn(3, 4, 15, 15, 3)
    with torch.no_grad():
        got = m(f, edges)
        x = edges.reshape(3, 4, -1, 3)  # (B, H, per, 3)
        q = m.q(f).view(3, 4, 4, 8).transpose(1, 2)
        k = m.k(x).view(3, 4, -1, 4, 8)[:, torch.arange(4), :, torch.arange(4)].transpose(0, 1)  # head h's slice
        v = m.v(x).view(3, 4, -1, 4, 8)[:, torch.arange(4), :, torch.arange(4)].transpose(0, 1)
        a = (q @ k.transpose(-1, -2) / 8**0.5).softmax(-1)
        keep = a.topk(m.keep_count(a.shape[-1]), dim=-1).indices
        mask = torch.zeros_like(a).scatter_(-1, keep, 1.0)
        want = m.out(((mask * a) @ v).transpose(1, 2).reshape(3, 4, 32))
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


def test_sig_joint_mode_keeps_whole_joints():
    attn = SparseIGAttention(32, heads=4, ratio=0.5, mode="joint").eval()
    attn.record = True
    attn(torch.randn(2, 4, 32), torch.randn(2, 4, 15, 15, 3))
    kept = attn.last_attention > 0  # (B, Lq, frame, own joint, other joint)
    per_joint = kept.sum(-1)
    assert torch.all((per_joint == 0) | (per_joint == 15))
    assert torch.all((per_joint == 15).sum(-1) == attn.keep_count(15))


def test_sig_gradients_flow_through_kept_edges_only():
    torch.manual_seed(0)
    attn = SparseIGAttention(32, heads=4, ratio=0.25).eval()
    attn.record = True
    values = {}
    attn.v.register_forward_hook(lambda mod, inp, out: values.setdefault("v", out))
    f, e = torch.randn(1, 1, 32), torch.randn(1, 4, 15, 15, 3)
    attn.v.weight.requires_grad_(True)
    # One query row: each edge's value vector reaches the output only if the edge is kept.
    edges = e.clone().requires_grad_(True)
    out = attn(f, edges)
    mask = (attn.last_attention[0, 0] > 0).flatten()  # (900,)
    grad_v = torch.autograd.grad(out.sum(), attn.v.weight, retain_graph=True)[0]
    assert grad_v.abs().sum() > 0
    # Value path: zero the keys' influence and look at d out / d edge through V only.
    with torch.no_grad():
        attn.k.weight.zero_()
        attn.k.bias.zero_()
    edges = e.clone().requires_grad_(True)
    out = attn(f, edges)
    g = torch.autograd.grad(out.sum(), edges)[0].reshape(-1, 3).abs().sum(-1)
    mask = (attn.last_attention[0, 0] > 0).flatten()
    assert torch.all(g[~mask] == 0) and torch.all(g[mask] > 0)


def test_sig_refuses_bad_settings():
    with pytest.raises(ValueError, match="sparsity"):
        SparseIGAttention(32, ratio=0.0)
    with pytest.raises(ValueError, match="divisible"):
        SparseIGAttention(30, heads=4)
    with pytest.raises(ValueError, match="evenly"):
        SparseIGAttention(32, heads=8)(torch.randn(1, 1, 32), torch.randn(1, 1, 15, 15, 3))  # 225 edges, 8 heads


@pytest.mark.parametrize("name", ["sig3", "fig3", "fig2", "fig1", "rs3", "sig3_joint_1of4", "pdp"])
def test_every_variant_builds_runs_and_trains_a_step(name):
    cfg = _cfg(name)
    model = InterDiT(cfg)
    x, hist, text = _batch(cfg)
    out = model(x, torch.tensor([3, 700]), text, hist)
    assert {k: v.shape for k, v in out.items()} == {k: v.shape for k, v in x.items()}
    loss, _ = diffusion_loss(model, CosineSchedule(), x, text, hist)
    loss.backward()
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)


def test_stream_counts_and_context_layers():
    for streams, n_ctx in ((3, 5), (2, 4), (1, 3)):
        model = InterDiT(_cfg("fig3", streams=streams))
        assert len(model.groups) == streams
        assert len(model.blocks[0].cues) == n_ctx  # history proprio, history extero, other agent per stream


def test_without_mutual_attention_an_agent_does_not_see_the_others_noisy_window():
    """PDP: a policy per agent; the other agent reaches it only through the exteroception it was given."""
    for name, independent in (("pdp", True), ("rs3", False)):
        cfg = _cfg(name)
        model = InterDiT(cfg).eval()
        _perturb(model)
        x, hist, text = _batch(cfg)
        t = torch.tensor([10, 500])
        other = {k: v.clone() for k, v in x.items()}
        for v in other.values():
            v[:, 1] += 1.0  # agent 1's noisy window changes, agent 0's inputs do not
        with torch.no_grad():
            a, b = model(x, t, text, hist), model(other, t, text, hist)
        same = all(torch.allclose(a[k][:, 0], b[k][:, 0], atol=1e-6) for k in a)
        assert same == independent, name
    assert len(InterDiT(_cfg("pdp")).blocks[0].cues) == 2  # the history's proprioception and exteroception only


def test_agents_share_weights_and_swapping_them_swaps_the_outputs():
    cfg = _cfg("sig3")
    model = InterDiT(cfg).eval()
    _perturb(model)
    names = [n for n, _ in model.named_parameters()]
    assert not any("agent" in n for n in names)  # one set of parameters for both agents
    x, hist, text = _batch(cfg)
    t = torch.tensor([10, 500])
    out = model(x, t, text, hist)
    swapped = model({k: v.flip(1) for k, v in x.items()}, t, text, {k: v.flip(1) if v.dim() > 1 else v for k, v in hist.items()})
    for k in out:
        torch.testing.assert_close(swapped[k], out[k].flip(1), rtol=1e-5, atol=1e-5)
    # The agents do interact: agent 0 attends to agent 1's hidden features, so changing agent
    # 1's (noisy) window changes agent 0's prediction.
    x2 = {k: v.clone() for k, v in x.items()}
    x2["p"][:, 1] += 1.0
    assert (model(x2, t, text, hist)["a"][:, 0] - out["a"][:, 0]).abs().max() > 1e-4


def test_guidance_one_equals_the_conditional_model():
    _, model, hist, text, shapes = _sampling_case()
    a = sample(model, CosineSchedule(), text, hist, shapes, steps=3, guidance=1.0, generator=torch.Generator().manual_seed(0))
    # The same sampler written out with the conditional model only.
    sched, g = CosineSchedule(), torch.Generator().manual_seed(0)
    xt = {k: torch.randn((2, *s), generator=g) for k, s in shapes.items()}
    ts = torch.linspace(999, 0, 3).round().long()
    for i, t in enumerate(ts):
        x0 = model(xt, t.repeat(2), text, hist)
        if i < 2:
            ab, abn = sched.ab(t), sched.ab(ts[i + 1])
            xt = {k: abn.sqrt() * x0[k] + (1 - abn).sqrt() * (xt[k] - ab.sqrt() * x0[k]) / (1 - ab).sqrt() for k in xt}
    for k in a:
        torch.testing.assert_close(a[k], x0[k])
    b = sample(model, CosineSchedule(), text, hist, shapes, steps=3, guidance=3.5, generator=torch.Generator().manual_seed(0))
    assert (b["a"] - a["a"]).abs().max() > 1e-4


def test_a_guidance_interval_guides_only_the_steps_of_its_noise_levels():
    """Steps outside the interval take the conditional model alone (one pass of the batch);
    an interval that holds no step equals guidance 1, and (0, 1) is plain guidance."""
    _, model, hist, text, shapes = _sampling_case()
    batches = []
    model.register_forward_pre_hook(lambda m, args: batches.append(args[1].shape[0]))
    run = lambda g, iv: sample(model, CosineSchedule(), text, hist, shapes, steps=3, guidance=g,  # noqa: E731
                               generator=torch.Generator().manual_seed(0), guidance_interval=iv)
    cond = run(1.0, (0.0, 1.0))
    for k, v in run(7.0, (0.2, 0.4)).items():  # levels 1, 0.5, 0: none inside
        torch.testing.assert_close(v, cond[k])
    batches.clear()
    late = run(7.0, (0.0, 0.6))
    assert batches == [2, 4, 4]  # level 1 conditional only; 0.5 and 0 guided (doubled batch)
    full = run(7.0, (0.0, 1.0))
    torch.testing.assert_close(full["a"], sample(model, CosineSchedule(), text, hist, shapes, steps=3, guidance=7.0,
                                                 generator=torch.Generator().manual_seed(0))["a"])  # fmt: skip
    assert (late["a"] - full["a"]).abs().max() > 1e-4
    with pytest.raises(ValueError, match="guidance interval"):
        _cfg(guidance_interval=(0.8, 0.2))
    cfg = _cfg(guidance_interval=(0.2, 1.0))
    assert InterDiTConfig(**json.loads(json.dumps(asdict(cfg)))) == cfg  # as a checkpoint's metadata stores it


def test_the_last_steps_noise_level_moves_the_ddim_grids_end():
    """The steps run evenly from T - 1 down to the last level (0: the usual grid); the last
    model call sees that timestep, the windows then differ, and a config refuses a level
    outside [0, 1) and keeps its own through a checkpoint's metadata."""
    from interagent.diffusion import sampling_timesteps

    assert sampling_timesteps(1000, 3).tolist() == torch.linspace(999, 0, 3).round().long().tolist() == [999, 500, 0]
    assert sampling_timesteps(1000, 2, 0.1).tolist() == [999, 100]
    assert sampling_timesteps(1000, 1, 0.1).tolist() == [999]
    _, model, hist, text, shapes = _sampling_case()
    seen = []
    model.register_forward_pre_hook(lambda m, args: seen.append(int(args[1][0])))
    run = lambda level: sample(model, CosineSchedule(), text, hist, shapes, steps=2, guidance=1.0,  # noqa: E731
                               generator=torch.Generator().manual_seed(0), last_level=level)
    usual, late = run(0.0), run(0.1)
    assert seen == [999, 0, 999, 100]
    assert (usual["a"] - late["a"]).abs().max() > 1e-4
    for bad in (1.0, -0.1):
        with pytest.raises(ValueError, match="last step's noise level"):
            _cfg(sample_last_level=bad)
    cfg = _cfg(sample_last_level=0.1)
    assert InterDiTConfig(**json.loads(json.dumps(asdict(cfg)))) == cfg


def test_guidance_rescale_restores_the_conditional_spread():
    """Eq. 15-16 of the guidance rescale: phi = 1 gives each sample's guided window the
    conditional window's standard deviation, phi = 0 is plain guidance, and between them the
    result is the blend."""
    g = torch.Generator().manual_seed(0)
    cond, uncond = torch.randn(3, 2, 4, 28, generator=g), torch.randn(3, 2, 4, 28, generator=g)
    guided = uncond + 7.0 * (cond - uncond)
    full = guidance_rescale(guided, cond, 1.0)
    torch.testing.assert_close(full.std(dim=(1, 2, 3)), cond.std(dim=(1, 2, 3)))
    unit = lambda v: v / v.flatten(1).norm(dim=1)[:, None, None, None]  # noqa: E731
    torch.testing.assert_close(unit(full), unit(guided))  # a rescale, not a new direction
    torch.testing.assert_close(guidance_rescale(guided, cond, 0.0), guided)
    torch.testing.assert_close(guidance_rescale(guided, cond, 0.7), 0.7 * full + 0.3 * guided)
    _, model, hist, text, shapes = _sampling_case()
    guided7 = lambda **kw: sample(model, CosineSchedule(), text, hist, shapes, steps=3, guidance=7.0, generator=torch.Generator().manual_seed(0), **kw)  # noqa: E731
    plain, same, calmer = guided7(), guided7(rescale=0.0), guided7(rescale=1.0)
    torch.testing.assert_close(same["a"], plain["a"])
    assert calmer["a"].std() < plain["a"].std()
    assert not any(v.requires_grad for out in (plain, calmer) for v in out.values())  # sampling keeps no graph


def test_inpainting_overwrites_the_pinned_proprioception_at_every_step():
    cfg, model, hist, text, shapes = _sampling_case()
    pinned = torch.randn(2, cfg.horizon, 223)
    seen = []

    def inpaint(x0):
        seen.append(x0["a"].clone())
        x0 = dict(x0)
        x0["p"] = x0["p"].clone()
        x0["p"][:, 0] = pinned  # agent 0 replays its clip
        return x0

    out = sample(model, CosineSchedule(), text, hist, shapes, steps=4, inpaint=inpaint)
    assert len(seen) == 4
    torch.testing.assert_close(out["p"][:, 0], pinned)
    assert not torch.allclose(out["p"][:, 1], pinned)
    torch.testing.assert_close(out["a"], seen[-1])  # actions are not overwritten


def test_a_tiny_model_overfits_a_tiny_dataset():
    torch.manual_seed(0)
    cfg = _cfg("sig3", width=32, depth=1, cfg_dropout=0.0)
    model = InterDiT(cfg)
    sched = CosineSchedule()
    x, hist, text = _batch(cfg, b=4, seed=3)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for step in range(150):
        loss, _ = diffusion_loss(model, sched, x, text, hist, cfg_dropout=0.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert sum(losses[-10:]) / 10 < 0.5 * sum(losses[:10]) / 10, losses[::15]


def test_named_configs():
    assert {"paper", "cpu", "wide", "sig3", "fig1", "fig2", "fig3", "rs3"} <= set(config_names())
    paper = named_config("paper")
    assert (paper.depth, paper.width, paper.horizon, paper.history, paper.history_tokens) == (4, 768, 4, 364, 16)
    assert named_config("paper-fig2").streams == 2 and named_config("fig2").width == named_config("cpu").width
    wide = named_config("wide-sig3")
    assert (wide.depth, wide.width, wide.heads, wide.extero) == (2, 192, 6, "sig") and wide.width % wide.heads == 0
    with pytest.raises(KeyError, match="variants"):
        named_config("nope")
    assert paper.history_offsets()[:2] == [-363, -333] and paper.history_offsets()[-4:] == [-3, -2, -1, 0]


def _graph(topk: str, ratio: float = 0.5):
    from interagent.model.graph_attention import GraphAttention

    torch.manual_seed(0)
    return GraphAttention(32, frames=2, joints=15, heads=30, ratio=ratio, topk=topk).eval()


def test_straight_through_top_k_renormalises_the_kept_edges_and_trains_the_dropped_ones():
    g = _graph("straight_through")
    edges = torch.randn(2, 2, 15, 15, 3, requires_grad=True)
    f = torch.randn(2, 3, 32)
    g.record = True
    kv = g.keys_values(edges)
    out = g(f, kv)
    kept = g.last_attention.reshape(2, 3, 30, 15)  # (B, Lq, heads, per): 450 edges, 15 per head
    assert torch.all((kept > 0).sum(-1) == 8)  # round(0.5 * 15) kept per head and query
    torch.testing.assert_close(kept.sum(-1), torch.ones(2, 3, 30))  # renormalised over the kept ones
    # forward: the kept weights alone, as a plain masked softmax
    k, v = kv
    q = g.q(f).view(2, 3, 30, 36).transpose(1, 2)
    logits = q @ k.transpose(-1, -2) / 6.0
    mask = logits >= logits.topk(8, dim=-1).values[..., -1:]
    ref = logits.masked_fill(~mask, float("-inf")).softmax(-1) @ v
    torch.testing.assert_close(out, g.out(ref.transpose(1, 2).reshape(2, 3, -1)))
    # backward: the gradient reaches the edges of every slot, the dropped ones included
    out.sum().backward()
    dropped = (kept == 0).reshape(2, 3, 2, 15, 15).all(1)  # edges no query kept
    assert dropped.any() and (edges.grad.abs().sum(-1)[dropped] > 0).all()


def test_straight_through_gradient_is_the_full_softmaxs_and_masked_drops_the_dropped_values():
    """Straight-through: the queries' gradient is that of dense attention over every edge (the
    kept weights only in the forward pass); masked (the paper's M o A): a dropped edge's value
    never reaches the output, so it gets no gradient."""
    edges, f0 = torch.randn(1, 2, 15, 15, 3), torch.randn(1, 2, 32)
    grads = {}
    for topk in ("masked", "straight_through", "dense"):
        g = _graph("masked" if topk == "dense" else topk)
        kv = g.keys_values(edges).detach().requires_grad_(True)
        f = f0.clone().requires_grad_(True)
        if topk == "dense":  # the full softmax, as the straight-through gradient sees it
            q = g.q(f).view(1, 2, 30, 36).transpose(1, 2)
            w = (q @ kv[0].transpose(-1, -2) / 6.0).softmax(-1)
            out = g.out((w @ kv[1].detach()).transpose(1, 2).reshape(1, 2, -1))
        else:
            g.record = True
            out = g(f, kv)
            dropped = (g.last_attention[0] == 0).all(0).reshape(30, 15)  # dropped for both queries
        (out * torch.linspace(-1, 1, 32)).sum().backward()
        grads[topk] = f.grad
        if topk == "masked":
            assert dropped.any() and torch.all(kv.grad[1, 0].abs().sum(-1)[dropped] == 0)
    torch.testing.assert_close(grads["straight_through"], grads["dense"])
    assert not torch.allclose(grads["masked"], grads["dense"])


def test_edge_embedding_tells_slots_apart():
    g = _graph("masked")
    same = torch.ones(1, 2, 15, 15, 3)  # every edge the same vector: only the slot tells them apart
    emb = g.embed(same.reshape(1, -1, 3))[0]
    assert emb.shape == (450, 36) and torch.unique(emb, dim=0).shape[0] == 450
    with pytest.raises(ValueError, match="evenly"):
        from interagent.model.graph_attention import GraphAttention

        GraphAttention(32, frames=1, heads=7)


def test_the_block_layout_builds_samples_and_caches_the_historys_keys_and_values():
    cfg = _cfg("sig3_block", graph_heads=30)
    model = InterDiT(cfg).eval()
    _perturb(model)
    x, hist, text = _batch(cfg)
    t = torch.tensor([500, 20])
    with torch.no_grad():
        direct = model(x, t, text, hist)
        cached = model(x, t, text, model.history_cues(hist))
    for k in direct:
        torch.testing.assert_close(direct[k], cached[k])
    assert len(model.sig_modules()) == 2 and model.hist_extero is None
    model.train()
    loss, _ = diffusion_loss(model, CosineSchedule(100), x, text, hist)
    loss.backward()
    assert all(p.grad is not None for n, p in model.named_parameters() if "graph" in n or "embed.slot" in n)
    # the input layout (every shipped checkpoint) keeps its modules' names
    assert "hist_extero.sig.q.weight" in InterDiT(_cfg("sig3")).state_dict()


def test_the_text_enters_the_condition_at_the_timesteps_scale():
    """The "mlp" text embedder starts with the text's part of c about as large as the
    timestep's; the linear one on a unit-norm embedding starts about ten times weaker."""
    torch.manual_seed(0)
    texts = torch.nn.functional.normalize(torch.randn(8, 384), dim=-1)
    share = {kind: InterDiT(_cfg("sig3", width=128, text_dim=384, text_embed=kind)).float().text_share(texts) for kind in ("mlp", "linear")}
    assert share["mlp"] > 0.4 and share["linear"] < 0.15 and share["mlp"] > 5 * share["linear"]
    assert InterDiT(_cfg("sig3", text_dim=384)).text_share(texts[:1]) == 0.0  # one text: nothing depends on it


def test_the_prompts_clock_changes_the_prediction_and_is_required():
    cfg = _cfg("sig3")
    model = InterDiT(cfg).eval()
    _perturb(model)
    x, hist, text = _batch(cfg)
    t = torch.tensor([10, 500])
    early = model(x, t, text, {**hist, "clock": torch.zeros(2)})
    late = model(x, t, text, {**hist, "clock": torch.full((2,), 5.0)})
    assert (early["a"] - late["a"]).abs().max() > 1e-4
    clamped = model(x, t, text, {**hist, "clock": torch.full((2,), cfg.clock_s + 30)})  # past the data's length: its end
    torch.testing.assert_close(clamped["a"], model(x, t, text, {**hist, "clock": torch.full((2,), cfg.clock_s)})["a"])
    with pytest.raises(ValueError, match="clock"):
        model(x, t, text, {k: v for k, v in hist.items() if k != "clock"})
    # The cached history cues carry the clock: the sampler's fast path gives the same window.
    torch.testing.assert_close(model(x, t, text, model.history_cues(hist))["a"], model(x, t, text, hist)["a"])


def test_selectivity_tells_a_selective_attention_from_a_uniform_one():
    from interagent.model.sig_attention import GUMBEL_STD, Selectivity

    sig = SparseIGAttention(32, heads=4, ratio=0.5)
    with Selectivity([sig], 0.5) as sel:
        sel(torch.zeros(2, 4, 3, 100))  # every edge alike: training's noise alone picks the kept set
    flat = sel.figures()
    assert flat["logit_spread"] == 0.0 and flat["kept_mass"] == pytest.approx(0.5) and abs(flat["overlap"] - 0.5) < 0.05
    assert flat["rows"] == 24 and flat["gumbel_std"] == pytest.approx(GUMBEL_STD, abs=1e-4)
    with Selectivity([sig], 0.5) as sel:
        sel(torch.linspace(-50, 50, 100).repeat(2, 4, 3, 1))  # logits far beyond the noise: the same edges, noise or not
    sharp = sel.figures()
    assert sharp["overlap"] > 0.95 and sharp["kept_mass"] > 0.99 and sharp["logit_spread"] > 25
    ramp = torch.linspace(-1, 1, 100).repeat(2, 4, 3, 1)  # logits about the standard noise's size
    with Selectivity([sig], 0.5) as loud, Selectivity([SparseIGAttention(32, heads=4, ratio=0.5, noise=0.1)], 0.5) as quiet:
        loud(ramp), quiet(ramp)
    assert quiet.figures()["overlap"] > loud.figures()["overlap"] + 0.2
    assert quiet.figures()["gumbel_std"] == pytest.approx(0.1 * GUMBEL_STD, abs=1e-4)
    x, hist, text = _batch(_cfg("sig3"))
    model = InterDiT(_cfg("sig3")).eval()
    ig = model.sig_modules()
    with Selectivity(ig, 0.5) as sel:
        model(x, torch.tensor([3, 700]), text, hist)
    assert sel.figures()["rows"] > 0 and all(m.captured is None for m in ig)  # gathered inside, released after
