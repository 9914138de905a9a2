"""What domain randomisation costs in training time: one config's training iterations, nominal and
randomised (``sim.dynamics.draw=train``), timed side by side in one run.

    python -m jaxtrav.bench dynamics [--config configs/quick.yaml] [--set key=value ...] [--iters 20] [--rounds 2]

Both start from the same key; each is compiled and run past ``agent.learning_starts`` (so the timed
iterations include the gradient updates), then timed for ``--iters`` iterations, alternating between the two
``--rounds`` times so that a change in the machine's load hits both. Prints one line per round; the last
line is JSON: ``s_per_iter_nominal``, ``s_per_iter_randomised`` (medians over rounds), ``ratio`` and the
per-round times.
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

    from jaxtrav.agents.runner import RLConfig, build, seed_keys
    from jaxtrav.config import ConfigError, load
    p = argparse.ArgumentParser(prog="python -m jaxtrav.bench dynamics", description=__doc__.split("\n")[0])
    p.add_argument("--config", default="configs/quick.yaml")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument("--iters", type=int, default=20, help="timed iterations per round and variant")
    p.add_argument("--rounds", type=int, default=2)
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    try:
        cfgs = {draw: load(RLConfig, args.config, args.set + [f"sim.dynamics.draw={draw}"])
                for draw in ("nominal", "train")}
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    jaxtrav.enable_compilation_cache()
    a = cfgs["nominal"].agent
    warm = -(-a.learning_starts // a.num_envs) + 2           # iterations until the updates run, and two more
    runs, states = {}, {}
    for draw, cfg in cfgs.items():
        _env, _agent, init, run = build(cfg)
        init1 = jax.jit(jax.vmap(init))
        run_n = jax.jit(jax.vmap(lambda ts: run(ts, args.iters)))
        run_w = jax.jit(jax.vmap(lambda ts: run(ts, warm)))
        t0 = time.perf_counter()
        ts, _ = run_w(init1(seed_keys([0])))
        ts, _ = run_n(ts)                                     # compiles the timed program
        jax.block_until_ready(ts)
        print(f"{draw}: compiled and warmed ({warm + args.iters} iterations) in {time.perf_counter() - t0:.0f} s",
              file=sys.stderr)
        runs[draw], states[draw] = run_n, ts
    times = {d: [] for d in cfgs}
    for r in range(args.rounds):
        for draw in cfgs:
            t0 = time.perf_counter()
            ts, _ = runs[draw](states[draw])
            jax.block_until_ready(ts)
            states[draw] = ts
            times[draw].append((time.perf_counter() - t0) / args.iters)
        print(f"round {r}: nominal {times['nominal'][-1]:.3f} s/iter, randomised {times['train'][-1]:.3f} s/iter")
    nom, rnd = float(np.median(times["nominal"])), float(np.median(times["train"]))
    print(json.dumps({"config": args.config, "overrides": args.set, "iters": args.iters, "rounds": args.rounds,
                      "num_envs": a.num_envs, "s_per_iter_nominal": nom, "s_per_iter_randomised": rnd,
                      "ratio": rnd / nom, "rounds_nominal": times["nominal"], "rounds_randomised": times["train"]}))
    return 0


if __name__ == "__main__":
    import jaxtrav
    jaxtrav.configure_xla()  # before jax starts its backend
    sys.exit(main())
