"""Reproducibility and fault tolerance in separate processes (``pytest -m repro``; also in the default run).

One module fixture trains ``configs/tiny.yaml``'s learner (five chunks of 30 iterations) twice, each in its own
process (run concurrently to save wall time; results do not depend on the load):

- ``a``: uninterrupted, keeping every checkpoint;
- ``killed``: SIGKILLed once its first two checkpoints exist; those two are copied aside (what one
  uninterrupted process computed up to there), then its newest checkpoint is damaged (every data file
  truncated, as a torn write or a bad disk would leave it), and it is continued with ``--resume`` in a third
  process, which must say that checkpoint N is unreadable and that it resumed from N - chunk.

The checks:

- two processes compute the same bits: the checkpoints ``killed`` wrote before the kill equal ``a``'s at the
  same iterations; and ``killed``, after the kill, the damaged checkpoint and the resume, ends equal to
  ``a``: the WHOLE saved training state of every checkpoint compared (params, target params, optimiser
  state, replay buffer, env states, PRNG keys: every leaf of the orbax pytree under ``state/<iteration>/``,
  compared leaf by leaf: same tree, dtype, shape and bytes; a failure names the leaf paths), the metric rows
  saved with each checkpoint, ``metrics.jsonl`` and ``eval.json`` (wall-clock times aside);
- a damaged newest checkpoint: ``--resume`` falls back to the previous one and says which (above); in
  process, ``runs.restore`` and ``load_rl`` on a copy of ``a`` with its final checkpoint damaged return
  exactly the state saved at the step before;
- a corrupt run config fails with a message naming the file, and touches nothing;
Every subprocess runs under a timeout: a hang is a failure.
"""
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxtrav.agents.runner import WALL_CLOCK_KEYS
from jaxtrav.runs import read_jsonl

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")
TIMEOUT = 600        # seconds per subprocess (a run takes 1.5 to 3.5 min here, two at once on 2 cores)
ENV = dict(os.environ, PYTHONUNBUFFERED="1")
# Wall-clock seconds in metric rows and eval.json, which no two runs share; every other key must match. A new
# wall-clock key makes the test fail naming it: add it to runner.WALL_CLOCK_KEYS.
WALL_CLOCK = WALL_CLOCK_KEYS

pytestmark = pytest.mark.repro


# Every run keeps its best-checked iterate (checked every chunk), so that the kept iterate saved beside the
# training state is resumed and compared bit for bit too.
SELECT = ("eval.select=best", "eval.greedy_every=1")
# And trains tiny.yaml's learner for five chunks of 30 iterations rather than of 60: half the stepping, the same
# chunks to kill, damage and resume. (Compilation is most of a process's time and cannot be shared: the native
# backend's programs call back into Python, so jax never writes them to the persistent cache.)
SHORT = ("agent.iterations=150", "chunk_iters=30")


def _train_cmd(run: str, *extra, sets: tuple = ()) -> list:
    """train.py on the tiny config; ``sets``: more KEY=VALUE overrides (one ``--set`` list: a second
    ``--set`` would replace the first)."""
    return [sys.executable, str(ROOT / "train.py"), "--config", TINY, "--set", f"run={run}", *SELECT, *SHORT, *sets,
            "--no-progress", *extra]


def _run(cmd, cwd) -> subprocess.CompletedProcess:
    res = subprocess.run(cmd, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=TIMEOUT, check=False)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return res


