"""Text-to-motion scores of `interagent.evaluation.scores` on embeddings with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from interagent.evaluation.scores import (
    confidence_interval,
    diversity,
    fid,
    kind_precision,
    mm_dist,
    multimodality,
    r_precision,
    replicate,
)


def whitened(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    """(n, d) sample with mean exactly 0 and sample covariance (np.cov) exactly the identity."""
    z = rng.normal(size=(n, d))
    z -= z.mean(0)
    w, v = np.linalg.eigh(np.cov(z, rowvar=False))
    return z @ v @ np.diag(w**-0.5) @ v.T


def test_fid_identical_and_shifted():
    x = np.random.default_rng(0).normal(size=(500, 8)) * np.arange(1, 9)
    assert abs(fid(x, x)) < 1e-6
    c = np.array([0.5, -1.0, 2.0, 0.0, 0.3, 0.0, -0.7, 1.1])
    assert fid(x, x + c) == pytest.approx(np.sum(c**2), rel=1e-6)


def test_fid_analytic_gaussians():
    rng = np.random.default_rng(1)
    d, mu = 6, np.full(6, 0.5)
    a = whitened(rng, 400, d)  # covariance I
    b = 2.0 * whitened(rng, 300, d) + mu  # covariance 4 I, mean mu
    np.testing.assert_allclose(np.cov(b, rowvar=False), 4 * np.eye(d), atol=1e-10)
    # |mu|^2 + tr(I) + tr(4I) - 2 tr(2I) = |mu|^2 + d
    assert fid(a, b) == pytest.approx(np.sum(mu**2) + d, rel=1e-9)
    assert fid(b, a) == pytest.approx(fid(a, b), rel=1e-9)


def test_fid_matches_scipy_sqrtm_on_correlated_sets():
    linalg = pytest.importorskip("scipy.linalg")
    rng = np.random.default_rng(2)
    a = rng.normal(size=(200, 5)) @ rng.normal(size=(5, 5))
    b = rng.normal(size=(150, 5)) @ rng.normal(size=(5, 5)) + 1.0
    sa, sb = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    ref = np.sum((a.mean(0) - b.mean(0)) ** 2) + np.trace(sa + sb - 2 * linalg.sqrtm(sa @ sb).real)
    assert fid(a, b) == pytest.approx(ref, rel=1e-8)


def test_fid_errors():
    with pytest.raises(ValueError, match="at least 2"):
        fid(np.zeros((1, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="dimensions differ"):
        fid(np.zeros((4, 3)), np.zeros((4, 2)))


def test_r_precision_perfect_and_chance():
    rng = np.random.default_rng(3)
    m = rng.normal(size=(96 * 3 + 5, 16))
    np.testing.assert_array_equal(r_precision(m, m.copy()), [1.0, 1.0, 1.0])
    n = 96 * 40
    m, t = rng.normal(size=(n, 16)), rng.normal(size=(n, 16))[rng.permutation(n)]
    rp = r_precision(m, t, rng=np.random.default_rng(4))
    np.testing.assert_allclose(rp, np.arange(1, 4) / 96, atol=0.01)
    assert np.all(np.diff(rp) >= 0)


def test_r_precision_deterministic_default_rng_and_errors():
    rng = np.random.default_rng(5)
    m = rng.normal(size=(200, 4))
    t = m + rng.normal(size=(200, 4))
    np.testing.assert_array_equal(r_precision(m, t, batch=32), r_precision(m, t, batch=32))
    assert r_precision(m, t, batch=32, top_k=5).shape == (5,)
    with pytest.raises(ValueError, match="batch=96"):
        r_precision(m[:50], t[:50])


def test_mm_dist():
    rng = np.random.default_rng(6)
    t = rng.normal(size=(40, 5))
    assert mm_dist(t, t) == 0.0
    c = rng.normal(size=5)
    c *= 2.0 / np.linalg.norm(c)
    assert mm_dist(t + c, t) == pytest.approx(2.0, rel=1e-12)
    with pytest.raises(ValueError, match="same shape"):
        mm_dist(t, t[:10])


def test_diversity_two_points_and_two_clusters():
    # fewer samples than pairs: never a self pair, so two points give exactly their distance
    assert diversity(np.array([[0.0, 0.0], [3.0, 4.0]])) == pytest.approx(5.0)
    # two equal clusters 5 apart, N >= pairs: a random pair crosses with probability about 1/2
    e = np.repeat([[0.0, 0.0], [3.0, 4.0]], 2000, axis=0)
    vals = [diversity(e, rng=np.random.default_rng(s)) for s in range(20)]
    assert np.mean(vals) == pytest.approx(2.5, abs=0.1)
    assert diversity(e, rng=np.random.default_rng(7)) == diversity(e, rng=np.random.default_rng(7))
    with pytest.raises(ValueError, match="N >= 2"):
        diversity(np.zeros((1, 3)))


def test_multimodality():
    rng = np.random.default_rng(8)
    same = np.repeat(rng.normal(size=(7, 1, 4)), 20, axis=1)
    assert multimodality(same) == 0.0
    # each text: two generations at distance 1 (text 0), 2 (text 1), 3 (text 2) -> mean 2
    two = np.zeros((3, 2, 3))
    two[:, 1, 0] = [1.0, 2.0, 3.0]
    assert multimodality(two, rng=rng) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="R >= 2"):
        multimodality(np.zeros((3, 1, 4)))


def test_confidence_interval():
    mean, half = confidence_interval([1.0, 2.0, 3.0, 4.0])
    assert mean == 2.5
    assert half == pytest.approx(1.96 * np.sqrt(1.25) / 2.0)  # population std of 1..4 is sqrt(1.25)
    assert confidence_interval(np.full(20, 0.3)) == (pytest.approx(0.3), pytest.approx(0.0, abs=1e-12))
    with pytest.raises(ValueError, match="at least 2"):
        confidence_interval([1.0])


def test_replicate():
    def fn(rng):
        return {"score": float(rng.normal()), "top": rng.uniform(size=3)}

    out = replicate(fn, replications=20, seed=0)
    assert out["replications"] == 20
    assert isinstance(out["score"]["mean"], float) and isinstance(out["top"]["mean"], list)
    assert len(out["top"]["mean"]) == 3 and len(out["top"]["ci95"]) == 3
    vals = [np.random.default_rng([0, r]).normal() for r in range(20)]
    assert out["score"]["mean"] == pytest.approx(np.mean(vals))
    assert out["score"]["ci95"] == pytest.approx(1.96 * np.std(vals) / np.sqrt(20))
    assert replicate(fn, seed=0) == out
    assert replicate(fn, seed=1)["score"]["mean"] != out["score"]["mean"]
    with pytest.raises(ValueError, match="replications >= 2"):
        replicate(fn, replications=1)


def test_kind_precision():
    rng = np.random.default_rng(9)
    centers = 10.0 * np.eye(4, 8)
    kinds = rng.integers(4, size=2000)
    m = centers[kinds] + 0.1 * rng.normal(size=(2000, 8))
    assert kind_precision(m, centers, kinds) == 1.0
    assert kind_precision(m, centers, rng.permutation(kinds)) == pytest.approx(0.25, abs=0.04)
    with pytest.raises(ValueError, match="kinds_of_motions"):
        kind_precision(m, centers, kinds + 1)


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda x: r_precision(x, np.zeros_like(x), batch=2), "motion_emb"),
        (lambda x: mm_dist(np.zeros_like(x), x), "text_emb"),
        (lambda x: fid(np.zeros_like(x), x), "emb_b"),
        (lambda x: diversity(x), "emb"),
        (lambda x: multimodality(x[None]), "emb_per_text"),
        (lambda x: confidence_interval(x[:, 0]), "values"),
        (lambda x: kind_precision(x, np.zeros((2, 3)), np.zeros(4, dtype=int)), "motion_emb"),
        (lambda x: kind_precision(np.zeros_like(x), x[:2], np.zeros(4, dtype=int)), "text_emb_per_kind"),
        (lambda x: replicate(lambda rng: {"score": x[0, 0]}), "score"),
    ],
)
def test_non_finite_input_names_the_argument(call, name):
    x = np.ones((4, 3))
    x[0, 0] = np.nan
    with pytest.raises(ValueError, match=rf"^{name} contains non-finite"):
        call(x)
