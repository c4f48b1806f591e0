"""The fused sampling model (model/fused.py) computes what Inter-DiT computes: every variant,
guided and not, with a pinned agent, SIG's recorded attention, and weights that change."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from interagent.control import pin_overwrite, window_shapes
from interagent.diffusion import CosineSchedule, sample
from interagent.model.config import named_config
from interagent.model.fused import FusedInterDiT, fused_or_model
from interagent.model.inter_dit import InterDiT

SMALL = dict(depth=2, width=32, heads=4, sig_heads=4, mlp_ratio=2.0)


def _model(name: str, **overrides) -> InterDiT:
    torch.manual_seed(1)
    model = InterDiT(replace(named_config(name), **SMALL, **overrides)).eval()
    with torch.no_grad():  # off the zero init, so that every block and output layer counts
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    return model


def _inputs(cfg, b: int = 3):
    g = torch.Generator().manual_seed(2)
    hist = {"p": torch.randn(b, 2, cfg.history_tokens, 223, generator=g), "e": torch.randn(b, 2, cfg.history_tokens, cfg.extero_dim, generator=g),
            "clock": torch.rand(b, generator=g) * 4}  # fmt: skip
    text = torch.nn.functional.normalize(torch.randn(b, cfg.text_dim, generator=g), dim=-1)
    text[1] = 0.0  # a dropped text among them
    noise = {k: torch.randn(b, *s, generator=g) for k, s in window_shapes(cfg).items()}
    return hist, text, noise


def _both(model, net, guidance, inpaint=None, interval=(0.0, 1.0)):
    hist, text, noise = _inputs(model.cfg)
    kw = dict(steps=4, guidance=guidance, noise=noise, inpaint=inpaint, guidance_interval=interval)
    with torch.inference_mode():
        ref = sample(model, CosineSchedule(), text, hist, window_shapes(model.cfg), cache_history=False, **kw)
        fast = sample(net, CosineSchedule(), text, hist, window_shapes(model.cfg), **kw)
    return ref, fast


# SIG's top-k can keep another edge where two weights tie to float precision (the folded weights
# round differently), and guidance amplifies that: the sparse models are compared on inputs
# without such a tie, the model without the prompt's clock densely.
@pytest.mark.parametrize("name,overrides", [("sig3", {}), ("fig3", {}), ("fig2", {}), ("fig1", {}), ("rs3", {}), ("pdp", {}),
                                            ("sig3_joint_1of4", {}), ("fig3", {"clock_s": 0.0}), ("sig3", {"agent_roles": True})])  # fmt: skip
def test_the_fused_model_samples_what_the_model_samples(name, overrides):
    model = _model(name, **overrides)
    net = fused_or_model(model)
    assert isinstance(net, FusedInterDiT)
    for guidance, interval in ((1.0, (0.0, 1.0)), (3.0, (0.0, 1.0)), (3.0, (0.5, 1.0))):
        ref, fast = _both(model, net, guidance, interval=interval)
        for k in ref:
            assert ref[k].abs().max() > 0.1  # the output is not the zero init's
            torch.testing.assert_close(fast[k], ref[k], atol=2e-5, rtol=1e-5)


def test_the_fused_model_inpaints_a_pinned_agent_and_records_sig_attention():
    model = _model("sig3")
    sig = model.sig_modules()[0]
    sig.record = True
    replay = torch.randn(3, 1, model.cfg.horizon, 223)
    pin = pin_overwrite(np.array([[True, False], [False, True], [False, False]]), replay)
    ref, fast = _both(model, FusedInterDiT(model), 2.0, inpaint=pin)
    seen_ref = sig.last_attention.clone()
    for k in ref:
        torch.testing.assert_close(fast[k], ref[k], atol=2e-5, rtol=1e-5)
    torch.testing.assert_close(fast["p"][0, 0], replay[0, 0])  # agent 0 of sample 0 is the replay
    _, _ = _both(model, model, 2.0, inpaint=pin)
    torch.testing.assert_close(sig.last_attention, seen_ref)  # the window's kept weights, (2B, Lq, frames, J, J)


def test_the_fused_model_folds_again_when_a_weight_changes():
    model = _model("sig3")
    net = FusedInterDiT(model)
    _both(model, net, 1.0)
    with torch.no_grad():
        model.blocks[0].fuse_in[1].weight.mul_(1.5)  # in place, as an optimiser step
        model.final[2].linear.bias.add_(0.3)
    ref, fast = _both(model, net, 1.0)
    for k in ref:
        torch.testing.assert_close(fast[k], ref[k], atol=2e-5, rtol=1e-5)


def test_the_block_layout_is_not_folded():
    model = InterDiT(replace(named_config("sig3_block"), **SMALL, graph_heads=6)).eval()
    assert fused_or_model(model) is model
    with pytest.raises(ValueError, match="input layout"):
        FusedInterDiT(model)


@pytest.mark.parametrize("frame,roles", [(0, False), (31, False), (32, False), (299, False), (400, False), (33, True)])
def test_one_sample_at_a_whole_clock_frame_takes_its_condition_from_the_clock_chunk(frame, roles):
    """One sample (and its guided pair) whose prompt clock is a whole control frame reads its
    modulations from the chunk of frames computed in one product (chunk edges, the clamp at
    clock_s): the same window as the model's; a clock between frames is computed directly."""
    model = _model("fig3", agent_roles=roles)  # dense IG attention: no top-k ties between the two roundings
    net = FusedInterDiT(model)
    hist, text, noise = _inputs(model.cfg)
    hist, text, noise = ({k: v[:1] for k, v in hist.items()}, text[:1], {k: v[:1] for k, v in noise.items()})
    hist["clock"] = torch.tensor([frame / 30.0])
    if roles:
        hist["actor"] = torch.tensor([1])  # agent 1 acts
    shapes = window_shapes(model.cfg)
    for guidance in (1.0, 3.0):
        with torch.inference_mode():
            ref = sample(model, CosineSchedule(), text, hist, shapes, steps=3, guidance=guidance, noise=noise, cache_history=False)
            fast = sample(net, CosineSchedule(), text, hist, shapes, steps=3, guidance=guidance, noise=noise)
        for k in ref:
            torch.testing.assert_close(fast[k], ref[k], atol=2e-5, rtol=1e-5)
    first = min(frame, 300) // 32 * 32
    assert {key[2] for key in net._chunks} == {first}
    assert len(net._chunks) == 3 * 2  # three timesteps, the prompt's text and the empty one
    net._chunks.clear()
    hist["clock"] = torch.tensor([(frame + 0.5) / 30.0])
    with torch.inference_mode():
        sample(net, CosineSchedule(), text, hist, shapes, steps=3, guidance=3.0, noise=noise)
    assert not net._chunks


