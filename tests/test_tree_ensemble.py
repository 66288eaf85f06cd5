"""Tree ensembles as arrays: the same probabilities as scikit-learn, through arrays.npz, bad arrays refused."""
import io

import numpy as np
import pytest
from sklearn.ensemble import HistGradientBoostingClassifier

from gesturelets.recognition.tree_ensemble import TreeEnsemble


def _data(n_classes, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(600, 6))
    y = (X[:, 0] > 0).astype(int) + (n_classes > 2) * (X[:, 1] > 0.8)
    X[rng.random(X.shape) < 0.1] = np.nan   # missing values take their learned side
    return X, y


@pytest.mark.parametrize("n_classes", [2, 3])
def test_same_probabilities_as_sklearn(n_classes):
    X, y = _data(n_classes)
    clf = HistGradientBoostingClassifier(max_iter=30, random_state=0).fit(X, y)
    ens = TreeEnsemble.from_sklearn(clf)
    Xt, _ = _data(n_classes, seed=1)
    assert np.allclose(ens.predict_proba(Xt), clf.predict_proba(Xt), atol=1e-10)
    buf = io.BytesIO()
    np.savez(buf, **ens.to_arrays("hgb_"))
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as arrays:
        back = TreeEnsemble.from_arrays(dict(arrays), "hgb_")
    assert np.array_equal(back.predict_proba(Xt), ens.predict_proba(Xt))
    assert list(back.classes) == list(clf.classes_)


def test_bad_arrays_are_refused():
    X, y = _data(3)
    ens = TreeEnsemble.from_sklearn(HistGradientBoostingClassifier(max_iter=3, random_state=0).fit(X, y))
    a = ens.to_arrays()
    with pytest.raises(ValueError, match="arrays roots missing"):
        TreeEnsemble.from_arrays({k: v for k, v in a.items() if k != "roots"})
    bad = dict(a, left=np.where(a["is_leaf"], a["left"], 10 ** 6))
    with pytest.raises(ValueError, match="left child points outside"):
        TreeEnsemble.from_arrays(bad)
    loop = dict(a, right=np.where(a["is_leaf"], a["right"], 0))
    with pytest.raises(ValueError, match="does not come after its parent"):
        TreeEnsemble.from_arrays(loop)
    with pytest.raises(ValueError, match=r"expected \(n, 6\) features"):
        ens.predict_proba(np.zeros((2, 1)))
    with pytest.raises(ValueError, match="a split on a feature outside the 2 inputs"):
        TreeEnsemble.from_arrays(dict(a, n_features=np.array(2)))
