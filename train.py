"""Main job. Until the RL trainer lands, it runs the behaviour-matrix demo on its config.

    python train.py [--config configs/quick.yaml] [--set key.sub=value ...] [--json OUT.json]
"""
import argparse
import sys

import jaxtrav

from jaxtrav.config import ConfigError, DemoConfig, load


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="configs/quick.yaml")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", default=None)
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
