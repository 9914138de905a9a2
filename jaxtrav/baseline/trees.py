"""Regression trees and forests with the thesis's NaN semantics (ch. 6.1.4), in numpy.

- Splits are greedy and minimise ``|R1| var(R1) + |R2| var(R2)`` (eq. 6.2), i.e. the summed squared error
  of the two children.
- A sample whose split feature is NaN goes into *both* subtrees, in training (it counts in both children's
  variance) and in prediction.
- A prediction averages the values of all the leaves a sample reaches (each leaf counts once), and a forest
  averages its trees.

Trees are stored as flat arrays (children after parents), so prediction is a vectorised sweep over nodes.
"""
from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class Tree:
    """Flat tree. For node i: ``feature[i] == -1`` marks a leaf with ``value[i]``; otherwise samples with
    ``x[feature] <= threshold`` go to ``left[i]``, larger ones to ``right[i]``, NaN to both."""
    feature: np.ndarray     # int32 [n_nodes]
    threshold: np.ndarray   # float64 [n_nodes]
    left: np.ndarray        # int32 [n_nodes]
    right: np.ndarray       # int32 [n_nodes]
    value: np.ndarray       # float64 [n_nodes] (mean label of the samples that reached the node)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """x [n, d] (NaN allowed) -> [n]: mean value of the leaves each sample reaches."""
        x = np.asarray(x, np.float64)
        n = x.shape[0]
        reach = np.zeros((len(self.feature), n), bool)
        reach[0] = True
        total = np.zeros(n)
        count = np.zeros(n)
        for i in range(len(self.feature)):
            r = reach[i]
            if not r.any():
                continue
            f = self.feature[i]
            if f < 0:
                total += np.where(r, self.value[i], 0.0)
                count += r
                continue
            v = x[:, f]
            nan = np.isnan(v)
            with np.errstate(invalid="ignore"):
                go_left = v <= self.threshold[i]
            reach[self.left[i]] |= r & (go_left | nan)
            reach[self.right[i]] |= r & (~go_left | nan)
        return total / np.maximum(count, 1)

    @property
    def n_leaves(self) -> int:
        return int((self.feature < 0).sum())

    def to_arrays(self, prefix: str) -> dict:
        return {f"{prefix}{k}": getattr(self, k) for k in ("feature", "threshold", "left", "right", "value")}

    @staticmethod
    def from_arrays(d: dict, prefix: str) -> "Tree":
        return Tree(*(np.asarray(d[f"{prefix}{k}"]) for k in ("feature", "threshold", "left", "right", "value")))


def best_split(x: np.ndarray, y: np.ndarray, features: np.ndarray, min_leaf: int):
    """Best (feature, threshold, cost) over ``features`` by eq. 6.2 with NaN samples in both children.

    x [n, d], y [n]. Returns (None, None, cost_without_split) if no split lowers the cost.
    """
    base = float(((y - y.mean()) ** 2).sum())
    best = (None, None, base)
    for f in features:
        v = x[:, f]
        nan = np.isnan(v)
        if nan.all():
            continue
        yn = y[nan]
        n_nan, s_nan, q_nan = len(yn), yn.sum(), (yn ** 2).sum()
        order = np.argsort(v[~nan], kind="stable")
        vs, ys = v[~nan][order], y[~nan][order]
        m = len(vs)
        cs, cq = np.cumsum(ys), np.cumsum(ys ** 2)
        # candidate split after position k (left = first k+1 sorted finite values), between distinct values
        k = np.flatnonzero(vs[:-1] < vs[1:])
        if len(k) == 0:
            continue
        nl = k + 1 + n_nan
        nr = m - (k + 1) + n_nan
        ok = (k + 1 >= min_leaf) & (m - (k + 1) >= min_leaf)
        if not ok.any():
            continue
        sl, ql = cs[k] + s_nan, cq[k] + q_nan
        sr, qr = cs[-1] - cs[k] + s_nan, cq[-1] - cq[k] + q_nan
        cost = (ql - sl ** 2 / nl) + (qr - sr ** 2 / nr)       # |R| var(R) summed over both children
        cost = np.where(ok, cost, np.inf)
        j = int(np.argmin(cost))
        if cost[j] < best[2] - 1e-12:
            best = (int(f), float((vs[k[j]] + vs[k[j] + 1]) / 2), float(cost[j]))
    return best


def fit_tree(x: np.ndarray, y: np.ndarray, max_depth: int = 8, min_leaf: int = 5, max_features: int | None = None,
             rng: np.random.Generator | None = None, max_nodes: int = 4095) -> Tree:
    """Grow one tree greedily (breadth first). ``max_features`` random features are tried at each node
    (all when None)."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    rng = rng or np.random.default_rng(0)
    d = x.shape[1]
    feature, threshold, left, right, value = [-1], [0.0], [-1], [-1], [float(y.mean())]
    queue = [(0, np.arange(len(y)), 0)]
    while queue:
        node, idx, depth = queue.pop(0)
        if depth >= max_depth or len(idx) < 2 * min_leaf or len(feature) + 2 > max_nodes:
            continue
        feats = np.arange(d) if max_features is None else rng.choice(d, size=min(max_features, d), replace=False)
        f, t, _ = best_split(x[idx], y[idx], feats, min_leaf)
        if f is None:
            continue
        v = x[idx, f]
        nan = np.isnan(v)
        with np.errstate(invalid="ignore"):
            li, ri = idx[(v <= t) | nan], idx[(v > t) | nan]
        if len(li) == len(idx) or len(ri) == len(idx):   # all NaN-routed: no progress
            continue
        feature[node], threshold[node] = f, t
        for side, sub in (("l", li), ("r", ri)):
            feature.append(-1)
            threshold.append(0.0)
            left.append(-1)
            right.append(-1)
            value.append(float(y[sub].mean()))
            child = len(feature) - 1
            if side == "l":
                left[node] = child
            else:
                right[node] = child
            queue.append((child, sub, depth + 1))
    return Tree(np.asarray(feature, np.int32), np.asarray(threshold), np.asarray(left, np.int32),
                np.asarray(right, np.int32), np.asarray(value))


@dataclasses.dataclass
class Forest:
    """Bagged trees; the prediction is the mean of the trees' predictions."""
    trees: list

    def predict(self, x: np.ndarray) -> np.ndarray:
        return np.mean([t.predict(x) for t in self.trees], axis=0)

    def to_arrays(self, prefix: str) -> dict:
        out = {f"{prefix}n_trees": np.int32(len(self.trees))}
        for i, t in enumerate(self.trees):
            out.update(t.to_arrays(f"{prefix}{i}_"))
        return out

    @staticmethod
    def from_arrays(d: dict, prefix: str) -> "Forest":
        return Forest([Tree.from_arrays(d, f"{prefix}{i}_") for i in range(int(d[f"{prefix}n_trees"]))])


def fit_forest(x: np.ndarray, y: np.ndarray, n_trees: int = 10, max_depth: int = 8, min_leaf: int = 5,
               max_features: int | None = None, seed: int = 0) -> Forest:
    """Bootstrap-aggregated trees (one bootstrap sample each)."""
    rng = np.random.default_rng(seed)
    n = len(y)
    trees = []
    for _ in range(n_trees):
        idx = rng.integers(0, n, n) if n_trees > 1 else np.arange(n)
        trees.append(fit_tree(x[idx], y[idx], max_depth, min_leaf, max_features, rng))
    return Forest(trees)
