"""A gradient-boosted tree ensemble as plain arrays: saved in a model's ``arrays.npz`` (no pickle),
evaluated by a compiled loop (numba), so the live detector can run a classifier trained with
scikit-learn's ``HistGradientBoostingClassifier`` without unpickling it.

Layout: every tree's nodes one after the other in flat arrays (``feature``, ``threshold``, ``left``,
``right``, ``missing_left``, ``is_leaf``, ``value``; child indices are global), ``roots`` the first
node of each tree, ``tree_class`` the class (output column) each tree adds its leaf value to, and
``baseline`` the per-column starting value. A sample goes left where its feature is at most the
threshold, or, where it is NaN, where ``missing_left`` says (scikit-learn's rule for numerical
splits; categorical splits are not supported). Probabilities: the logistic function of the one
column for two classes, the softmax of the columns for more (scikit-learn's losses).
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["TreeEnsemble", "ARRAY_NAMES"]

ARRAY_NAMES = ("feature", "threshold", "left", "right", "missing_left", "is_leaf", "value", "roots", "tree_class",
               "baseline", "classes", "n_features")


@njit(cache=True)
def _raw(X, feature, threshold, left, right, missing_left, is_leaf, value, roots, tree_class, baseline):
    n = X.shape[0]
    out = np.empty((n, baseline.shape[0]))
    for i in range(n):
        for c in range(baseline.shape[0]):
            out[i, c] = baseline[c]
        for t in range(roots.shape[0]):
            k = roots[t]
            while not is_leaf[k]:
                x = X[i, feature[k]]
                if x != x:  # NaN
                    k = left[k] if missing_left[k] else right[k]
                elif x <= threshold[k]:
                    k = left[k]
                else:
                    k = right[k]
            out[i, tree_class[t]] += value[k]
    return out


class TreeEnsemble:
    """``TreeEnsemble.from_sklearn(clf)``; ``to_arrays()`` / ``from_arrays(d)`` for ``arrays.npz``;
    ``decision_function(X)`` (raw column sums) and ``predict_proba(X)``."""

    def __init__(self, feature, threshold, left, right, missing_left, is_leaf, value, roots, tree_class, baseline,
                 classes, n_features):
        self.feature = np.ascontiguousarray(feature, dtype=np.int64)
        self.threshold = np.ascontiguousarray(threshold, dtype=np.float64)
        self.left = np.ascontiguousarray(left, dtype=np.int64)
        self.right = np.ascontiguousarray(right, dtype=np.int64)
        self.missing_left = np.ascontiguousarray(missing_left, dtype=np.bool_)
        self.is_leaf = np.ascontiguousarray(is_leaf, dtype=np.bool_)
        self.value = np.ascontiguousarray(value, dtype=np.float64)
        self.roots = np.ascontiguousarray(roots, dtype=np.int64)
        self.tree_class = np.ascontiguousarray(tree_class, dtype=np.int64)
        self.baseline = np.ascontiguousarray(baseline, dtype=np.float64).ravel()
        self.classes = np.asarray(classes)
        if self.classes.dtype == object:  # an object array would need pickle in arrays.npz
            self.classes = self.classes.astype(str)
        self.n_features = int(np.asarray(n_features).reshape(-1)[0])
        self._check()

    def _check(self):
        n = len(self.feature)
        for name in ("threshold", "left", "right", "missing_left", "is_leaf", "value"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"tree ensemble: {name} has {len(getattr(self, name))} nodes, feature has {n}")
        if len(self.roots) != len(self.tree_class):
            raise ValueError("tree ensemble: roots and tree_class differ in length")
        inner = ~self.is_leaf
        for name in ("left", "right"):
            child = getattr(self, name)[inner]
            if len(child) and (child.min() < 0 or child.max() >= n):
                raise ValueError(f"tree ensemble: a {name} child points outside the {n} nodes")
        if len(self.roots) and (self.roots.min() < 0 or self.roots.max() >= n):
            raise ValueError("tree ensemble: a root points outside the nodes")
        cols = len(self.baseline)
        if len(self.tree_class) and (self.tree_class.min() < 0 or self.tree_class.max() >= cols):
            raise ValueError(f"tree ensemble: tree_class outside the {cols} output columns")
        if len(self.classes) != (2 if cols == 1 else cols):
            raise ValueError(f"tree ensemble: {len(self.classes)} classes for {cols} output columns")
        if (self.feature[inner] < 0).any() or (self.feature[inner] >= self.n_features).any():
            raise ValueError(f"tree ensemble: a split on a feature outside the {self.n_features} inputs")
        # every path must end: children come after their parent (scikit-learn's node order)
        if (inner.any() and ((self.left[inner] <= np.flatnonzero(inner)).any()
                             or (self.right[inner] <= np.flatnonzero(inner)).any())):
            raise ValueError("tree ensemble: a child does not come after its parent")

    @classmethod
    def from_sklearn(cls, clf) -> "TreeEnsemble":
        """A fitted ``HistGradientBoostingClassifier`` (numerical features only)."""
        feats, thr, lft, rgt, miss, leaf, val, roots, tcls = [], [], [], [], [], [], [], [], []
        offset = 0
        for trees in clf._predictors:
            for c, tree in enumerate(trees):
                nodes = tree.nodes
                if nodes["is_categorical"].any():
                    raise ValueError("tree ensemble: categorical splits are not supported")
                roots.append(offset)
                tcls.append(c)
                feats.append(nodes["feature_idx"])
                thr.append(nodes["num_threshold"])
                lft.append(nodes["left"].astype(np.int64) + offset)
                rgt.append(nodes["right"].astype(np.int64) + offset)
                miss.append(nodes["missing_go_to_left"].astype(bool))
                leaf.append(nodes["is_leaf"].astype(bool))
                val.append(nodes["value"])
                offset += len(nodes)
        return cls(np.concatenate(feats), np.concatenate(thr), np.concatenate(lft), np.concatenate(rgt),
                   np.concatenate(miss), np.concatenate(leaf), np.concatenate(val), np.array(roots),
                   np.array(tcls), np.asarray(clf._baseline_prediction).ravel(), clf.classes_, clf.n_features_in_)

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        return {prefix + n: np.asarray(getattr(self, n)) for n in ARRAY_NAMES}

    @classmethod
    def from_arrays(cls, arrays, prefix: str = "") -> "TreeEnsemble":
        missing = [n for n in ARRAY_NAMES if prefix + n not in arrays]
        if missing:
            raise ValueError(f"tree ensemble: arrays {', '.join(prefix + n for n in missing)} missing")
        return cls(*(arrays[prefix + n] for n in ARRAY_NAMES))

    def decision_function(self, X) -> np.ndarray:
        X = np.ascontiguousarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_features:
            raise ValueError(f"expected (n, {self.n_features}) features, got {X.shape}")
        return _raw(X, self.feature, self.threshold, self.left, self.right, self.missing_left, self.is_leaf,
                    self.value, self.roots, self.tree_class, self.baseline)

    def predict_proba(self, X) -> np.ndarray:
        raw = self.decision_function(X)
        if raw.shape[1] == 1:
            p = 1.0 / (1.0 + np.exp(-raw[:, 0]))
            return np.stack([1 - p, p], axis=1)
        raw = raw - raw.max(axis=1, keepdims=True)
        e = np.exp(raw)
        return e / e.sum(axis=1, keepdims=True)
