"""Where a training iteration's time goes: one config's iterations timed whole, and the native backend's
MuJoCo calls inside them, measured in one run.

    python -m jaxtrav.bench train [--config configs/quick.yaml] [--set key=value ...] [--seeds 0,1] [--iters 20]

The config's seeds train at once (vmapped) as ``train.py`` trains them. The program is compiled and run past
``agent.learning_starts`` (so the timed iterations include the gradient steps), then ``--iters`` iterations
are timed; the host side of the native backend (``NativePhysics._host_advance``: ``mujoco.rollout`` and the
numpy that builds its inputs and reads its outputs, "MuJoCo's calls" below) is timed by wrapping that one
instance's method. The rest of an iteration is the JAX side: sensing,
the observation, the behaviour policy, the replay buffer and the gradient steps. The last line is JSON:
``s_per_iter``, ``physics_s_per_iter``, ``physics_share``, ``decisions_per_s`` (all seeds), and the
budget it implies, ``s_for_iterations`` (the config's iterations at this rate, checks and compilation apart).
"""
from __future__ import annotations

import argparse
import json
import sys
import time


def main(argv=None) -> int:
    import jax

    import jaxtrav
    from jaxtrav.agents.runner import RLConfig, build, seed_keys
    from jaxtrav.config import ConfigError, load
    p = argparse.ArgumentParser(prog="python -m jaxtrav.bench train", description=__doc__.split("\n")[0])
    p.add_argument("--config", default="configs/quick.yaml")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument("--seeds", default=None, help="comma-separated seeds, trained at once (vmapped); default: "
                                                 "the config's")
    p.add_argument("--iters", type=int, default=20, help="timed iterations")
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    try:
        cfg = load(RLConfig, args.config, args.set)
        seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else list(cfg.seeds or (cfg.seed,))
    except (ConfigError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if len(set(seeds)) != len(seeds):
        print(f"error: --seeds must be distinct, got {seeds}", file=sys.stderr)
        return 2
    if args.iters < 1:
        print("error: --iters must be >= 1", file=sys.stderr)
        return 2
    if cfg.sim.physics.backend != "native":
        print("error: the physics share is measured on the native backend (sim.physics.backend=native)",
              file=sys.stderr)
        return 2
    jaxtrav.enable_compilation_cache()
    env, _agent, init, run = build(cfg)   # as train.py builds it
    physics = env.physics
    host = {"s": 0.0}
    advance = physics._host_advance

    def timed(*a, **kw):
        t = time.perf_counter()
        out = advance(*a, **kw)
        host["s"] += time.perf_counter() - t
        return out
    # This instance only; the callback is looked up when the programs below are traced.
    physics._host_advance = timed
    a = cfg.agent
    warm = -(-a.learning_starts // a.num_envs) + 2           # iterations until the updates run, and two more
    run_w = jax.jit(jax.vmap(lambda ts: run(ts, warm)))
    run_n = jax.jit(jax.vmap(lambda ts: run(ts, args.iters)))
    t0 = time.perf_counter()
    ts, _ = run_w(jax.jit(jax.vmap(init))(seed_keys(seeds)))
    ts, _ = run_n(ts)                                         # compiles the timed program
    jax.block_until_ready(ts)
    print(f"compiled and warmed ({warm + args.iters} iterations) in {time.perf_counter() - t0:.0f} s",
          file=sys.stderr)
    host["s"] = 0.0
    t0 = time.perf_counter()
    ts, _ = run_n(ts)
    jax.block_until_ready(ts)
    total = time.perf_counter() - t0
    per_iter, phys = total / args.iters, host["s"] / args.iters
    print(f"{len(seeds)} seeds x {a.num_envs} envs: {per_iter:.3f} s an iteration, MuJoCo {phys:.3f} s "
          f"({100 * phys / per_iter:.0f} %)")
    print(json.dumps({"config": args.config, "overrides": args.set, "seeds": seeds, "num_envs": a.num_envs,
                      "iters": args.iters, "s_per_iter": per_iter, "physics_s_per_iter": phys,
                      "physics_share": phys / per_iter, "decisions_per_s": len(seeds) * a.num_envs / per_iter,
                      "iterations": a.iterations, "s_for_iterations": per_iter * a.iterations}))
    return 0


if __name__ == "__main__":
    import jaxtrav
    jaxtrav.configure_xla()  # before jax starts its backend
    sys.exit(main())
