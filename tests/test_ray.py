"""Sweeps on Ray Tune (``--launcher ray``), in separate processes under timeouts.

- a tiny 2-trial sweep (tiny.yaml, 40 iterations, agent.lr in {3e-4, 1e-3}, seed 0) as Ray Tune trials on a
  local Ray instance with 2 CPUs gives the local launcher's results table, metrics and evaluation bit for bit
  (all but the training times);
- the same sweep with one trial's worker killed (``os._exit(1)``) right after its first checkpoint still
  completes: Tune retries the trial, which resumes from that checkpoint, with the same numbers again;
- without Ray, ``--launcher ray`` exits with code 2 and says how to install it, before any training.

The tests that need Ray take 5-7 minutes on 2 cores and carry the ``ray`` marker: the default run deselects
them, ``pip install -e '.[ray]' && python -m pytest -m ray`` runs them (skipped if Ray is not installed).
"""
import csv
import importlib.util
import io
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from jaxtrav.agents.runner import WALL_CLOCK_KEYS
from jaxtrav.runs import read_jsonl

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 600              # per subprocess; a hang fails the test
HAVE_RAY = importlib.util.find_spec("ray") is not None
_skip = pytest.mark.skipif(not HAVE_RAY, reason="ray is not installed (pip install -e '.[ray]')")


def needs_ray(fn):
    """Needs ray, and takes minutes: deselected by default, run with ``pytest -m ray`` (README)."""
    return pytest.mark.ray(_skip(fn))
NAME = "ray_tiny"
SETTINGS = ["lr=0.0003", "lr=0.001"]



# A driver that starts a local Ray instance with 2 CPUs itself, then runs train.py's main in-process (the
# sweep's launcher finds Ray started and uses it).
RAY_DRIVER = """
import sys
import jaxtrav
import ray
ray.init(num_cpus=2, include_dashboard=False)
sys.path.insert(0, {root!r})
import train
sys.exit(train.main(sys.argv[1:]))
"""


def _sweep_config(d: Path) -> Path:
    path = d / "sweep_tiny.yaml"
    path.write_text(
        f"job: sweep\nname: {NAME}\nbase: {ROOT / 'configs' / 'tiny.yaml'}\nseeds: [0]\n"
        "set: {agent.iterations: 40, chunk_iters: 20}\n"
        "grid: {agent.lr: [3.0e-4, 1.0e-3]}\n"
        "ray_cpus_per_trial: 2\n")
    return path


def _run(cmd, cwd: Path, env_extra=None, expect=0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1", **(env_extra or {}))
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)     # the driver and the Ray processes it started
        out, err = proc.communicate()
        pytest.fail(f"timed out after {TIMEOUT} s: {cmd}\n{out[-3000:]}\n{err[-3000:]}")
    res = subprocess.CompletedProcess(cmd, proc.returncode, out, err)
    assert res.returncode == expect, f"exit {res.returncode}\n{out[-5000:]}\n{err[-5000:]}"
    return res


def _sweep(d: Path, launcher: str, env_extra=None, *extra, log="log.txt") -> Path:
    """Run the tiny sweep in its own directory ``d`` (cwd; checkpoints under d/checkpoints)."""
    d.mkdir(parents=True, exist_ok=True)
    args = ["--config", str(_sweep_config(d)), "--no-progress", "--launcher", launcher, *extra]
    if launcher == "ray":
        cmd = [sys.executable, "-c", RAY_DRIVER.format(root=str(ROOT)), *args]
    else:
        cmd = [sys.executable, str(ROOT / "train.py"), *args]
    res = _run(cmd, d, env_extra)
    (d / log).write_text(res.stdout + "\n----- stderr\n" + res.stderr)
    return d / "checkpoints" / NAME


def _table(sweep_dir: Path) -> list:
    rows = list(csv.DictReader(io.StringIO((sweep_dir / "results.csv").read_text())))
    for r in rows:
        r.pop("train_time_s")
    return rows


def _metrics(run_dir: Path) -> list:
    return read_jsonl(run_dir / "metrics.jsonl", drop=WALL_CLOCK_KEYS)


def _eval(run_dir: Path) -> dict:
    return {k: v for k, v in json.loads((run_dir / "eval.json").read_text()).items() if k not in WALL_CLOCK_KEYS}


