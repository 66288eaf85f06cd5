"""The gesturelet codebook: k-means words over training descriptors and soft binning.

Fitting uses scikit-learn's MiniBatchKMeans on a random subsample (``max_fit_samples``), so the
cost does not grow with the number of training descriptors beyond one assignment pass. Nearest
words are found with one matrix product against precomputed word norms
(``|x - c|² = |x|² - 2 x·c + |c|²``; by differences in a few dimensions) and ``argpartition``.

Soft binning: each descriptor votes for its ``m`` nearest words with weights
``exp(-(d² - d²_min) / (2 σ²))`` normalised to sum 1, σ² the median squared distance of training
descriptors to their nearest word.
"""
from __future__ import annotations

import numpy as np

__all__ = ["Codebook", "histogram"]

# descriptors of at most this many dimensions are compared with their words by differences: there
# the expansion's float32 cancellation (|x|² against 2 x·c) is as large as the distances between
# neighbouring words, and soft weights would follow rounding
DIRECT_DIMS = 4


class Codebook:
    def __init__(self, size: int = 1000, random_state: int | None = 0, max_fit_samples: int = 60_000,
                 batch_size: int = 4096, max_iter: int = 10):
        if int(size) < 1:
            raise ValueError(f"codebook size must be >= 1, got {size}")
        self.size = int(size)
        self.random_state = random_state
        self.max_fit_samples = int(max_fit_samples)
        self.batch_size = int(batch_size)
        self.max_iter = int(max_iter)
        self.centres: np.ndarray | None = None
        self.sigma2: float = 1.0

    # -- fitting ---------------------------------------------------------------------------
    def fit(self, descriptors: np.ndarray) -> "Codebook":
        from sklearn.cluster import MiniBatchKMeans

        x = np.asarray(descriptors, dtype=np.float32)
        if x.ndim != 2 or len(x) == 0:
            raise ValueError("the codebook needs a non-empty (N, d) array of descriptors")
        rng = np.random.default_rng(self.random_state)
        if len(x) > self.max_fit_samples:
            x = x[rng.choice(len(x), self.max_fit_samples, replace=False)]
        k = min(self.size, len(np.unique(x[: min(len(x), 20 * self.size)], axis=0)))
        km = MiniBatchKMeans(n_clusters=k, batch_size=min(self.batch_size, len(x)), n_init=1,
                             max_iter=self.max_iter, init_size=min(len(x), max(3 * k, 1024)),
                             random_state=self.random_state, max_no_improvement=3, reassignment_ratio=0.0)
        km.fit(x)
        self.set_centres(km.cluster_centers_)
        sample = x[rng.choice(len(x), min(len(x), 20_000), replace=False)]
        _, d2 = self.nearest(sample, 1)
        med = float(np.median(d2[:, 0]))
        self.sigma2 = med if med > 1e-12 else 1.0
        return self

    def set_centres(self, centres: np.ndarray, sigma2: float | None = None) -> "Codebook":
        c = np.ascontiguousarray(centres, dtype=np.float32)
        if c.ndim != 2 or not len(c) or not np.isfinite(c).all():
            raise ValueError("codebook centres must be a finite non-empty (K, d) array")
        self.centres = c
        self.centres_t = np.ascontiguousarray(c.T)
        self.norms = (c.astype(np.float64) ** 2).sum(axis=1).astype(np.float32)
        self.size = len(c)
        if sigma2 is not None:
            self.sigma2 = float(sigma2)
        return self

    # -- assignment ------------------------------------------------------------------------
    def nearest(self, x: np.ndarray, m: int, chunk: int = 8192) -> tuple[np.ndarray, np.ndarray]:
        """Indices ``(N, m)`` of the m nearest words and their squared distances, nearest first."""
        if self.centres is None:
            raise RuntimeError("codebook is not fitted")
        x = np.asarray(x, dtype=np.float32)
        m = max(1, min(int(m), self.size))
        n = len(x)
        idx = np.empty((n, m), dtype=np.int64)
        dist = np.empty((n, m), dtype=np.float32)
        for a in range(0, n, chunk):
            xb = x[a:a + chunk]
            if x.shape[1] <= DIRECT_DIMS:
                d2 = xb[:, None, :] - self.centres[None]
                d2 = (d2 * d2).sum(axis=2)
                xx = np.zeros((len(xb), 1), dtype=np.float32)
            else:
                d2 = self.norms - 2.0 * (xb @ self.centres_t)  # |x|² added below (constant per row)
                xx = (xb.astype(np.float32) ** 2).sum(axis=1, keepdims=True)
            if m <= 4:  # successive minima, nearest first: a few passes cost less than a partition
                rows = np.arange(len(xb))
                for j in range(m):
                    i = d2.argmin(axis=1)
                    idx[a:a + chunk, j] = i
                    dist[a:a + chunk, j] = np.maximum(d2[rows, i] + xx[:, 0], 0.0)
                    if j + 1 < m:
                        d2[rows, i] = np.inf
                continue
            i = np.argpartition(d2, m - 1, axis=1)[:, :m]
            dd = np.take_along_axis(d2, i, axis=1)
            o = np.argsort(dd, axis=1)
            idx[a:a + chunk] = np.take_along_axis(i, o, axis=1)
            dist[a:a + chunk] = np.maximum(np.take_along_axis(dd, o, axis=1) + xx, 0.0)
        return idx, dist

    def soft_weights(self, d2: np.ndarray) -> np.ndarray:
        w = np.exp(-(d2 - d2[:, :1]) / (2.0 * self.sigma2))
        return (w / w.sum(axis=1, keepdims=True)).astype(np.float32)

    def assign(self, x: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
        """Soft assignment: word indices ``(N, m)`` and weights ``(N, m)`` summing to 1 per row."""
        idx, d2 = self.nearest(x, m)
        return idx, self.soft_weights(d2)


def histogram(idx: np.ndarray, weights: np.ndarray, size: int, mask: np.ndarray | None = None) -> np.ndarray:
    """L1-normalised bag-of-words histogram ``(size,)`` of soft assignments (rows in ``mask``)."""
    if mask is not None:
        idx, weights = idx[mask], weights[mask]
    h = np.bincount(idx.ravel(), weights=weights.ravel().astype(np.float64), minlength=size)
    s = h.sum()
    return h / s if s > 0 else h
