"""The tree baseline: annotator rules, a small end-to-end fit that beats a random choice, and the same fit
bit for bit through train.py in a subprocess."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxtrav.baseline.pipeline import TreeBaselineConfig, label_outcomes, nan_labels, train
from jaxtrav.config import ConfigError, SensingConfig, load

CFG = TreeBaselineConfig()
ROOT = Path(__file__).resolve().parents[1]
# A tiny pipeline as --set overrides of configs/tree_baseline.yaml, so that train.py in a subprocess can
# rerun exactly the run of the small_run fixture.
TREE_SMALL_SETS = ("per_family=1", "repeats=1", "record_decisions=16", "qex_episodes=8192", "forest.n_trees=5",
                   "forest.max_depth=6", "forest.min_leaf=3", "raw_forest.n_trees=2", "raw_forest.max_depth=5")


def test_labels_follow_the_thesis_scheme():
    out = {"progress": np.array([[0.60, 0.55, 0.59, 0.10]]), "max_pitch": np.zeros((1, 4)),
           "max_roll": np.zeros((1, 4)), "crash": np.array([[False, True, False, False]])}
    np.testing.assert_array_equal(label_outcomes(out, CFG)[0], [1.0, -1.0, 1.0, 0.0])
    out["progress"] = np.array([[0.60, 0.55, 0.52, 0.10]])
    out["crash"][:] = False
    np.testing.assert_array_equal(label_outcomes(out, CFG)[0], [1.0, 0.5, 0.5, 0.0])
    out["crash"][:] = True                                    # a cliff: every configuration unacceptable
    np.testing.assert_array_equal(label_outcomes(out, CFG)[0], [-1.0] * 4)
    out = {"progress": np.array([[0.6, 0.6, 0.6, 0.6]]), "max_pitch": np.array([[0.0, 1.35, 0.0, 0.0]]),
           "max_roll": np.zeros((1, 4)), "crash": np.zeros((1, 4), bool)}
    assert label_outcomes(out, CFG)[0, 1] == 0.0                # 1 rad of pitch beyond comfort costs 0.5


def _sample(dem, true, hazard=None):
    f = np.zeros((1, 210))
    f[0, :100] = dem.reshape(-1)
    priv = np.zeros((1, 200))
    priv[0, :100] = true.reshape(-1)
    if hazard is not None:
        priv[0, 100:] = hazard.reshape(-1)
    return f, priv


def test_nan_labels_measure_how_much_the_missing_cells_matter():
    s = SensingConfig()
    flat = np.zeros((20, 5))
    f, p = _sample(flat, flat)
    assert nan_labels(f, p, CFG, s)[0] == -0.5                 # nothing missing
    dem = flat.copy()
    dem[11, 0] = np.nan                                         # one harmless unknown cell
    f, p = _sample(dem, flat)
    assert -0.5 < nan_labels(f, p, CFG, s)[0] < CFG.eps
    pit = np.zeros((20, 5), bool)
    pit[11:, :] = True
    dem = flat.copy()
    dem[11:16, :] = np.nan                                      # the same kind of gap hides a pit
    true = np.where(pit, -0.8, 0.0)
    f, p = _sample(dem, true, pit)
    assert nan_labels(f, p, CFG, s)[0] >= CFG.eps
    dem = np.full((20, 5), np.nan)
    dem[:10] = 0.0
    f, p = _sample(dem, true, pit)
    assert nan_labels(f, p, CFG, s)[0] == 1.0                   # nothing known ahead


def test_tree_config_file_loads_and_bad_keys_fail():
    cfg = load(TreeBaselineConfig, Path(__file__).parent.parent / "configs" / "tree_baseline.yaml")
    assert cfg.eps == 0.25
    with pytest.raises(ConfigError, match="forest.n_trees"):
        load(TreeBaselineConfig, None, ["forest.n_trees=0"])
    with pytest.raises(ConfigError, match="qex_epsiodes"):
        load(TreeBaselineConfig, None, ["qex_epsiodes=10"])


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """The tiny tree pipeline twice: through train.py in a subprocess, and in this process beside it (most of a
    run is single-threaded compilation, which the subprocess cannot load from the persistent cache: the native
    backend's programs call back into Python); the subprocess may still run while the module's other tests do.
    Returns (run dir, train result, subprocess, its run dir)."""
    cfg = load(TreeBaselineConfig, ROOT / "configs" / "tree_baseline.yaml", list(TREE_SMALL_SETS))
    root = tmp_path_factory.mktemp("tree")
    cmd = [sys.executable, str(ROOT / "train.py"), "--config", str(ROOT / "configs" / "tree_baseline.yaml"),
           "--set", "run=tb", *TREE_SMALL_SETS]
    with open(root / "subprocess.log", "w") as log:
        proc = subprocess.Popen(cmd, cwd=root, stdout=log, stderr=subprocess.STDOUT, text=True)
    try:
        res = train(cfg, root / "small", log=lambda m: None)
        yield root / "small", res, proc, root
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_small_fit_beats_a_random_choice_on_held_out_states(small_run):
    out, res = small_run[:2]
    model, test = res["models"]["model4"], res["test"]
    q, _ = model.q_values(test["f"])
    chosen = test["labels"][np.arange(len(q)), q.argmax(1)]
    assert chosen.mean() > test["labels"].mean(1).mean() + 0.02
    for name in ("trees_model4.npz", "trees_raw.npz", "dataset_train.npz", "dataset_test.npz", "config.json"):
        assert (out / name).exists()


def test_offline_eval_reports_the_thesis_metrics(small_run):
    from jaxtrav.compare.offline import evaluate_tree
    res = evaluate_tree(small_run[0])
    for k in ("optimal_pct", "suboptimal_pct", "incorrect_pct", "incorrect3_pct", "probes_mean_qex",
              "probes_mean_random"):
        assert k in res
    assert abs(res["optimal_pct"] + res["suboptimal_pct"] + res["incorrect_pct"] - 100) < 1e-6


def test_incorrect_three_in_a_row_counts_runs_within_an_episode():
    from jaxtrav.eval.metrics import incorrect_in_a_row
    cat = np.array([0, 0, 0, 0, 2, 0, 0, 0, 0])
    episode = np.array([0, 0, 0, 0, 0, 1, 1, 2, 2])
    step = np.array([0, 1, 2, 3, 4, 0, 1, 0, 1])
    np.testing.assert_array_equal(incorrect_in_a_row(cat, episode, step),
                                  [0, 0, 1, 1, 0, 0, 0, 0, 0])


@pytest.mark.repro
def test_tree_baseline_same_bits_in_two_processes(small_run):
    """The tiny tree pipeline (record, annotate, fit forests, Q_EX) through train.py in a subprocess gives the
    same files, bit for bit, as the same config trained in this process (small_run)."""
    a, _, proc, root = small_run
    try:
        proc.wait(timeout=600)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    log = (root / "subprocess.log").read_text()
    assert proc.returncode == 0, log[-6000:]
    b = root / "checkpoints" / "tb"
    files = sorted(p.name for p in a.glob("*.npz"))
    assert "trees_model4.npz" in files and files == sorted(p.name for p in b.glob("*.npz"))
    for f in files:
        with np.load(a / f) as x, np.load(b / f) as y:
            assert sorted(x.files) == sorted(y.files), f
            for k in x.files:
                np.testing.assert_array_equal(x[k], y[k], err_msg=f"{f}:{k}")
