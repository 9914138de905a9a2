"""Evaluation front.

    python eval.py --baseline tree --offline [--checkpoint checkpoints/tree_baseline] --json OUT.json
    python eval.py behaviour [--config FILE] [--set key=value ...] [--json OUT.json]
"""
import argparse
import json
import sys

import jaxtrav

from jaxtrav.config import ConfigError, DemoConfig, load


def behaviour(argv) -> int:
    p = argparse.ArgumentParser(prog="eval.py behaviour", description="fixed configurations on every terrain family")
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


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["behaviour"]:
        return behaviour(argv[1:])
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--baseline", choices=["tree"], required=True)
    p.add_argument("--offline", action="store_true", required=True,
                   help="decision quality against the annotator (closed-loop evaluation comes with the RL issue)")
    p.add_argument("--checkpoint", default="checkpoints/tree_baseline")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    from jaxtrav.baseline.offline_eval import evaluate, format_report
    try:
        res = evaluate(args.checkpoint)
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_report(res))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
