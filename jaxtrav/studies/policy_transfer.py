"""A policy trained on one physics backend, evaluated on both: how much success does it lose?

    python -m jaxtrav.studies.policy_transfer --checkpoint checkpoints/rl_quick [--per-family 4] [--json OUT]

The same greedy policy, the same held-out terrains, the same episode seeds (start configuration, operator
speed, sensing noise), once with the backend the run trained on and once with the other one. Prints one
JSON line with the success rate of each and their difference (in points).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import jaxtrav

jaxtrav.configure_xla()  # an entry point (python -m): before jax starts, and before mjx prints on import

import jax  # noqa: E402

from jaxtrav.studies import run_study  # noqa: E402


def transfer(run_dir: str, per_family: int = 4, suite: str = "test", seed: int = 0) -> dict:
    from jaxtrav.agents.trained import load_rl
    from jaxtrav.env.traverse import TraverseEnv
    from jaxtrav.eval.suite import evaluate_policy, suite_bank
    rl = load_rl(run_dir)
    cfg, seeds = rl.cfg, list(rl.seeds)
    policy = rl.agent.policy()
    trained_on = cfg.sim.physics.backend
    other = "mjx" if trained_on == "native" else "native"
    bank = suite_bank(cfg.sim, suite, per_family, cfg.eval.terrain_seed)
    out = {"checkpoint": str(run_dir), "trained_on": trained_on, "episodes": len(bank), "seeds": seeds}
    for backend in (trained_on, other):
        # at training's step: the question is the backend the policy trained on, not the evaluation's step
        sim = dataclasses.replace(cfg.sim, physics=dataclasses.replace(cfg.sim.physics, backend=backend)).under(
            "nominal", "train")
        env = TraverseEnv(sim, bank)
        t0 = time.time()
        rates = []
        for i in range(len(seeds)):
            res = evaluate_policy(env, policy, jax.random.PRNGKey(seed), params=rl.seed_params(i))
            rates.append(res["overall"]["success_rate"])
            out[f"{backend}_per_family_seed{seeds[i]}"] = {f: r["success_rate"] for f, r in res["per_family"].items()}
        out[f"{backend}_success_rate"] = sum(rates) / len(rates)
        out[f"{backend}_eval_s"] = round(time.time() - t0, 1)
    out["loss_points"] = round(100 * (out[f"{trained_on}_success_rate"] - out[f"{other}_success_rate"]), 2)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--per-family", type=int, default=4)
    p.add_argument("--suite", default="test", choices=["train", "val", "test"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    jaxtrav.enable_compilation_cache()
    return run_study(lambda: transfer(args.checkpoint, args.per_family, args.suite, args.seed), args.json)


if __name__ == "__main__":
    sys.exit(main())
