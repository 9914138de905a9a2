"""What skipping finished episodes saves an evaluation: one suite's closed-loop episodes with every slot
stepped to the episode limit, and with only the running slots stepped (``Rollouts(skip_finished=...)``),
timed side by side in one run.

    python -m jaxtrav.bench rollout [--suite val] [--per-family 8] [--dynamics nominal] [--rounds 2]

The policy drives in a configuration drawn per episode (I, V, L or U), so pit episodes end early and flat
ones at the goal, as an evaluation's do. Both variants are compiled and run once first; then each round runs
both, alternating which goes first, so that a change in the machine's load hits both. Every round checks
that the two give the same results. Prints one line per round; the last line is JSON: ``s_all_slots``,
``s_running_slots`` (medians over rounds), ``speedup``, ``slot_decisions_stepped`` (the running slots' share) and the per-round
times.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def main(argv=None) -> int:
    import jax

    import jaxtrav
    from jaxtrav.config import SimConfig
    from jaxtrav.eval.rollout import Rollouts, drive_policy
    from jaxtrav.eval.suite import evaluate_policy, suite_env, terrain_layout
    p = argparse.ArgumentParser(prog="python -m jaxtrav.bench rollout", description=__doc__.split("\n")[0])
    p.add_argument("--suite", default="val", choices=("train", "val", "test"))
    p.add_argument("--per-family", type=int, default=8)
    p.add_argument("--dynamics", default="nominal", choices=("nominal", "shifted"))
    p.add_argument("--rounds", type=int, default=2)
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.per_family < 1 or args.rounds < 1:
        print("error: --per-family and --rounds must be >= 1", file=sys.stderr)
        return 2
    jaxtrav.enable_compilation_cache()
    env = suite_env(SimConfig(), args.suite, args.per_family, dynamics=args.dynamics)
    b = len(terrain_layout(env, 1))
    key = jax.random.PRNGKey(0)
    configs = np.asarray(jax.random.randint(jax.random.PRNGKey(1), (b,), 0, 4), np.int32)
    variants = {"all_slots": Rollouts(env, skip_finished=False), "running_slots": Rollouts(env)}

    def run(name):
        return evaluate_policy(env, drive_policy, key, start_configs=configs, params=configs,
                               rollouts=variants[name])
    t0 = time.perf_counter()
    ref = {name: run(name) for name in variants}          # compiles both
    if ref["all_slots"] != ref["running_slots"]:
        print("error: the two rollouts disagree", file=sys.stderr)
        return 1
    print(f"{b} episodes of the {args.suite} suite ({args.dynamics}); compiled both in "
          f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    times = {name: [] for name in variants}
    for r in range(args.rounds):
        for name in (list(variants) if r % 2 == 0 else list(variants)[::-1]):   # either goes first in turn
            t0 = time.perf_counter()
            res = run(name)
            times[name].append(time.perf_counter() - t0)
            if res != ref[name]:
                print(f"error: round {r} of {name} differs from its first run", file=sys.stderr)
                return 1
        print(f"round {r}: every slot {times['all_slots'][-1]:.2f} s, running slots only "
              f"{times['running_slots'][-1]:.2f} s")
    full, fast = float(np.median(times["all_slots"])), float(np.median(times["running_slots"]))
    steps = sum(ref["running_slots"]["episode_outcomes"]["steps"])
    print(json.dumps({"suite": args.suite, "dynamics": args.dynamics, "episodes": b, "rounds": args.rounds,
                      "s_all_slots": full, "s_running_slots": fast, "speedup": full / fast,
                      "slot_decisions_stepped": steps / (b * env.cfg.env.max_decisions),
                      "rounds_all_slots": times["all_slots"], "rounds_running_slots": times["running_slots"]}))
    return 0


if __name__ == "__main__":
    import jaxtrav
    jaxtrav.configure_xla()  # before jax starts its backend
    sys.exit(main())
