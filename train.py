"""Main job: run the job a config names (its top-level ``job`` key).

    python train.py                                   # configs/quick.yaml: RL, then greedy eval
    python train.py --config configs/NAME.yaml --set key.sub=value ... --seeds 0,1,2 [--resume]

Jobs: ``rl`` (configs/quick.yaml, configs/full.yaml): Q_AT with the NaN gate and the probe network, saved
under ``checkpoints/<run>/``; ``sweep`` (configs/sweep.yaml): a grid of rl runs over hyperparameters and
seeds with one results table; ``distill`` (configs/distill.yaml, ``--set teacher=checkpoints/RUN``): the
student network, DAgger from the RL teacher; ``tree_baseline`` (configs/tree_baseline.yaml): the thesis's trees-plus-labels
pipeline; ``demo`` (configs/demo.yaml): the behaviour matrix of the fixed configurations.
"""
import argparse
import json
import sys
from pathlib import Path

import yaml

import jaxtrav

jaxtrav.configure_xla()  # the XLA CPU flag against the scheduler hang, before jax starts

from jaxtrav.config import ConfigError, DemoConfig, apply_overrides, load  # noqa: E402

JOBS = ("rl", "sweep", "distill", "tree_baseline", "demo")


def job_of(path: str | None, overrides: list) -> str:
    if path and not Path(path).exists():
        raise ConfigError(f"--config: file {path} not found")
    data = yaml.safe_load(Path(path).read_text()) if path else {}
    data = apply_overrides(data if isinstance(data, dict) else {}, overrides)
    return data.get("job", "rl")


def parse_seeds(text: str | None):
    if text is None:
        return None
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise ConfigError(f"--seeds: expected comma-separated integers, got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds: expected distinct integers, got {text!r}")
    return seeds


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="configs/quick.yaml")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument("--seeds", default=None, help="rl: comma-separated seeds, trained at once (vmapped)")
    p.add_argument("--resume", action="store_true", help="rl / sweep: continue the run in checkpoints/<run>/")
    p.add_argument("--no-progress", action="store_true", help="log lines instead of a progress bar")
    p.add_argument("--json", default=None, help="also write the job's result as JSON here")
    p.add_argument("--launcher", choices=("local", "ray"), default=None,
                   help="sweep: run the trials here one after another, or as Ray Tune trials (default: the "
                        "config's launcher)")
    p.add_argument("--address", default=None, metavar="ADDRESS",
                   help="sweep --launcher ray: join this Ray cluster ('auto', or HOST:PORT of 'ray start --head'); "
                        "without it a local Ray instance is started")
    args = p.parse_args(argv)
    try:
        if job_of(args.config, args.set) == "distill":   # its own front end, the same arguments
            from jaxtrav.distill.__main__ import main as distill_main
            return distill_main(list(sys.argv[1:] if argv is None else argv))
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        job = job_of(args.config, args.set)
        seeds = parse_seeds(args.seeds)
        if job == "rl":
            from jaxtrav.agents.runner import RLConfig
            cfg = load(RLConfig, args.config, args.set)
        elif job == "sweep":
            from jaxtrav.agents.sweep import SweepConfig
            cfg = load(SweepConfig, args.config, args.set)
        elif job == "demo":
            cfg = load(DemoConfig, args.config, args.set)
        elif job == "tree_baseline":
            from jaxtrav.baseline.pipeline import TreeBaselineConfig
            cfg = load(TreeBaselineConfig, args.config, args.set)
        else:
            raise ConfigError(f"config key 'job': unknown job {job!r}; known: {', '.join(JOBS)}")
        if seeds is not None and job not in ("rl", "sweep"):
            raise ConfigError(f"--seeds: only for the rl and sweep jobs, not {job!r}")
        if args.launcher is not None and job != "sweep":
            raise ConfigError(f"--launcher: only for the sweep job, not {job!r}")
        if args.address is not None and (job != "sweep" or (args.launcher or cfg.launcher) != "ray"):
            raise ConfigError("--address: only for a sweep with --launcher ray")
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    jaxtrav.enable_compilation_cache()
    log = lambda m: print(m, flush=True)
    if job == "demo":
        from jaxtrav.eval.behaviour import run_and_print
        return run_and_print(cfg, args.json)
    if job == "tree_baseline":
        from jaxtrav.baseline.pipeline import train
        out = Path("checkpoints") / cfg.run
        train(cfg, out, log=log)
        print(f"saved to {out}/ ; evaluate with: python eval.py --baseline tree --checkpoint {out}")
        return 0
    from jaxtrav.runs import RunError
    try:
        if job == "sweep":
            from jaxtrav.agents.sweep import run_sweep
            result = run_sweep(cfg, Path("checkpoints"), seeds=seeds, resume=args.resume, log=log,
                               progress=not args.no_progress, launcher=args.launcher, address=args.address)
        else:
            from jaxtrav.agents.runner import format_summary, train
            out = Path("checkpoints") / cfg.run
            result = train(cfg, out, seeds=seeds, resume=args.resume, log=log, progress=not args.no_progress)
            print(format_summary(result))
            print(f"saved to {out}/ ; evaluate with: python eval.py --checkpoint {out} --baseline tree")
    except RunError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
