"""Evaluation front. Today: the behaviour matrix of the fixed configurations.

    python eval.py behaviour [--config FILE] [--set key=value ...] [--json OUT.json]
"""
import argparse
import sys

import jaxtrav

from jaxtrav.config import ConfigError, DemoConfig, load


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    b = sub.add_parser("behaviour", help="fixed configurations on every terrain family")
    b.add_argument("--config", default="configs/quick.yaml")
    b.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    b.add_argument("--json", default=None)
    args = p.parse_args(argv)
    try:
        cfg = load(DemoConfig, args.config, args.set)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    jaxtrav.enable_compilation_cache()
    from jaxtrav.eval.behaviour import run_and_print
    return run_and_print(cfg, args.json)


if __name__ == "__main__":
    sys.exit(main())
