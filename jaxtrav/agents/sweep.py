"""Sweeps: a grid over RL hyperparameters x seeds, one results table.

    python train.py --config configs/sweep.yaml [--seeds 0,1,2] [--resume]

Each grid point is one RL run (``checkpoints/<name>/<setting>/``) that trains all seeds at once (vmapped);
the table ``checkpoints/<name>/results.{md,csv}`` has per setting the greedy policy's success on the ``val``
suite (mean over seeds with its stratified-bootstrap interval, the worst seed, the IQM with its interval),
unsafe moves, crashes and probes, and the training time, ranked by val success (never by test).
"""
from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import yaml

from jaxtrav.agents.sweep_table import result_row, results_table, setting_name, write_results
from jaxtrav.config import ConfigError, apply_overrides, check_key, from_dict


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    job: str = "sweep"
    name: str = "sweep"                 # checkpoints/<name>/
    base: str = "configs/quick.yaml"    # the rl config every trial starts from
    set: dict = dataclasses.field(default_factory=dict)    # key.sub -> value, for every trial
    grid: dict = dataclasses.field(default_factory=dict)   # key.sub -> [values]; trials = their product
    seeds: tuple = (0, 1)
    launcher: str = "local"             # "local" (one after another here) or "ray" (Ray Tune trials)
    ray_cpus_per_trial: int = 2         # launcher ray: CPUs each trial reserves (one process, all seeds vmapped)

    def validate(self, p: str = "") -> None:
        check_key(self.job == "sweep", "job", "must be 'sweep' for this config")
        check_key(bool(self.name) and "/" not in self.name, "name", "must be a non-empty name without '/'")
        check_key(Path(self.base).exists(), "base", f"file {self.base} not found")
        check_key(len(self.seeds) >= 1 and all(isinstance(s, int) for s in self.seeds), "seeds",
               "must be a non-empty list of integers")
        check_key(len(set(self.seeds)) == len(self.seeds), "seeds", "must be distinct")
        check_key(self.launcher in ("local", "ray"), "launcher", "must be 'local' or 'ray'")
        check_key(isinstance(self.ray_cpus_per_trial, int) and self.ray_cpus_per_trial >= 1, "ray_cpus_per_trial",
               "must be an integer >= 1")
        for k, v in self.grid.items():
            check_key(isinstance(v, list) and len(v) >= 1, f"grid.{k}", "must be a non-empty list of values")
        for k in self.set:
            check_key(k not in self.grid, f"set.{k}", "is also swept in grid")
        trial_configs(self)   # every trial config must load: errors name the key


def _override(key: str, value) -> str:
    return f"{key}={json.dumps(value)}"


def trial_configs(cfg: SweepConfig) -> list:
    """[(setting dict, RLConfig)] for every grid point, in grid order (the first key varies slowest)."""
    from jaxtrav.agents.runner import RLConfig
    data = yaml.safe_load(Path(cfg.base).read_text()) or {}
    check_key(isinstance(data, dict) and data.get("job", "rl") == "rl", "base", f"{cfg.base} is not an rl config")
    keys = list(cfg.grid)
    out = []
    for values in itertools.product(*(cfg.grid[k] for k in keys)):
        setting = dict(zip(keys, values))
        name = setting_name(setting)
        overrides = [_override(k, v) for k, v in cfg.set.items()] + [_override(k, v) for k, v in setting.items()]
        overrides.append(_override("run", f"{cfg.name}/{name}"))
        try:
            d = apply_overrides(data, overrides)
            trial = from_dict(RLConfig, d)
            trial.validate()
        except ConfigError as e:
            raise ConfigError(f"sweep trial {name}: {e}") from None
        out.append((setting, trial))
    names = [setting_name(s) for s, _ in out]
    check_key(len(set(names)) == len(names), "grid", "two settings map to the same run name")
    return out


def run_sweep(cfg: SweepConfig, root: Path, seeds=None, resume: bool = False, log=print, progress: bool = True,
              launcher: str | None = None, address: str | None = None) -> dict:
    """Run every trial (all seeds vmapped in each); ``resume`` continues unfinished trials and keeps
    finished ones. Returns {"rows": [...], "table": markdown}."""
    launcher = launcher or cfg.launcher
    if seeds:
        cfg = dataclasses.replace(cfg, seeds=tuple(seeds))
    trials = trial_configs(cfg)
    if launcher == "ray":
        from jaxtrav.agents.ray_launcher import run_ray
        rows = run_ray(cfg, trials, root, address=address, log=log, resume=resume)
    else:
        from jaxtrav.agents.runner import train
        rows = []
        for i, (setting, trial) in enumerate(trials):
            out = root / trial.run
            done = out / "eval.json"
            if resume and done.exists():
                summary = json.loads(done.read_text())
                log(f"[{i + 1}/{len(trials)}] {trial.run}: finished before, kept")
            else:
                log(f"[{i + 1}/{len(trials)}] {trial.run}")
                summary = train(trial, out, seeds=cfg.seeds, resume=resume and (out / "config.json").exists(),
                                log=log, progress=progress)
            rows.append(result_row(setting, summary))
            write_results(root, cfg, rows)
    write_results(root, cfg, rows)
    md, _ = results_table(rows)
    log(md)
    return {"rows": rows, "table": md, "results": str(root / cfg.name / "results.md")}

