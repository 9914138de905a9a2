"""Regression trees with the thesis's NaN semantics, on small hand-made data."""
import numpy as np

from jaxtrav.baseline.trees import Tree, best_split, fit_forest, fit_tree

nan = np.nan


def test_split_minimises_summed_squared_error():
    x = np.array([[0.0], [1.0], [2.0], [3.0]])
    y = np.array([0.0, 0.0, 1.0, 1.0])
    f, t, cost = best_split(x, y, np.array([0]), min_leaf=1)
    assert f == 0 and t == 1.5 and cost == 0.0


def test_nan_sample_counts_in_both_children_when_splitting():
    # The NaN sample (label 0.5) enters both children's variance.
    x = np.array([[0.0], [1.0], [2.0], [3.0], [nan]])
    y = np.array([0.0, 0.0, 1.0, 1.0, 0.5])
    f, t, cost = best_split(x, y, np.array([0]), min_leaf=1)
    assert f == 0 and t == 1.5
    left = np.array([0.0, 0.0, 0.5])
    right = np.array([1.0, 1.0, 0.5])
    assert np.isclose(cost, ((left - left.mean()) ** 2).sum() + ((right - right.mean()) ** 2).sum())
    # A NaN sample far from both sides makes every split worse than none: no split.
    y[-1] = 10.0
    assert best_split(x, y, np.array([0]), min_leaf=1)[0] is None


def test_nan_goes_both_ways_and_prediction_averages_the_leaves():
    x = np.array([[0.0], [1.0], [2.0], [3.0]] * 3)
    y = np.array([0.0, 0.0, 1.0, 1.0] * 3)
    tree = fit_tree(x, y, max_depth=1, min_leaf=1)
    assert tree.n_leaves == 2
    pred = tree.predict(np.array([[0.5], [2.5], [nan]]))
    np.testing.assert_allclose(pred, [0.0, 1.0, 0.5])


def test_nan_in_two_levels_reaches_every_leaf_below():
    # A hand-built tree: root splits feature 0 at 0; each child splits feature 1 at 0.
    t = Tree(feature=np.array([0, 1, 1, -1, -1, -1, -1], np.int32), threshold=np.zeros(7),
             left=np.array([1, 3, 5, -1, -1, -1, -1], np.int32), right=np.array([2, 4, 6, -1, -1, -1, -1], np.int32),
             value=np.array([0, 0, 0, 1.0, 2.0, 3.0, 4.0]))
    pred = t.predict(np.array([[-1, -1], [1, 1], [nan, -1], [-1, nan], [nan, nan]]))
    np.testing.assert_allclose(pred, [1.0, 4.0, (1 + 3) / 2, (1 + 2) / 2, (1 + 2 + 3 + 4) / 4])


def test_forest_learns_a_step_function_with_missing_inputs():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (400, 3))
    y = (x[:, 0] > 0).astype(float) + 0.5 * (x[:, 1] > 0.5)
    x_missing = x.copy()
    x_missing[rng.random(400) < 0.2, 2] = nan            # an irrelevant feature, often missing
    forest = fit_forest(x_missing, y, n_trees=5, max_depth=4, min_leaf=3, seed=0)
    xt = rng.uniform(-1, 1, (200, 3))
    xt[::3, 2] = nan
    yt = (xt[:, 0] > 0).astype(float) + 0.5 * (xt[:, 1] > 0.5)
    assert np.mean(np.abs(forest.predict(xt) - yt)) < 0.1
    arrays = forest.to_arrays("q_")
    from jaxtrav.baseline.trees import Forest
    np.testing.assert_array_equal(Forest.from_arrays(arrays, "q_").predict(xt), forest.predict(xt))