class _Proc:
    """A subprocess in its own session, its output in a log file (no pipe to fill), under ``TIMEOUT``."""

    def __init__(self, cmd, cwd: Path, name: str):
        self.name, self.log = name, cwd / f"{name}.log"
        self._f = open(self.log, "w")
        self.p = subprocess.Popen(cmd, cwd=cwd, env=ENV, stdout=self._f, stderr=subprocess.STDOUT,
                                  start_new_session=True)
        self.t0 = time.monotonic()

    def output(self) -> str:
        self._f.flush()
        return self.log.read_text()

    def check_alive(self) -> None:
        assert self.p.poll() is None, f"{self.name} ended early (rc {self.p.returncode}):\n{self.output()[-3000:]}"
        if time.monotonic() - self.t0 > TIMEOUT:
            self.kill()
            pytest.fail(f"{self.name}: still running after {TIMEOUT} s (a hang?)\n{self.output()[-3000:]}")

    def kill(self) -> None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGKILL)
        self.p.wait(timeout=60)
        self._f.close()

    def finish(self) -> str:
        """Wait for a successful exit; the process's output."""
        try:
            rc = self.p.wait(timeout=max(1.0, TIMEOUT - (time.monotonic() - self.t0)))
        except subprocess.TimeoutExpired:
            self.kill()
            pytest.fail(f"{self.name}: still running after {TIMEOUT} s (a hang?)\n{self.output()[-3000:]}")
        self._f.close()
        out = self.log.read_text()
        assert rc == 0, f"{self.name}: exit status {rc}\n{out[-3000:]}"
        return out


# ------------------------------------------------------------------------------------------ saved state

def _steps(run_dir: Path) -> list:
    """The finished checkpoint steps of a run (orbax writes a step under a temporary name, then renames it)."""
    return sorted(int(p.name) for p in (run_dir / "state").iterdir() if p.name.isdigit())


def _checkpoint(run_dir: Path, step: int) -> tuple:
    """(state, metric rows, kept iterate) saved at ``step``, restored without a template: the pytrees as
    orbax saved them."""
    import orbax.checkpoint as ocp

    from jaxtrav.runs import checkpoint_manager
    mngr = checkpoint_manager(run_dir, 100)
    try:
        got = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(),
                                                         rows=ocp.args.JsonRestore(),
                                                         kept=ocp.args.StandardRestore()))
    finally:
        mngr.close()
    return got["state"], _untimed(list(got["rows"])), got["kept"]


def _tree_diffs(x, y) -> list:
    """Every difference between two pytrees of arrays, by leaf path: missing leaves, tree structure, dtype,
    shape, and values (np.array_equal, NaN equal to NaN) or, where those are equal, bits."""
    import jax
    fx, tx = jax.tree_util.tree_flatten_with_path(x)
    fy, ty = jax.tree_util.tree_flatten_with_path(y)
    lx = {jax.tree_util.keystr(p): np.asarray(v) for p, v in fx}
    ly = {jax.tree_util.keystr(p): np.asarray(v) for p, v in fy}
    out = [f"{p}: only in the first" for p in sorted(lx.keys() - ly.keys())]
    out += [f"{p}: only in the second" for p in sorted(ly.keys() - lx.keys())]
    if not out and tx != ty:
        out.append(f"tree structure differs:\n  {tx}\n  {ty}")
    for p in sorted(lx.keys() & ly.keys()):
        u, v = lx[p], ly[p]
        if u.dtype != v.dtype or u.shape != v.shape:
            out.append(f"{p}: {u.dtype}{list(u.shape)} vs {v.dtype}{list(v.shape)}")
        elif not np.array_equal(u, v, equal_nan=bool(np.issubdtype(u.dtype, np.inexact))):
            same = u == v
            if np.issubdtype(u.dtype, np.inexact):
                same |= np.isnan(u) & np.isnan(v)
            out.append(f"{p}: {int(same.size - same.sum())} of {u.size} values differ")
        elif u.tobytes() != v.tobytes():
            out.append(f"{p}: equal values, different bits (signed zeros or NaN payloads)")
    return out


def _assert_same_tree(x, y, what: str) -> None:
    d = _tree_diffs(x, y)
    assert not d, f"{what}: {len(d)} differences:\n" + "\n".join(d[:40])


def _assert_whole_train_state(state, step: int, what: str) -> None:
    """The saved pytree holds every field of the train state (nothing left out of the comparison)."""
    from jaxtrav.agents.dqn import TrainState
    assert sorted(state) == sorted(f.name for f in dataclasses.fields(TrainState)), what
    assert np.all(np.asarray(state["iteration"]) == step), f"{what}: iteration {state['iteration']}"


