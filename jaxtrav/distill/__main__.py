"""Distil an RL run into the small student (DAgger), then compare both on the held-out suite.

    python -m jaxtrav.distill --config configs/distill.yaml --set teacher=checkpoints/RUN [key=value ...]
                              [--no-progress] [--json OUT.json]

Also what ``python train.py --config configs/distill.yaml --set teacher=...`` runs (train.py hands the same
arguments over). Writes ``<teacher>_student/`` (or ``--set out=DIR``); see ``jaxtrav/distill/dagger.py``.
"""
from __future__ import annotations

import argparse
import sys

import jaxtrav

jaxtrav.configure_xla()  # the XLA CPU flag against the scheduler hang, before jax starts

from jaxtrav.config import ConfigError, load  # noqa: E402
from jaxtrav.runs import write_json  # noqa: E402


def parse(argv):
    p = argparse.ArgumentParser(prog="python -m jaxtrav.distill", description=__doc__.split("\n")[0])
    p.add_argument("--config", default="configs/distill.yaml")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument("--no-progress", action="store_true", help="accepted for train.py's sake (the job logs lines)")
    p.add_argument("--json", default=None, help="also write the summary as JSON here")
    p.add_argument("--seeds", default=None, help=argparse.SUPPRESS)
    p.add_argument("--resume", action="store_true", help=argparse.SUPPRESS)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse(sys.argv[1:] if argv is None else list(argv))
    from jaxtrav.distill.dagger import DistillConfig, DistillError, distill
    try:
        if args.seeds is not None:
            raise ConfigError("--seeds: not for the distill job (pick the teacher's seed with --set teacher_seed=I)")
        if args.resume:
            raise ConfigError("--resume: the distill job does not resume; rerun it (minutes)")
        cfg = load(DistillConfig, args.config, args.set)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    jaxtrav.enable_compilation_cache()
    try:
        summary = distill(cfg, log=lambda m: print(m, flush=True))
    except (DistillError, ConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.json:
        write_json(args.json, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