def _same_as_local(sweep_dir: Path, local_dir: Path) -> None:
    assert [r["setting"] for r in _table(sweep_dir)] == SETTINGS      # trial order, as the local launcher's
    assert _table(sweep_dir) == _table(local_dir)
    md = (sweep_dir / "results.md").read_text().splitlines()
    assert md[:5] == (local_dir / "results.md").read_text().splitlines()[:5]   # title, grid, table head
    for s in SETTINGS:
        assert _metrics(sweep_dir / s) == _metrics(local_dir / s), s
        assert _eval(sweep_dir / s) == _eval(local_dir / s), s
        assert json.loads((sweep_dir / s / "config.json").read_text())["config"] == \
            json.loads((local_dir / s / "config.json").read_text())["config"]
        assert sorted(p.name for p in (sweep_dir / s / "state").iterdir()) == ["20", "40"]


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory) -> Path:
    return _sweep(tmp_path_factory.mktemp("local"), "local")


@needs_ray
def test_ray_sweep_matches_local_launcher(tmp_path, local_sweep):
    sweep_dir = _sweep(tmp_path, "ray")
    _same_as_local(sweep_dir, local_sweep)
    assert any((sweep_dir / "ray_tune").iterdir())          # Tune's own logs of the trials
    log = (tmp_path / "log.txt").read_text()
    assert "1 node(s), 2 CPUs; 2 trial(s) of 2 CPU(s) each" in log
    # --resume of a finished sweep keeps both trials (no training) and writes the same table
    _sweep(tmp_path, "ray", None, "--resume", log="resume.txt")
    log = (tmp_path / "resume.txt").read_text()
    assert log.count("finished before, kept") == 2 and "iteration 20/40" not in log
    _same_as_local(sweep_dir, local_sweep)


@needs_ray
def test_killed_trial_is_retried_from_its_checkpoint(tmp_path, local_sweep):
    marker = tmp_path / "killed.txt"
    sweep_dir = _sweep(tmp_path / "run", "ray", {"JAXTRAV_RAY_CRASH_ONCE": str(marker)})
    assert marker.read_text().endswith("killed after iteration 20\n"), "no worker was killed"
    killed = marker.read_text().split()[0]
    log = (tmp_path / "run" / "log.txt").read_text()
    assert f"[{killed}] resuming" in log and "resumed from iteration 20" in log
    _same_as_local(sweep_dir, local_sweep)


def test_ray_launcher_without_ray_says_how_to_install(tmp_path):
    # Ray made unimportable in the child (None in sys.modules), installed or not.
    code = ("import sys, runpy; sys.modules['ray'] = None; sys.argv = ['train.py'] + sys.argv[1:]; "
            f"runpy.run_path({str(ROOT / 'train.py')!r}, run_name='__main__')")
    res = _run([sys.executable, "-c", code, "--config", str(_sweep_config(tmp_path)), "--launcher", "ray",
                "--no-progress"], tmp_path, expect=2)
    assert "pip install -e '.[ray]'" in res.stderr
    assert "Traceback" not in res.stderr + res.stdout
    assert not (tmp_path / "checkpoints").exists()        # failed at once: nothing trained or written


@needs_ray
def test_fresh_ray_sweep_refuses_existing_run_dirs(tmp_path):
    run_dir = tmp_path / "checkpoints" / NAME / SETTINGS[1]
    run_dir.mkdir(parents=True)
    (run_dir / "config.json").write_text("{}")
    res = _run([sys.executable, str(ROOT / "train.py"), "--config", str(_sweep_config(tmp_path)),
                "--launcher", "ray", "--no-progress"], tmp_path, expect=2)
    assert f"{run_dir} already holds a run; use --resume" in res.stderr
    assert "Started a local Ray instance" not in res.stdout + res.stderr     # refused before Ray started
    assert sorted(p.name for p in run_dir.iterdir()) == ["config.json"]


def test_address_needs_the_ray_launcher(tmp_path):
    res = _run([sys.executable, str(ROOT / "train.py"), "--config", str(_sweep_config(tmp_path)),
                "--launcher", "local", "--address", "auto"], tmp_path, expect=2)
    assert "--address: only for a sweep with --launcher ray" in res.stderr
