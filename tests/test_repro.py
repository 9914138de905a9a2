"""Reproducibility and fault tolerance in separate processes (``pytest -m repro``; also in the default run).

- a run killed with SIGKILL mid-way and continued with ``--resume`` (another process) ends with metrics,
  checkpoint contents and evaluation bit-identical to an uninterrupted run in a separate process: the same
  config and seed give the same bits across processes;
- the tree baseline gives bit-identical files in two processes;
- a corrupt newest checkpoint falls back to the previous one; a corrupt run config fails with a message.
Every subprocess runs under a timeout: a hang is a failure.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxtrav.agents.runner import read_jsonl

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")
TIMEOUT = 400

pytestmark = pytest.mark.repro


def _train_cmd(run: str, *extra) -> list:
    return [sys.executable, str(ROOT / "train.py"), "--config", TINY, "--set", f"run={run}", "--no-progress", *extra]


def _run(cmd, cwd) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT, check=False)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return res


def _rows(run_dir: Path) -> list:
    return read_jsonl(run_dir / "metrics.jsonl", drop=("time_s",))


def _params(run_dir: Path):
    import jax

    from jaxtrav.agents.runner import load_params
    _, _, params, _ = load_params(run_dir)
    return [np.asarray(x) for x in jax.tree.leaves(params)]


def _eval(run_dir: Path) -> dict:
    d = json.loads((run_dir / "eval.json").read_text())
    for k in ("train_time_s", "wall_s", "eval_time_s", "run"):
        d.pop(k)
    return d


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """The tiny config trained from scratch in one process (``a``), and again in a second process that is
    killed with SIGKILL once its first checkpoint exists and then resumed in a third (``killed``)."""
    cwd = tmp_path_factory.mktemp("repro")
    _run(_train_cmd("a"), cwd)
    run_dir = cwd / "checkpoints" / "killed"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(_train_cmd("killed"), cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.time()
    try:
        # Kill it mid-way: once the first checkpoint exists and before the last one.
        while not (run_dir / "state" / "20").exists():
            assert proc.poll() is None, "training ended before it could be killed"
            assert time.time() - t0 < TIMEOUT, "no checkpoint appeared"
            time.sleep(0.2)
        time.sleep(1.0)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    assert not (run_dir / "eval.json").exists(), "the run finished before the kill"
    assert len(_rows(run_dir)) < 5, "the run finished before the kill"
    _run(_train_cmd("killed", "--resume"), cwd)
    return cwd / "checkpoints"


def test_sigkill_then_resume_matches_an_uninterrupted_run_bit_for_bit(two_runs):
    """Also the two-process check: the reference and the resumed run never shared a process, so equal
    metrics, checkpoint contents and evaluations mean the same config and seed give the same bits."""
    a, k = two_runs / "a", two_runs / "killed"
    assert _rows(k) == _rows(a)
    pa, pk = _params(a), _params(k)
    assert len(pa) == len(pk) > 0
    for x, y in zip(pa, pk):
        np.testing.assert_array_equal(x, y)
    assert _eval(k) == _eval(a)


def test_corrupt_newest_checkpoint_falls_back_to_the_previous(two_runs, tmp_path):
    import shutil

    from jaxtrav.agents.runner import checkpoint_manager, load_params
    run = tmp_path / "copy"
    shutil.copytree(two_runs / "a", run)
    mngr = checkpoint_manager(run, 2)
    newest = max(mngr.all_steps())
    # Damage every data file of the newest step, as a kill during a non-atomic write would.
    for f in (run / "state" / str(newest)).rglob("*"):
        if f.is_file() and f.stat().st_size > 0:
            f.write_bytes(f.read_bytes()[: f.stat().st_size // 3])
    _, _, params, _ = load_params(run)       # falls back to the previous step
    assert params is not None


def test_corrupt_run_config_is_reported(two_runs, tmp_path):
    import shutil

    from jaxtrav.agents.runner import RunError, load_params
    run = tmp_path / "checkpoints" / "bad"
    shutil.copytree(two_runs / "a", run)
    (run / "config.json").write_text("{ not json")
    with pytest.raises(RunError, match="config.json"):
        load_params(run)
    before = sorted(p.name for p in (run / "state").iterdir())
    res = subprocess.run(_train_cmd("bad", "--resume"), cwd=tmp_path, capture_output=True, text=True, timeout=TIMEOUT,
                         check=False)
    assert res.returncode == 2 and "config.json" in res.stderr and "corrupt" in res.stderr, res.stderr[-2000:]
    assert sorted(p.name for p in (run / "state").iterdir()) == before       # nothing touched


def test_tree_baseline_same_bits_in_two_processes(tmp_path):
    """The tree pipeline (record, annotate, fit forests, Q_EX) at a tiny size, twice, in two processes."""
    sets = ["per_family=1", "repeats=1", "record_decisions=12", "qex_episodes=4096", "forest.n_trees=3",
            "forest.max_depth=5", "raw_forest.n_trees=2", "raw_forest.max_depth=5"]
    for name in ("ta", "tb"):
        cmd = [sys.executable, str(ROOT / "train.py"), "--config", str(ROOT / "configs" / "tree_baseline.yaml"),
               "--set", f"run={name}", *sets]
        _run(cmd, tmp_path)
    a, b = tmp_path / "checkpoints" / "ta", tmp_path / "checkpoints" / "tb"
    files = sorted(p.name for p in a.glob("*.npz"))
    assert "trees_model4.npz" in files and files == sorted(p.name for p in b.glob("*.npz"))
    for f in files:
        with np.load(a / f) as x, np.load(b / f) as y:
            assert sorted(x.files) == sorted(y.files), f
            for k in x.files:
                np.testing.assert_array_equal(x[k], y[k], err_msg=f"{f}:{k}")
