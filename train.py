"""Main job: run the job a config names (its top-level ``job`` key).

    python train.py [--config configs/quick.yaml] [--set key.sub=value ...]

Jobs: ``demo`` (default until the RL trainer lands): the behaviour matrix of the fixed configurations;
``tree_baseline``: the thesis's trees-plus-labels pipeline (configs/tree_baseline.yaml), saved under
``checkpoints/<run>/``.
"""
import argparse
import sys
from pathlib import Path

import jaxtrav

import yaml

from jaxtrav.config import ConfigError, DemoConfig, apply_overrides, load


def job_of(path: str | None, overrides: list) -> str:
    data = yaml.safe_load(Path(path).read_text()) if path and Path(path).exists() else {}
    data = apply_overrides(data if isinstance(data, dict) else {}, overrides)
    return data.get("job", "demo")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="configs/quick.yaml")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", default=None, help="demo job: also write the result as JSON here")
    args = p.parse_args(argv)
    try:
        job = job_of(args.config, args.set)
        if job == "demo":
            cfg = load(DemoConfig, args.config, args.set)
        elif job == "tree_baseline":
            from jaxtrav.baseline.pipeline import TreeBaselineConfig
            cfg = load(TreeBaselineConfig, args.config, args.set)
        else:
            raise ConfigError(f"config key 'job': unknown job {job!r}; known: demo, tree_baseline")
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    jaxtrav.enable_compilation_cache()
    if job == "demo":
        from jaxtrav.eval.behaviour import run_and_print
        return run_and_print(cfg, args.json)
    from jaxtrav.baseline.pipeline import train
    out = Path("checkpoints") / cfg.run
    train(cfg, out, log=lambda m: print(m, flush=True))
    print(f"saved to {out}/ ; evaluate with: python eval.py --baseline tree --offline --checkpoint {out} --json OUT.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
