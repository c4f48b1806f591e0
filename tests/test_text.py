"""Text encoders: packaged MiniLM offline, caches, input checks, CLIP weight lookup (no network anywhere)."""

import os
import re
import socket

import pytest
import torch

from interagent.model.text import CLIP_ENV, ClipEncoder, MiniLMEncoder, TextEncoderError, make_text_encoder


@pytest.fixture(scope="module")
def minilm():
    """One MiniLM load for the module, with sockets blocked to prove it is offline."""
    torch.set_num_threads(1)

    def no_network(*a, **k):
        raise AssertionError("text encoder tried to open a network connection")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(socket.socket, "connect", no_network)
        enc = make_text_encoder("minilm")
        enc.load()
    assert os.environ["HF_HUB_OFFLINE"] == "1" and os.environ["TRANSFORMERS_OFFLINE"] == "1"
    return enc


def count_calls(enc, monkeypatch):
    calls = []
    inner = enc._encode
    monkeypatch.setattr(enc, "_encode", lambda texts: calls.append(list(texts)) or inner(texts))
    return calls


def test_minilm_shape_norm_dtype(minilm):
    assert isinstance(minilm, MiniLMEncoder) and (minilm.name, minilm.dim) == ("minilm", 384)
    e = minilm.encode(["two people shake hands", "one person pushes the other away"])
    assert e.shape == (2, 384) and e.dtype == torch.float32 and not e.requires_grad
    torch.testing.assert_close(e.norm(dim=1), torch.ones(2))
    assert minilm.encode([]).shape == (0, 384)


def test_same_text_same_vector(minilm):
    a = minilm.encode(["two people hug", "they bow"])
    b = minilm.encode(["they bow", "two people hug", "two people hug"])
    assert torch.equal(a[0], b[1]) and torch.equal(a[0], b[2]) and torch.equal(a[1], b[0])
    fresh = MiniLMEncoder()  # shares the loaded model, empty cache
    assert torch.equal(fresh.encode(["two people hug", "they bow"]), a)  # same batch -> same bits
    torch.testing.assert_close(fresh.encode(["two people hug"])[0], a[0], atol=1e-6, rtol=0)  # other padding


def test_returned_tensor_is_a_copy(minilm):
    a = minilm.encode(["a person waves"])
    a += 1.0
    torch.testing.assert_close(minilm.encode(["a person waves"]).norm(dim=1), torch.ones(1))


def test_paraphrase_closer_than_unrelated(minilm):
    shake, pair, kick = minilm.encode(["two people shake hands", "a pair shakes hands", "one person kicks the other"])
    assert float(shake @ pair) > float(shake @ kick) + 0.2
    assert float(shake @ pair) > float(pair @ kick) + 0.2


def test_cache_hit_skips_model(minilm, monkeypatch):
    enc = MiniLMEncoder()
    calls = count_calls(enc, monkeypatch)
    first = enc.encode(["x walks", "y runs", "x walks"])
    assert calls == [["x walks", "y runs"]]  # duplicates reach the model once
    again = enc.encode(["y runs", "x walks"])
    assert len(calls) == 1 and torch.equal(again, first[[1, 0]])
    enc.encode(["x walks", "z jumps"])
    assert calls[1:] == [["z jumps"]]


def test_disk_cache_round_trip(minilm, tmp_path, monkeypatch):
    path = tmp_path / "cache" / "text.safetensors"
    texts = ["two people dance", "a person sits down"]
    first = MiniLMEncoder(cache_path=path).encode(texts)
    assert path.is_file() and sorted(p.name for p in path.parent.iterdir()) == ["text.safetensors"]  # no temp left

    enc = MiniLMEncoder(cache_path=path)
    calls = count_calls(enc, monkeypatch)
    assert torch.equal(enc.encode(texts[::-1]), first[[1, 0]]) and calls == []
    enc.encode(["a third text"])  # appends; the first entries survive
    assert len(MiniLMEncoder(cache_path=path)._cache) == 3


def test_bad_cache_file(tmp_path):
    bad = tmp_path / "broken.safetensors"
    bad.write_bytes(b"not a safetensors file")
    with pytest.raises(TextEncoderError, match="broken.safetensors"):
        MiniLMEncoder(cache_path=bad)


@pytest.mark.parametrize("texts, err, words", [
    ("two people shake hands", TypeError, "single str"),
    (None, TypeError, "list of str"),
    (["ok", 3], TypeError, r"texts\[1\] must be str"),
    (["ok", b"bytes"], TypeError, r"texts\[1\] must be str"),
    (["ok", ""], ValueError, r"texts\[1\] is an empty"),
    (["   "], ValueError, r"texts\[0\] is an empty"),
])
def test_bad_inputs(minilm, texts, err, words):
    with pytest.raises(err, match=words):
        minilm.encode(texts)


def test_unknown_encoder_lists_known():
    with pytest.raises(ValueError, match="unknown text encoder 'bert'.*minilm.*clip"):
        make_text_encoder("bert")


@pytest.fixture
def empty_hf_cache(tmp_path, monkeypatch):
    from huggingface_hub import constants

    monkeypatch.delenv(CLIP_ENV, raising=False)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "hf"))
    return tmp_path / "hf"


