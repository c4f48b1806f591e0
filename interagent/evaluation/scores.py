"""Text-to-motion scores on evaluator embeddings: R-precision, MM-Dist, FID, diversity, multimodality.

The definitions follow the evaluation protocol of Guo et al. 2022 ("Generating Diverse and Natural 3D
Human Motions from Text", HumanML3D) as used by InterGen (Liang et al. 2024): a contrastive
text-motion evaluator maps motions and texts to embeddings of the same dimension D, every score is a
statistic of euclidean distances between those embeddings, and each score is reported as the mean
and 95% confidence interval over 20 replications of the whole evaluation (`replicate`).

Pure numpy; inputs are float arrays, non-finite values raise ValueError naming the argument.
"""

from __future__ import annotations

from typing import Callable

import numpy as np


def _check(name: str, x, ndim: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return a


def _check_pair(motion_emb, text_emb) -> tuple[np.ndarray, np.ndarray]:
    m, t = _check("motion_emb", motion_emb, 2), _check("text_emb", text_emb, 2)
    if m.shape != t.shape:
        raise ValueError(f"motion_emb {m.shape} and text_emb {t.shape} must have the same shape")
    return m, t


def _pairwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, m) euclidean distances between the rows of a (n, D) and b (m, D)."""
    return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)


def r_precision(motion_emb, text_emb, batch: int = 96, top_k: int = 3, rng=None) -> np.ndarray:
    """Top-1..top_k retrieval accuracy of each motion's own text among a batch of texts.

    motion_emb, text_emb: (N, D); text i describes motion i. The pairs are shuffled (rng, a numpy
    Generator, default ``np.random.default_rng(0)``) and cut into consecutive batches of ``batch``
    pairs (the remainder is dropped). In each batch the texts are ranked by euclidean distance to
    each motion (stable sort: ties go to the lower position in the batch); R-precision@k is the share
    of motions whose own text is among the k nearest. InterGen's protocol retrieves "one matching
    text among a batch of 96", hence the default. Returns (top_k,) cumulative accuracies averaged
    over all motions of the full batches.
    """
    m, t = _check_pair(motion_emb, text_emb)
    n = len(m)
    if batch < 1 or top_k < 1 or top_k > batch:
        raise ValueError(f"need 1 <= top_k <= batch, got top_k={top_k}, batch={batch}")
    if n < batch:
        raise ValueError(f"r_precision needs at least batch={batch} motion-text pairs, got N={n}")
    rng = np.random.default_rng(0) if rng is None else rng
    order = rng.permutation(n)[: (n // batch) * batch].reshape(-1, batch)
    hits = np.zeros(top_k)
    for idx in order:
        ranking = np.argsort(_pairwise(m[idx], t[idx]), axis=1, kind="stable")
        rank = np.argmax(ranking == np.arange(batch)[:, None], axis=1)  # position of the true text
        hits += (rank[:, None] < np.arange(1, top_k + 1)[None, :]).sum(axis=0)
    return hits / order.size


def mm_dist(motion_emb, text_emb) -> float:
    """Multimodal distance: mean euclidean distance between motion i and its text i, inputs (N, D)."""
    m, t = _check_pair(motion_emb, text_emb)
    return float(np.linalg.norm(m - t, axis=1).mean())


def _sqrt_psd(s: np.ndarray) -> np.ndarray:
    """Square root of a symmetric positive semi-definite matrix (tiny negative eigenvalues -> 0)."""
    w, v = np.linalg.eigh((s + s.T) / 2)
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def fid(emb_a, emb_b) -> float:
    """Fréchet distance between Gaussians fitted to emb_a (N, D) and emb_b (M, D).

    FID = |mu_a - mu_b|^2 + tr(S_a) + tr(S_b) - 2 tr((S_a S_b)^(1/2)), means and covariances
    ``np.cov(rowvar=False)`` (unbiased) as in the protocol. tr((S_a S_b)^(1/2)) is computed without
    scipy as tr((S_a^(1/2) S_b S_a^(1/2))^(1/2)) (same eigenvalues), with symmetric eigendecompositions
    only, which is stable for singular covariances. Clipped at 0.
    """
    a, b = _check("emb_a", emb_a, 2), _check("emb_b", emb_b, 2)
    if len(a) < 2 or len(b) < 2:
        raise ValueError(f"fid needs at least 2 samples per set, got {len(a)} and {len(b)}")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"emb_a and emb_b dimensions differ: {a.shape[1]} vs {b.shape[1]}")
    sa = np.atleast_2d(np.cov(a, rowvar=False))
    sb = np.atleast_2d(np.cov(b, rowvar=False))
    ra = _sqrt_psd(sa)
    cross = np.trace(_sqrt_psd(ra @ sb @ ra))
    d = float(np.sum((a.mean(0) - b.mean(0)) ** 2) + np.trace(sa) + np.trace(sb) - 2.0 * cross)
    return max(d, 0.0)


def _distinct_pairs(n: int, pairs: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) in [0, n), i uniform, j uniform among the other n - 1 indices."""
    first = rng.integers(n, size=pairs)
    return first, (first + rng.integers(1, n, size=pairs)) % n


