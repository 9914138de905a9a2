"""Sweeps on Ray Tune: the same sweep config as the local launcher, each grid point one Tune trial.

    python train.py --config configs/sweep.yaml --launcher ray                  # a local Ray instance here
    python train.py --config configs/sweep.yaml --launcher ray --address auto   # join a running cluster

Each trial is a Tune function trainable that runs the repo's own :func:`jaxtrav.agents.runner.train` for its
trial config with all the sweep's seeds vmapped in one process, reserving ``ray_cpus_per_trial`` CPUs. It
writes ``<root>/<name>/<setting>/`` exactly as a local run does (absolute paths: Tune runs trainables in
directories of its own) and reports every chunk's metrics row to Tune, then the trial's results-table row.

Failures: Tune retries a failed trial up to twice (``FailureConfig(max_failures=2)``); the retry finds the run
directory's ``config.json`` and continues from the newest readable checkpoint with the repo's ``resume``, so it
ends bit-identical to an uninterrupted run. The results table ``<root>/<name>/results.{md,csv}`` is the
local launcher's format, rows in trial order. Tune's own logs go to ``<root>/<name>/ray_tune/``.

Ray is an optional extra (``pip install -e '.[ray]'``); without it ``--launcher ray`` fails at once.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

from jaxtrav import runs
from jaxtrav.runs import RunError

INSTALL_HINT = "pip install -e '.[ray]'"
MAX_FAILURES = 2
# Tests only: the path of a marker file. A trial that finds the variable set and the file missing creates the
# file and kills its own worker process right after its first checkpoint (once per sweep: the retry and every
# other trial find the file and run normally).
CRASH_ONCE_ENV = "JAXTRAV_RAY_CRASH_ONCE"


def import_ray():
    """(ray, ray.tune), or a RunError that says how to install them."""
    try:
        import ray
        from ray import tune
    except ImportError as e:
        raise RunError(f"--launcher ray needs Ray Tune, which is not installed ({e}); "
                       f"install it with: {INSTALL_HINT}") from None
    return ray, tune


def _scalars(row: dict) -> dict:
    """The scalar metrics of a chunk row (Tune's tables and loggers want flat numbers)."""
    return {k: v for k, v in row.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def _summary_if_done(out: Path):
    """The summary of a finished trial (its eval.json), or None (missing or cut short by a kill)."""
    try:
        return json.loads((out / "eval.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def _trainable(config: dict, trials: list, seeds: tuple, root: str) -> None:
    """One Tune trial: train (or resume) trial ``config["trial"]`` of the sweep and report its row."""
    import jaxtrav as _jt
    _jt.configure_xla()  # first, in this worker process too: before jax starts its backend
    _jt.enable_compilation_cache()
    from ray import tune

    from jaxtrav.agents.runner import train
    from jaxtrav.agents.sweep_table import result_row

    i = int(config["trial"])
    setting, trial = trials[i]
    out = Path(root) / trial.run
    log = lambda m: print(f"[{trial.run}] {m}", flush=True)
    crash_marker = os.environ.get(CRASH_ONCE_ENV)

    def on_chunk(row: dict) -> None:
        tune.report({**_scalars(row), "finished": False})
        if crash_marker and not Path(crash_marker).exists():
            Path(crash_marker).write_text(f"{trial.run} killed after iteration {row['iteration']}\n")
            log(f"{CRASH_ONCE_ENV}: killing this worker after iteration {row['iteration']}")
            os._exit(1)

    summary = _summary_if_done(out)
    if summary is not None:
        log("finished before, kept")
    else:
        # The driver refused non-empty run dirs unless resuming, so a config.json here is either a resumed
        # sweep or Tune's retry of this trial after a failure: continue from the newest checkpoint.
        partial = out / (runs.RECORD + ".tmp")
        if partial.exists() and not (out / runs.RECORD).exists():
            partial.unlink()                       # a kill between writing and renaming the run config
        resume = (out / runs.RECORD).exists()
        log(("resuming" if resume else "training") + f" on {os.uname().nodename} (pid {os.getpid()})")
        summary = train(trial, out, seeds=seeds, resume=resume, log=log, progress=False, on_chunk=on_chunk)
    row = result_row(setting, summary)
    tune.report({"finished": True, "row": json.dumps(row), "run_dir": str(out),
                 "versions": json.dumps(runs.installed_versions()),
                 **{k: v for k, v in row.items() if k.endswith("_mean")}})


def _check_run_dirs(trials: list, root: Path, seeds, resume: bool, log) -> None:
    """Before any trial starts: a fresh sweep refuses existing run dirs (as local runs do); a resumed one
    checks that each existing run has the same config and seeds."""
    from jaxtrav.agents.runner import run_record
    for _, trial in trials:
        out = root / trial.run
        if not (out.exists() and any(out.iterdir())):
            continue
        if not resume:
            raise RunError(f"{out} already holds a run; use --resume to continue the sweep, or another sweep "
                           f"name (--set name=NAME)")
        if (out / "config.json").exists() and _summary_if_done(out) is None:
            runs.prepare(out, run_record(trial, seeds), True, log)    # resume=True only reads: raises on a mismatch


def _connect(ray, address: str | None, log) -> bool:
    """Join ``address``, or start a local instance; True if this call started Ray (then shut it down)."""
    if ray.is_initialized():
        log("ray: using the Ray instance this process already joined")
        return False
    if address:
        try:
            ray.init(address=address, include_dashboard=False)
        except Exception as e:  # noqa: BLE001 - ConnectionError, ValueError, ...: all mean "cannot join"
            raise RunError(f"--address {address}: cannot join the Ray cluster ({type(e).__name__}: {e}); "
                           f"start one with 'ray start --head' (docs/training.md, 'Sweeps on Ray Tune')") from None
        return True
    ray.init(num_cpus=os.cpu_count(), include_dashboard=False)
    return True


def _check_resources(ray, cfg, trials: list, local: bool, log) -> None:
    k = cfg.ray_cpus_per_trial
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    most = max((n.get("Resources", {}).get("CPU", 0) for n in nodes), default=0)
    log(f"ray: {len(nodes)} node(s), {ray.cluster_resources().get('CPU', 0):g} CPUs; {len(trials)} trial(s) "
        f"of {k} CPU(s) each")
    if k > most:
        msg = (f"ray_cpus_per_trial={k}, but the largest Ray node has {most:g} CPUs: no trial could start")
        if local:
            raise RunError(msg + " (set ray_cpus_per_trial in the sweep config)")
        log(f"warning: {msg} until a larger node joins")
    for _, trial in trials:
        ph = trial.sim.physics
        if ph.backend == "native" and (ph.native_threads == 0 or ph.native_threads > k):
            n = "every CPU of its node" if ph.native_threads == 0 else f"{ph.native_threads} threads"
            log(f"warning: {trial.run}: physics.native_threads={ph.native_threads} uses {n}, more than the "
                f"{k} CPU(s) the trial reserves; trials sharing a node will oversubscribe it (set "
                f"sim.physics.native_threads <= ray_cpus_per_trial)")


def run_ray(cfg, trials: list, root: Path, address: str | None = None, log=print, resume: bool = False) -> list:
    """Run the sweep's ``trials`` ([(setting, RLConfig)], from :func:`jaxtrav.agents.sweep.trial_configs`)
    as Ray Tune trials; returns the result rows in trial order (as the local launcher's)."""
    ray, tune = import_ray()
    from jaxtrav.agents.sweep_table import write_results
    root = Path(root).absolute()
    seeds = tuple(cfg.seeds)
    _check_run_dirs(trials, root, seeds, resume, log)
    started = _connect(ray, address, log)
    try:
        _check_resources(ray, cfg, trials, local=not address, log=log)
        names = [trial.run.split("/")[-1] for _, trial in trials]
        fn = tune.with_resources(tune.with_parameters(_trainable, trials=trials, seeds=seeds, root=str(root)),
                                 {"cpu": cfg.ray_cpus_per_trial})
        tuner = tune.Tuner(
            fn,
            param_space={"trial": tune.grid_search(list(range(len(trials))))},
            tune_config=tune.TuneConfig(
                trial_name_creator=lambda t: names[t.config["trial"]],
                trial_dirname_creator=lambda t: f"trial{t.config['trial']:03d}"),
            run_config=tune.RunConfig(
                name=time.strftime("%Y%m%d-%H%M%S"), storage_path=str(root / cfg.name / "ray_tune"),
                failure_config=tune.FailureConfig(max_failures=MAX_FAILURES), verbose=1))
        grid = tuner.fit()
    finally:
        if started:
            ray.shutdown()
    rows, errors = {}, []
    for r in grid:
        i = r.config["trial"]
        m = r.metrics or {}
        if r.error is not None or not m.get("finished"):
            errors.append(f"{trials[i][1].run}: {type(r.error).__name__ if r.error else 'no result'}: "
                          f"{str(r.error)[:500] if r.error else 'the trial ended without reporting its row'}")
            continue
        rows[i] = json.loads(m["row"])
        for w in runs.version_warnings(json.loads(m.get("versions", "{}"))):
            log(f"warning: {trials[i][1].run}: version differs from this machine's: {w}")
    rows = [rows[i] for i in sorted(rows)]
    if errors:
        write_results(root, cfg, rows)
        raise RunError(f"{len(errors)} of {len(trials)} sweep trial(s) failed after {MAX_FAILURES} retries "
                       f"(the results table holds the others; --resume continues the sweep):\n  "
                       + "\n  ".join(errors))
    return rows
