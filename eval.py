"""Evaluation front.

    python eval.py --baseline tree [--checkpoint checkpoints/tree_baseline] [--suite test] [--per-family N]
                   [--episodes-per-terrain K] [--terrain FILE.npz ...] [--random-probe] [--json OUT.json]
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
    p.add_argument("--config", default="configs/demo.yaml")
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


def closed_loop(args) -> int:
    """The tree baseline (Q_EX probing) and every fixed configuration on the terrain suite, side by side."""
    import time

    import jax
    import jax.numpy as jnp

    from jaxtrav.baseline.closed_loop import (
        closed_loop_sim,
        load_tree_baseline,
        tree_policy,
    )
    from jaxtrav.config import CONFIG_NAMES
    from jaxtrav.env.traverse import TraverseEnv
    from jaxtrav.eval.rollout import fixed_config_policy
    from jaxtrav.eval.suite import (
        evaluate_policy,
        format_table,
        suite_bank,
        terrain_layout,
    )
    from jaxtrav.terrain import TerrainFileError
    try:
        model, cfg = load_tree_baseline(args.checkpoint)
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    sim = closed_loop_sim(cfg.sim)
    try:
        bank = suite_bank(sim, args.suite, args.per_family, args.seed, files=args.terrain)
    except (TerrainFileError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    jaxtrav.enable_compilation_cache()
    # The physics, sensing and env settings the baseline was trained with (the checkpoint's config.json).
    env = TraverseEnv(sim, bank)
    key = jax.random.PRNGKey(args.seed)
    b = len(terrain_layout(env, args.episodes_per_terrain))
    # name -> (policy, start configurations): the tree starts in configurations drawn from the key, a
    # fixed configuration in itself. Every method gets the same key: the same speeds and sensing noise.
    methods = {"tree": (tree_policy(env, model), None)}
    if args.random_probe:
        methods["tree_random_probe"] = (tree_policy(env, model, random_probe=True), None)
    for c, name in enumerate(CONFIG_NAMES):
        methods[name] = (fixed_config_policy(jnp.full(b, c, jnp.int32)), c)
    results = {}
    for name, (policy, start) in methods.items():
        t0 = time.time()
        results[name] = evaluate_policy(env, policy, key, args.episodes_per_terrain, start_configs=start)
        results[name]["setup"] = {"checkpoint": str(args.checkpoint), "suite": args.suite,
                                  "per_family": args.per_family, "seed": args.seed, "terrain_files": args.terrain}
        print(f"{name}: {b} episodes in {time.time() - t0:.1f} s (including compilation)", file=sys.stderr)
    print(f"Closed loop on the {args.suite} suite ({len(bank)} terrains x {args.episodes_per_terrain}, "
          f"{env.backend} backend, seed {args.seed}); tree = {model.feature_set} forests, eq. 6.4, "
          "Q_EX probing" + (" (tree_random_probe: uniform probing)" if args.random_probe else "")
          + "; I, V, L, U = always that configuration\n")
    print(format_table(results))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["behaviour"]:
        return behaviour(argv[1:])
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--baseline", choices=["tree"], required=True)
    p.add_argument("--offline", action="store_true",
                   help="decision quality against the annotator instead of closed-loop episodes")
    p.add_argument("--checkpoint", default="checkpoints/tree_baseline")
    p.add_argument("--suite", choices=["test", "train"], default="test",
                   help="terrain parameter ranges (test: held out from training)")
    p.add_argument("--per-family", type=int, default=8, help="terrains per family")
    p.add_argument("--episodes-per-terrain", type=int, default=1)
    p.add_argument("--terrain", nargs="*", default=[], metavar="FILE.npz", help="user terrains to add")
    p.add_argument("--random-probe", action="store_true",
                   help="also run the tree baseline with uniformly random probing (ablation)")
    p.add_argument("--seed", type=int, default=12345, help="terrain suite and episode key")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if not args.offline:
        return closed_loop(args)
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