def _damage(step_dir: Path) -> None:
    """Truncate every data file of a checkpoint step to a third, as a torn write or a bad disk would."""
    for f in step_dir.rglob("*"):
        if f.is_file() and f.stat().st_size > 0:
            f.write_bytes(f.read_bytes()[: f.stat().st_size // 3])


def _untimed(x):
    """JSON data without its wall-clock keys (at any depth)."""
    if isinstance(x, dict):
        return {k: _untimed(v) for k, v in x.items() if k not in WALL_CLOCK}
    if isinstance(x, list):
        return [_untimed(v) for v in x]
    return x


def _json_diffs(x, y, path="") -> list:
    """Every difference between two JSON values, by path (NaN equal to NaN)."""
    if isinstance(x, dict) and isinstance(y, dict):
        out = [f"{path}.{k}: only in the {'first' if k in x else 'second'}" for k in sorted(x.keys() ^ y.keys())]
        return out + [d for k in sorted(x.keys() & y.keys()) for d in _json_diffs(x[k], y[k], f"{path}.{k}")]
    if isinstance(x, list) and isinstance(y, list):
        if len(x) != len(y):
            return [f"{path}: {len(x)} vs {len(y)} items"]
        return [d for i, (u, v) in enumerate(zip(x, y)) for d in _json_diffs(u, v, f"{path}[{i}]")]
    nan = isinstance(x, float) and isinstance(y, float) and x != x and y != y
    return [] if x == y or nan else [f"{path}: {x!r} vs {y!r}"]


def _assert_same_json(x, y, what: str) -> None:
    d = _json_diffs(x, y)
    assert not d, f"{what}: {len(d)} differences:\n" + "\n".join(d[:40])


def _rows(run_dir: Path) -> list:
    return _untimed(read_jsonl(run_dir / "metrics.jsonl"))


def _eval(run_dir: Path) -> dict:
    d = _untimed(json.loads((run_dir / "eval.json").read_text()))
    d.pop("run", None)          # the run's name
    return d


def _assert_same_checkpoints(x: Path, y: Path) -> None:
    """Every checkpoint ``y`` holds is in ``x`` and bit-identical there: the whole saved state, the kept
    iterate and the metric rows."""
    steps = _steps(y)
    assert steps and set(steps) <= set(_steps(x)), (_steps(x), steps)
    for step in steps:
        (sx, rx, kx), (sy, ry, ky) = _checkpoint(x, step), _checkpoint(y, step)
        _assert_whole_train_state(sx, step, f"{x.name} step {step}")
        _assert_same_tree(sx, sy, f"state/{step}: {x.name} vs {y.name}")
        _assert_same_tree(kx, ky, f"state/{step} kept iterate: {x.name} vs {y.name}")
        _assert_same_json(rx, ry, f"state/{step} metric rows: {x.name} vs {y.name}")


def _assert_same_run(x: Path, y: Path) -> None:
    """Two finished runs are bit-identical: every checkpoint ``y`` retains (as in
    :func:`_assert_same_checkpoints`), metrics.jsonl and eval.json."""
    _assert_same_checkpoints(x, y)
    _assert_same_json(_rows(x), _rows(y), f"metrics.jsonl: {x.name} vs {y.name}")
    _assert_same_json(_eval(x), _eval(y), f"eval.json: {x.name} vs {y.name}")


# ------------------------------------------------------------------------------------------ the runs

@dataclasses.dataclass
class Runs:
    root: Path               # .../checkpoints
    before_kill: Path        # a copy of ``killed`` as the kill left it (its two checkpoints whole)
    iterations: int
    chunk: int
    killed_at: int           # newest checkpoint when the run was killed (then damaged)
    resume_log: str


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Runs:
    """``a`` trained from scratch in one process, keeping every checkpoint; ``killed`` in a second, SIGKILLed
    once two checkpoints exist, copied aside, its newest checkpoint damaged, then resumed in a third."""
    from jaxtrav.agents.runner import RLConfig
    from jaxtrav.config import load
    cfg = load(RLConfig, TINY, list(SELECT + SHORT))
    chunk, iters = cfg.chunk_iters, cfg.agent.iterations
    assert cfg.keep_checkpoints >= 2 and iters >= 4 * chunk, "tiny.yaml with SHORT no longer suits this test"
    cwd = tmp_path_factory.mktemp("repro")
    run_dir = cwd / "checkpoints" / "killed"
    procs = []
    try:
        killed = _Proc(_train_cmd("killed"), cwd, "killed")
        procs.append(killed)
        # ``a`` runs beside it (each process compiles its own programs, one a core), keeping every checkpoint,
        # so that the ones ``killed`` wrote before the kill can be compared.
        procs.append(_Proc(_train_cmd("a", sets=(f"keep_checkpoints={iters // chunk}",)), cwd, "a"))
        # Kill it mid-way: once its first two checkpoints exist (the second to damage, the first to fall
        # back on), and before its last.
        # (metrics.jsonl is replaced whole after each save: read while the run writes, it is never torn)
        while not ((run_dir / "state" / str(2 * chunk)).exists() and (run_dir / "metrics.jsonl").exists()
                   and len(_rows(run_dir)) >= 2):
            killed.check_alive()
            time.sleep(0.2)
        time.sleep(1.0)
        killed.kill()
        steps = _steps(run_dir)
        newest = steps[-1]
        assert newest < iters and not (run_dir / "eval.json").exists(), f"the run finished before the kill: {steps}"
        assert len(_rows(run_dir)) < iters // chunk
        assert newest - chunk in steps, steps
        # The kill left the newest checkpoint whole ...
        state, rows, _ = _checkpoint(run_dir, newest)
        _assert_whole_train_state(state, newest, f"killed step {newest}")
        assert [r["iteration"] for r in rows] == list(range(chunk, newest + 1, chunk))
        del state
        before_kill = cwd / "before_kill"
        shutil.copytree(run_dir, before_kill)
        # ... which is now damaged: the resume must fall back to the one before.
        _damage(run_dir / "state" / str(newest))
        procs.append(_Proc(_train_cmd("killed", "--resume"), cwd, "resume"))
        logs = [p.finish() for p in procs[1:]]
    finally:
        for p in procs:
            p.kill()
    return Runs(cwd / "checkpoints", before_kill, iters, chunk, newest, logs[-1])


def test_two_processes_compute_the_same_bits(runs):
    """The same config and seed in two processes give the same bits: every leaf of the saved train state of
    the two checkpoints ``killed`` wrote before the kill equals ``a``'s, and so do its metric rows so far."""
    assert _steps(runs.before_kill) == [runs.killed_at - runs.chunk, runs.killed_at]
    _assert_same_checkpoints(runs.root / "a", runs.before_kill)
    before, a = _rows(runs.before_kill), _rows(runs.root / "a")
    assert len(before) >= 2
    _assert_same_json(a[:len(before)], before, "metrics.jsonl: a vs killed before the kill")


def test_sigkill_damaged_checkpoint_and_resume_match_an_uninterrupted_run_bit_for_bit(runs):
    """Killed mid-way, its newest checkpoint damaged, resumed from the one before in another process: it ends
    bit-identical to the uninterrupted run (so it replayed exactly the chunks it had lost)."""
    assert _steps(runs.root / "killed") == [runs.iterations - runs.chunk, runs.iterations]
    _assert_same_run(runs.root / "a", runs.root / "killed")


def test_resume_from_a_damaged_checkpoint_uses_the_previous_and_says_so(runs):
    n, log = runs.killed_at, runs.resume_log
    assert f"warning: checkpoint {n} unreadable" in log, log[-3000:]
    resumed = [line for line in log.splitlines() if line.startswith("resumed from iteration")]
    assert resumed == [f"resumed from iteration {n - runs.chunk}"], log[-3000:]


def test_damaged_final_checkpoint_falls_back_to_the_previous_in_process(runs, tmp_path):
    """runs.restore (what --resume uses) and load_rl (what evaluation uses) on a copy of ``a`` whose
    final checkpoint is damaged: both return exactly the state saved one chunk earlier, and say so."""
    from jaxtrav.agents.trained import load_rl
    from jaxtrav.runs import checkpoint_manager, restore
    run = tmp_path / "a"
    shutil.copytree(runs.root / "a", run)
    last, prev = runs.iterations, runs.iterations - runs.chunk
    assert _steps(run)[-2:] == [prev, last]
    saved_prev, rows_prev, kept_prev = _checkpoint(run, prev)
    saved_last, _, _ = _checkpoint(run, last)
    assert _tree_diffs(saved_prev["params"], saved_last["params"]), "the last chunk changed no parameter"
    _damage(run / "state" / str(last))

    mngr = checkpoint_manager(run, 2)
    try:
        got = restore(mngr, saved_prev)    # the template gives shapes and dtypes
        step, state, rows, errors = got.step, got.state, got.rows, got.errors
    finally:
        mngr.close()
    assert step == prev
    assert len(errors) == 1 and errors[0].startswith(f"checkpoint {last} unreadable"), errors
    _assert_same_tree(state, saved_prev, f"restore vs state/{prev}")
    _assert_same_json(_untimed(rows), rows_prev, f"restore vs state/{prev} metric rows")

    rl = load_rl(run)
    assert rl.step == prev and len(rl.fallback) == 1 and rl.fallback[0].startswith(f"checkpoint {last} unreadable")
    _assert_same_tree(rl.params, kept_prev["params"], f"load_rl vs state/{prev} kept params")
    assert rl.kept_iteration == tuple(int(i) for i in kept_prev["iteration"])


def test_the_kept_iterate_is_the_best_checked_one_and_load_rl_reads_it(runs):
    """``eval.select: best``: the iterate a run keeps is, per seed, the last of the best-scoring checks in
    metrics.jsonl; load_rl and eval.json say so; and its params score on the selection suite exactly what
    the row of that iteration recorded (they are that iterate's)."""
    from jaxtrav.agents.runner import greedy_row, selection_env
    from jaxtrav.agents.trained import load_rl
    rows = read_jsonl(runs.root / "a" / "metrics.jsonl")
    checks = [r for r in rows if "select_success_rate_per_seed" in r]
    assert [r["iteration"] for r in checks] == list(range(runs.chunk, runs.iterations + 1, runs.chunk))
    n_seeds = len(checks[0]["select_success_rate_per_seed"])
    expected = []
    for s in range(n_seeds):
        best = max(r["select_success_rate_per_seed"][s] for r in checks)
        expected.append(max(r["iteration"] for r in checks if r["select_success_rate_per_seed"][s] == best))
    assert checks[-1]["kept_iteration_per_seed"] == expected
    assert json.loads((runs.root / "a" / "eval.json").read_text())["kept_iteration"] == expected
    rl = load_rl(runs.root / "a")
    assert rl.kept_iteration == tuple(expected) and rl.step == runs.iterations
    got = greedy_row(rl.cfg, rl.agent, rl.params, selection_env(rl.cfg), prefix="select_")
    at = {r["iteration"]: r for r in checks}
    assert got["select_success_rate_per_seed"] == [at[it]["select_success_rate_per_seed"][s]
                                                   for s, it in enumerate(expected)]


def test_corrupt_run_config_is_reported(runs, tmp_path):
    from jaxtrav.agents.trained import load_rl
    from jaxtrav.runs import RunError
    run = tmp_path / "checkpoints" / "bad"
    shutil.copytree(runs.root / "a", run)
    (run / "config.json").write_text("{ not json")
    with pytest.raises(RunError, match="config.json"):
        load_rl(run)
    before = sorted(p.name for p in (run / "state").iterdir())
    res = subprocess.run(_train_cmd("bad", "--resume"), cwd=tmp_path, env=ENV, capture_output=True, text=True,
                         timeout=TIMEOUT, check=False)
    assert res.returncode == 2 and "config.json" in res.stderr and "corrupt" in res.stderr, res.stderr[-2000:]
    assert sorted(p.name for p in (run / "state").iterdir()) == before       # nothing touched
