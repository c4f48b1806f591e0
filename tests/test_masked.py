"""InterMask++ (baselines.masked): the tokeniser, MaskGIT sampling, training that overfits a
tiny set and resumes, export, and the decoded motion followed by the tracker."""

import numpy as np
import pytest
import torch
from test_baselines import TinyLibrary
from test_kinematic import _Text

from interagent import checkpoint
from interagent.baselines import INTERMASK, generator_from_checkpoint
from interagent.baselines.kinematic import FEATURES
from interagent.baselines.masked import (
    KIND,
    MaskedConfig,
    MaskedTrainConfig,
    MaskedTransformer,
    MotionVQ,
    TokenGenerator,
    export,
    maskgit_sample,
    train,
)
from interagent.baselines.retrieval import TrackedClipController
from interagent.tracking.env import EnvConfig
from interagent.tracking.policy import ActorCritic

torch.set_num_threads(1)
TINY = MaskedConfig(frames=24, stride=3, codes=16, code_dim=8, vq_width=16, width=32, depth=1, heads=2, sample_steps=4, guidance=1.0, smooth_s=0.0)


@pytest.fixture(scope="module")
def lib():
    return TinyLibrary()


def test_the_tokeniser_maps_a_motion_to_a_token_per_four_frames_and_back():
    torch.manual_seed(0)
    vq = MotionVQ(TINY)
    x = torch.randn(3, TINY.frames, FEATURES)
    idx = vq.tokens(x)
    assert idx.shape == (3, TINY.tokens) and int(idx.max()) < TINY.codes
    assert vq.decode(idx).shape == x.shape
    loss, parts = vq.loss(x)
    loss.backward()
    assert vq.codebook.grad is not None and next(vq.encoder.parameters()).grad is not None  # straight-through reaches the encoder
    z = vq.encode(x)
    nearest = torch.cdist(z.reshape(-1, TINY.code_dim), vq.codebook).argmin(-1).view(idx.shape)
    assert torch.equal(nearest, idx)


def test_maskgit_unmasks_every_token_and_a_seed_fixes_the_draw():
    torch.manual_seed(0)
    model = MaskedTransformer(TINY).eval()
    text = torch.randn(2, 384)
    a = maskgit_sample(model, text, 4, 2.0, 1.0, torch.Generator().manual_seed(5))
    b = maskgit_sample(model, text, 4, 2.0, 1.0, torch.Generator().manual_seed(5))
    assert a.shape == (2, 2, TINY.tokens) and torch.equal(a, b)
    assert int(a.max()) < TINY.codes  # no mask id left
    c = maskgit_sample(model, text, 4, 2.0, 1.0, torch.Generator().manual_seed(6))
    assert not torch.equal(a, c)


def test_training_overfits_a_tiny_set_resumes_exports_and_the_tracker_follows_it(lib, tmp_path):
    run = tmp_path / "run"
    losses = []
    cfg = MaskedTrainConfig(vq_iterations=150, iterations=250, batch=8, lr=3e-3, warmup=10, save_every=100)
    train(lib, _Text(), run, TINY, cfg, log=losses.append)
    tensors, meta = checkpoint.load(run / "last.safetensors", KIND)
    assert meta["step"] == 400 and meta["data"]["clips"] == 3
    export(run / "last.safetensors", tmp_path / "m.safetensors", guidance=1.0)
    gen = generator_from_checkpoint(tmp_path / "m.safetensors", encoder=_Text())
    assert isinstance(gen, TokenGenerator) and gen.guidance == 1.0
    # overfitted: a training text's decoded motion is nearer its own clip than another kind's
    x = gen.sample(["two people hug."], seed=0)[0]

    def dist(clip_id):
        m = gen.codec.encode(gen.codec.raw(lib.get(clip_id)))
        return min((x - m).pow(2).mean().item(), (x - m.flip(0)).pow(2).mean().item())

    assert dist("hug_0") < dist("wave_0")
    clip, record = gen.clip_for("two people hug.", seed=3)
    again, _ = gen.clip_for("two people hug.", seed=3)
    np.testing.assert_array_equal(clip.dof, again.dof)
    assert record["generated"] == INTERMASK and clip.num_frames == TINY.stride * (TINY.frames - 1) + 1
    train(lib, _Text(), run, TINY, MaskedTrainConfig(vq_iterations=150, iterations=260, batch=8, lr=3e-3, warmup=10, save_every=100), log=losses.append)
    assert checkpoint.load(run / "last.safetensors", KIND)[1]["step"] == 410  # resumed in the transformer's stage
    c = TrackedClipController(ActorCritic().eval(), EnvConfig(), gen, seed=3)
    c.set_prompt("two people hug.")
    np.testing.assert_allclose(c.world.get_qpos(), clip.qpos()[0], atol=1e-6)
    for _ in range(4):
        info = c.step()
    assert not info.unstable and c.followed[0]["generated"] == INTERMASK
    with pytest.raises(ValueError, match="no generating baseline"):
        generator_from_checkpoint(tmp_path / "nothing.safetensors")
