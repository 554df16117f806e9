"""The ``learned`` method's model: gradient-boosted regression trees in a safe file.

Training uses scikit-learn's ``HistGradientBoostingRegressor`` (squared error, fixed
seed, no early stopping, so the same data gives the same trees). The fitted trees are
written as plain numeric arrays in a NumPy ``.npz`` (no pickle: loaded with
``allow_pickle=False``) with a JSON header, and evaluated by a small numba kernel, so
loading a model never runs code from the file and needs no scikit-learn internals.

File layout (arrays of the ``.npz``):

- ``header``: UTF-8 JSON bytes: ``format`` (:data:`FORMAT`), ``features`` (the
  feature names in column order; must equal the code's
  :data:`workers.saliency.learned_features.FEATURE_NAMES`), ``baseline``,
  ``training`` (what trained it), and ``sqrt_zero`` where the trees predict
  standardised √time (below).
- ``feature``, ``threshold``, ``left``, ``right``, ``value``, ``leaf``,
  ``missing_left``: the concatenated nodes of every tree (child indices are local to
  a tree); ``tree_start``: the first node of each tree.

Output: the sum of the trees plus ``baseline``; in a model with ``sqrt_zero`` = c
(trained on (√time − mean) / std per mesh), the prediction is turned back into
fixation time up to a per-mesh scale, max(0, s + c)², c being where time 0 lies on the
standardised scale (:func:`workers.saliency.learned_training.fit`). Files without it
predict the trees' sum.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numba as nb
import numpy as np
from numpy.typing import NDArray

FORMAT = "salience-learned-gbt-1"

#: scikit-learn settings of the shipped model (``train-saliency`` uses them).
#: More, smaller steps and larger leaves than scikit-learn's defaults: with only 16
#: meshes per leave-one-out fit the trees must not learn one object's shape
#: (benchmarks/results/learned_experiments.md).
GBT_SETTINGS = {"max_iter": 250, "learning_rate": 0.05, "max_leaf_nodes": 31,
                "min_samples_leaf": 100, "l2_regularization": 1.0, "max_features": 0.5,
                "early_stopping": False, "random_state": 0}


class ModelError(ValueError):
    """A model file is missing, unreadable, of another format or for other features."""


@dataclass
class TreeModel:
    features: list[str]
    baseline: float
    feature: NDArray[np.int64]
    threshold: NDArray[np.float64]
    left: NDArray[np.int64]
    right: NDArray[np.int64]
    value: NDArray[np.float64]
    leaf: NDArray[np.bool_]
    missing_left: NDArray[np.bool_]
    tree_start: NDArray[np.int64]
    training: dict = field(default_factory=dict)
    sqrt_zero: float | None = None

    @classmethod
    def from_sklearn(cls, est, features: list[str], training: dict,
                     sqrt_zero: float | None = None) -> TreeModel:
        parts, starts, offset = [], [], 0
        for (predictor,) in est._predictors:
            nodes = predictor.nodes
            if nodes["is_categorical"].any():
                raise ModelError("categorical splits are not supported")
            parts.append(nodes)
            starts.append(offset)
            offset += len(nodes)
        nodes = np.concatenate(parts)
        return cls(features=list(features),
                   baseline=float(np.ravel(est._baseline_prediction)[0]),
                   feature=nodes["feature_idx"].astype(np.int64),
                   threshold=nodes["num_threshold"].astype(np.float64),
                   left=nodes["left"].astype(np.int64), right=nodes["right"].astype(np.int64),
                   value=nodes["value"].astype(np.float64), leaf=nodes["is_leaf"].astype(bool),
                   missing_left=nodes["missing_go_to_left"].astype(bool),
                   tree_start=np.asarray(starts, dtype=np.int64), training=training,
                   sqrt_zero=sqrt_zero)

    def predict(self, x: NDArray) -> NDArray[np.float64]:
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != len(self.features):
            raise ModelError(f"expected {len(self.features)} feature columns, got {x.shape}")
        s = _predict(x, self.baseline, self.feature, self.threshold, self.left, self.right,
                     self.value, self.leaf, self.missing_left, self.tree_start)
        return s if self.sqrt_zero is None else np.maximum(s + self.sqrt_zero, 0.0) ** 2

    def save(self, path: str | Path) -> None:
        """Write the model; the bytes depend only on its content (fixed zip dates)."""
        head = {"format": FORMAT, "features": self.features, "baseline": self.baseline,
                "training": self.training}
        if self.sqrt_zero is not None:
            head["sqrt_zero"] = self.sqrt_zero
        header = json.dumps(head, sort_keys=True).encode()
        arrays = {"header": np.frombuffer(header, dtype=np.uint8), "feature": self.feature,
                  "threshold": self.threshold, "left": self.left, "right": self.right,
                  "value": self.value, "leaf": self.leaf, "missing_left": self.missing_left,
                  "tree_start": self.tree_start}
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name, arr in arrays.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, buf.getvalue())


def load_model(path: str | Path, expected_features: tuple[str, ...] | None = None) -> TreeModel:
    """Read a model file written by :meth:`TreeModel.save`.

    Raises
    ------
    ModelError
        When the file is missing or unreadable, not this format, or was trained on
        other features than ``expected_features``.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"model file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        header = json.loads(bytes(arrays["header"]).decode())
        if header.get("format") != FORMAT:
            raise ModelError(f"{path} is not a {FORMAT} model")
        n = len(arrays["feature"])
        start = arrays["tree_start"].astype(np.int64)
        model = TreeModel(features=list(header["features"]), baseline=float(header["baseline"]),
                          feature=arrays["feature"].astype(np.int64),
                          threshold=arrays["threshold"].astype(np.float64),
                          left=arrays["left"].astype(np.int64),
                          right=arrays["right"].astype(np.int64),
                          value=arrays["value"].astype(np.float64),
                          leaf=arrays["leaf"].astype(bool),
                          missing_left=arrays["missing_left"].astype(bool), tree_start=start,
                          training=header.get("training", {}),
                          sqrt_zero=(None if header.get("sqrt_zero") is None
                                     else float(header["sqrt_zero"])))
    except ModelError:
        raise
    except Exception as exc:  # zip/npy/JSON/key errors: all mean "not a usable model"
        raise ModelError(f"{path} is not a readable model file ({type(exc).__name__})") from None
    # Structural checks, so a damaged file fails here rather than reading out of bounds.
    sizes = {len(a) for a in (model.threshold, model.left, model.right, model.value,
                              model.leaf, model.missing_left)}
    ends = np.append(start[1:], n) if len(start) else start
    ok = (sizes == {n} and len(start) > 0 and start[0] == 0 and np.all(np.diff(start) > 0)
          and start[-1] < n)
    if ok:
        inner = ~model.leaf
        size = (ends - start)[np.searchsorted(start, np.arange(n), side="right") - 1]
        ok = bool(np.all(model.feature[inner] >= 0)
                  and np.all(model.feature[inner] < len(model.features))
                  and np.all(model.left[inner] < size[inner])
                  and np.all(model.right[inner] < size[inner])
                  and np.all(model.left[inner] > 0) and np.all(model.right[inner] > 0))
    if not ok:
        raise ModelError(f"{path} is a damaged model file (inconsistent trees)")
    # A NaN or infinite leaf, baseline or output shift would turn every map into NaN.
    if not (np.isfinite(model.value).all() and np.isfinite(model.baseline)
            and (model.sqrt_zero is None or np.isfinite(model.sqrt_zero))):
        raise ModelError(f"{path} is a damaged model file (values that are not finite)")
    if expected_features is not None and tuple(model.features) != tuple(expected_features):
        raise ModelError(f"{path} was trained on other features than this version computes; "
                         "retrain it with `salience train-saliency`")
    return model


@nb.njit(cache=True, nogil=True)
def _predict(x, baseline, feature, threshold, left, right, value, leaf, missing_left, start):
    n, k = x.shape[0], len(start)
    out = np.full(n, baseline)
    for i in range(n):
        s = 0.0
        for t in range(k):
            base = start[t]
            node = 0
            while not leaf[base + node]:
                v = x[i, feature[base + node]]
                if np.isnan(v):
                    go_left = missing_left[base + node]
                else:
                    go_left = v <= threshold[base + node]
                node = left[base + node] if go_left else right[base + node]
            s += value[base + node]
        out[i] += s
    return out


__all__ = ["FORMAT", "GBT_SETTINGS", "ModelError", "TreeModel", "load_model"]