def test_clip_without_weights_explains(empty_hf_cache):
    with pytest.raises(TextEncoderError) as info:
        make_text_encoder("clip")
    msg = str(info.value)
    for part in ("weights=", CLIP_ENV, str(empty_hf_cache), "vit_large_patch14_clip_224.openai", "minilm"):
        assert part in msg


def test_clip_bogus_paths_named(empty_hf_cache, tmp_path, monkeypatch):
    bogus = tmp_path / "nowhere" / "ViT-L-14.safetensors"
    with pytest.raises(TextEncoderError, match=f"{re.escape(str(bogus))}.*weights="):
        ClipEncoder(weights=bogus)
    monkeypatch.setenv(CLIP_ENV, str(bogus))
    with pytest.raises(TextEncoderError, match=f"{re.escape(str(bogus))}.*{CLIP_ENV}"):
        make_text_encoder("clip")
    with pytest.raises(TextEncoderError, match="unknown built-in open_clip model"):
        ClipEncoder(weights=bogus, model_name="hf-hub:laion/some-model")


@pytest.fixture(scope="module")
def tiny_clip_weights(tmp_path_factory):
    """A random-init small open_clip model saved to disk, to run the real loading path without ViT-L/14."""
    import open_clip

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("clip") / "vit-s-32.pt"
    torch.save(open_clip.create_model("ViT-S-32").state_dict(), path)
    return path


def test_clip_loads_local_file_and_encodes(empty_hf_cache, tiny_clip_weights):
    torch.set_num_threads(1)
    enc = make_text_encoder("clip", weights=tiny_clip_weights, model_name="ViT-S-32", quick_gelu=False)
    assert enc.name == "clip" and enc.dim == 384 and enc._model is None  # lazy
    e = enc.encode(["two people shake hands", "a pair shakes hands"])
    assert e.shape == (2, 384) and e.dtype == torch.float32
    torch.testing.assert_close(e.norm(dim=1), torch.ones(2))
    assert not hasattr(enc._model, "visual") and not any(p.requires_grad for p in enc._model.parameters())
    assert torch.equal(ClipEncoder(tiny_clip_weights, model_name="ViT-S-32", quick_gelu=False).encode(
        ["two people shake hands", "a pair shakes hands"]), e)


def test_clip_garbage_weights_named(empty_hf_cache, tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\0" * 64)
    enc = ClipEncoder(weights=junk, model_name="ViT-S-32", quick_gelu=False)
    with pytest.raises(TextEncoderError, match="could not load CLIP weights from " + re.escape(str(junk))):
        enc.encode(["hello"])


def test_clip_default_dim_is_768(empty_hf_cache, tmp_path):
    stub = tmp_path / "stub.pt"
    stub.write_bytes(b"")  # found and checked, never loaded here
    assert ClipEncoder(weights=stub).dim == 768


class _Axes:
    """Each text's unit row from the words it holds: one axis per word of a small vocabulary."""

    dim = 8
    WORDS = ("hands", "shake", "wave", "hello", "arms", "hug", "fists", "bump")

    def encode(self, texts):
        rows = torch.tensor([[float(w in t.split()) for w in self.WORDS] for t in texts]) + 1e-3
        return torch.nn.functional.normalize(rows, dim=-1)


def test_a_prompt_is_read_as_a_phrasing_of_the_group_nearest_it():
    from interagent.model.text import NearestTextEncoder

    groups = {"handshake": ["hands shake", "fists bump", "wave hello"], "hug": ["hands arms hug", "arms hug"]}
    enc = NearestTextEncoder(_Axes(), groups)
    # "hands shake arms" is nearest "hands shake" text by text (cosine 0.82), but the hug group's
    # mean is nearer than the handshake group's (0.56 against 0.47): the group decides, then its
    # nearest phrasing
    ((text, cos),) = enc.nearest(["hands shake arms"])
    assert text == "hands arms hug" and abs(cos - 2 / 3) < 1e-3
    assert enc.nearest(["wave hello there"])[0][0] == "wave hello"
    assert enc.kinds(["hands shake arms", "wave hello there"]) == ["hug", "handshake"]  # the group each is read as
    out = enc.encode(["wave hello there", "shake hands now"])
    torch.testing.assert_close(out, _Axes().encode(["wave hello", "hands shake"]))  # the phrasings' own embeddings, in order
    assert enc.dim == 8 and enc.encode([]).shape == (0, 8)
    with pytest.raises(TypeError, match="must be str"):
        enc.encode([3])
    with pytest.raises(ValueError, match="at least one vocabulary text"):
        NearestTextEncoder(_Axes(), {})


def test_the_default_vocabulary_is_every_training_phrasing_and_the_val_paraphrases_are_new():
    from interagent.model.text import NearestTextEncoder
    from interagent.motion.texts import HELD_OUT, TRAIN, VAL_PARAPHRASES, filled, training_texts

    enc = NearestTextEncoder(_Axes())
    assert enc.vocabulary == training_texts() and len(set(enc.vocabulary)) == len(enc.vocabulary)
    assert sorted(VAL_PARAPHRASES) == sorted(TRAIN) == sorted(HELD_OUT)
    val = {t for _, t in filled(VAL_PARAPHRASES)}
    assert not val & set(training_texts()) and not val & {t for _, t in filled(HELD_OUT)}