def diversity(emb, pairs: int = 300, rng=None) -> float:
    """Mean euclidean distance between ``pairs`` random pairs of embeddings, emb (N, D).

    As in the protocol (InterGen: 300 pairs) when N >= pairs: two independent draws of ``pairs``
    indices without replacement, paired position by position (a sample may meet itself). The
    protocol requires N >= pairs; here, when N < pairs, the first index is drawn with replacement and
    the second uniformly among the other N - 1 samples, so no sample is paired with itself.
    """
    e = _check("emb", emb, 2)
    n = len(e)
    if n < 2 or pairs < 1:
        raise ValueError(f"diversity needs N >= 2 samples and pairs >= 1, got N={n}, pairs={pairs}")
    rng = np.random.default_rng(0) if rng is None else rng
    if n >= pairs:
        i, j = rng.choice(n, pairs, replace=False), rng.choice(n, pairs, replace=False)
    else:
        i, j = _distinct_pairs(n, pairs, rng)
    return float(np.linalg.norm(e[i] - e[j], axis=1).mean())


def multimodality(emb_per_text, pairs: int = 10, rng=None) -> float:
    """Mean distance between generations of the same text, emb_per_text (K, R, D).

    K texts with R generations each (the protocol's mm_num_repeats); for each text ``pairs`` random
    pairs of two distinct generations are drawn (protocol: 10 pairs), and the mean pair distance is
    averaged over texts. Draws are independent per text and with replacement across pairs.
    """
    e = _check("emb_per_text", emb_per_text, 3)
    k, r, _ = e.shape
    if k < 1 or r < 2 or pairs < 1:
        raise ValueError(f"multimodality needs K >= 1 texts, R >= 2 generations, pairs >= 1; got {e.shape}")
    rng = np.random.default_rng(0) if rng is None else rng
    i, j = zip(*(_distinct_pairs(r, pairs, rng) for _ in range(k)))
    rows = np.arange(k)[:, None]
    return float(np.linalg.norm(e[rows, np.stack(i)] - e[rows, np.stack(j)], axis=-1).mean())


def confidence_interval(values) -> tuple[float, float]:
    """(mean, half width of the 95% interval) of n replications, values (n,).

    Half width = 1.96 * std / sqrt(n) with the population std (``np.std``, ddof=0), as the protocol's
    code computes it.
    """
    v = _check("values", values, 1)
    if len(v) < 2:
        raise ValueError(f"confidence_interval needs at least 2 values, got {len(v)}")
    return float(v.mean()), float(1.96 * v.std() / np.sqrt(len(v)))


def replicate(fn: Callable[[np.random.Generator], dict], replications: int = 20, seed: int = 0) -> dict:
    """Run ``fn(rng)`` ``replications`` times (protocol: 20) and summarise every score it returns.

    Replication r gets ``np.random.default_rng([seed, r])``. ``fn`` returns a dict name -> float or
    array (same names and shapes every time). Returns name -> {"mean", "ci95"} (`confidence_interval`,
    element-wise for arrays, which come back as lists) plus "replications": n.
    """
    if replications < 2:
        raise ValueError(f"replicate needs replications >= 2, got {replications}")
    runs = [fn(np.random.default_rng([seed, r])) for r in range(replications)]
    names = list(runs[0])
    if any(list(run) != names for run in runs):
        raise ValueError("fn must return the same score names in every replication")
    out: dict = {}
    for name in names:
        vals = _check(name, [np.asarray(run[name], dtype=np.float64).ravel() for run in runs], 2)
        shape = np.shape(runs[0][name])
        mean, ci = zip(*(confidence_interval(col) for col in vals.T))
        if shape == ():
            out[name] = {"mean": mean[0], "ci95": ci[0]}
        else:
            out[name] = {"mean": np.reshape(mean, shape).tolist(), "ci95": np.reshape(ci, shape).tolist()}
    out["replications"] = replications
    return out


def kind_precision(motion_emb, text_emb_per_kind, kinds_of_motions) -> float:
    """Share of motions whose nearest kind text embedding (euclidean) is the one of their own kind.

    motion_emb (N, D), text_emb_per_kind (K, D), kinds_of_motions (N,) ints in [0, K): a kind-level
    retrieval accuracy (ties go to the lower kind index); chance level is about 1 / K.
    """
    m, t = _check("motion_emb", motion_emb, 2), _check("text_emb_per_kind", text_emb_per_kind, 2)
    kinds = np.asarray(kinds_of_motions)
    if m.shape[1] != t.shape[1]:
        raise ValueError(f"motion_emb and text_emb_per_kind dimensions differ: {m.shape[1]} vs {t.shape[1]}")
    if kinds.shape != (len(m),) or not np.issubdtype(kinds.dtype, np.integer):
        raise ValueError(f"kinds_of_motions must be ({len(m)},) integers, got {kinds.dtype} {kinds.shape}")
    if len(m) == 0 or kinds.min() < 0 or kinds.max() >= len(t):
        raise ValueError(f"kinds_of_motions must be non-empty with values in [0, {len(t)})")
    return float(np.mean(np.argmin(_pairwise(m, t), axis=1) == kinds))