def test_the_role_embedding_tells_the_agents_apart_and_follows_the_actor():
    """Without roles the agents are exchangeable (swapping them swaps the outputs); with them the
    swapped pair predicts otherwise unless the actor's slot moves with it; the fused model
    reads the actor as the model does."""
    swap = lambda d: {k: v.flip(1) if v.dim() > 1 else v for k, v in d.items()}  # noqa: E731
    for roles in (False, True):
        model = _model("sig3", agent_roles=roles)
        hist, text, noise = _inputs(model.cfg)
        t = torch.full((3,), 500)
        with torch.inference_mode():
            out = model(noise, t, text, hist)
            swapped = model(swap(noise), t, text, swap(hist))
            moved = model(swap(noise), t, text, {**swap(hist), "actor": torch.ones(3, dtype=torch.long)})
            fused = FusedInterDiT(model)(swap(noise), t, text, {**swap(hist), "actor": torch.ones(3, dtype=torch.long)})
        for k in out:
            torch.testing.assert_close(moved[k].flip(1), out[k], atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(fused[k], moved[k], atol=2e-5, rtol=1e-5)
            assert torch.allclose(swapped[k].flip(1), out[k], atol=1e-5) is (not roles)


def test_a_guided_onset_sampling_reads_its_clock_chunks_again_without_computing_them():
    """A guided sampling of 10 steps (the main model's onset) reads 20 chunks; the next
    sampling, a frame later, finds every one of them kept, and computes nothing again."""
    model = _model("fig3")
    net = FusedInterDiT(model)
    hist, text, noise = _inputs(model.cfg)
    hist, text, noise = ({k: v[:1] for k, v in hist.items()}, text[:1], {k: v[:1] for k, v in noise.items()})
    shapes = window_shapes(model.cfg)
    kept = []
    for frame in (3, 5):
        hist["clock"] = torch.tensor([frame / 30.0])
        with torch.inference_mode():
            ref = sample(model, CosineSchedule(), text, hist, shapes, steps=10, guidance=3.0, noise=noise, cache_history=False)
            fast = sample(net, CosineSchedule(), text, hist, shapes, steps=10, guidance=3.0, noise=noise)
        for k in ref:
            torch.testing.assert_close(fast[k], ref[k], atol=2e-5, rtol=1e-5)
        kept.append({key: id(v) for key, v in net._chunks.items()})
    assert len(kept[0]) == 10 * 2 and kept[1] == kept[0]
