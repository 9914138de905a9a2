"""``python -m jaxtrav.bench steps``: from what height a visible step down (or up) defeats each fixed
configuration, from each start configuration, under nominal or drawn dynamics.

    python -m jaxtrav.bench steps [--family step_down|step_up] [--heights 0.22 0.25 ...] [--terrains 4]
                                  [--dynamics nominal|train|shifted] [--json OUT.json]

The physics behind the V veto (``agent.v_veto_drop``, ``agent.v_veto_rise``,
:func:`jaxtrav.agents.qat.without_v`): for every height (m) it builds ``--terrains`` terrains of ``--family``
(the step at obstacle_x shifted by 0.3 m from one to the next, heading straight), drives each fixed
configuration for the full episode from each start configuration (the flippers move from the start's to the
driven one's while it drives, as after a decision) and counts goals, flip-overs and falls. Under ``train`` or
``shifted`` dynamics every episode draws its robot, ground and operator from the episode key: the same draws
for every configuration and start, another draw for every terrain of every height (so a height's count
mixes its step with its draws; compare configurations within a height). Prints a table and, last, one JSON line: ``{"family", "dynamics", "rows":
[{"height", "config", "start", "goal", "flipped", "fell", "episodes"}], "fails_from": {config: the lowest
height at which some start crashes, or null}}``.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

FAMILIES = ("step_down", "step_up")
DEFAULT_HEIGHTS = {"step_down": [0.22, 0.25, 0.28, 0.30, 0.32, 0.34], "step_up": [0.08, 0.11, 0.14, 0.17, 0.20, 0.23]}


def run(family: str, heights, terrains: int, dynamics: str = "nominal") -> dict:
    import jax
    import jax.numpy as jnp

    from jaxtrav.config import CONFIG_NAMES, SimConfig
    from jaxtrav.env.traverse import TraverseEnv
    from jaxtrav.eval.rollout import Rollouts, drive_policy, run_episodes
    from jaxtrav.terrain import TerrainBank, make_terrain

    if family not in FAMILIES:
        raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")
    sim = SimConfig().under(dynamics, "train")   # at training's step, as the terrain ranges were set (bench hazards)
    built, height_of = [], []
    for h in heights:
        for i in range(terrains):
            ox = sim.terrain.obstacle_x + (i - (terrains - 1) / 2) * 0.3
            built.append(make_terrain(sim.terrain, family, {"height": h, "obstacle_x": ox, "start_yaw": 0.0}, i))
            height_of.append(h)
    env = TraverseEnv(sim, TerrainBank.stack(built, sim.terrain.cell_size))
    n, height_of = len(built), np.asarray(height_of)
    rollouts = Rollouts(env)            # one compilation for every configuration and start
    rows = []
    for c, name in enumerate(CONFIG_NAMES):
        for s, start in enumerate(CONFIG_NAMES):
            m, alive = run_episodes(env, drive_policy, jax.random.PRNGKey(0), np.arange(n), np.full(n, s, np.int32),
                                    params=jnp.full(n, c, jnp.int32), rollouts=rollouts)
            ever = {k: (m[k] * alive).sum(0) > 0 for k in ("goal_reached", "flipped", "fell")}
            for h in heights:
                sel = height_of == h
                rows.append({"height": float(h), "config": name, "start": start,
                             "goal": int(ever["goal_reached"][sel].sum()), "flipped": int(ever["flipped"][sel].sum()),
                             "fell": int(ever["fell"][sel].sum()), "episodes": int(sel.sum())})
    fails_from = {}
    for name in CONFIG_NAMES:
        bad = [r["height"] for r in rows if r["config"] == name and r["flipped"] + r["fell"] > 0]
        fails_from[name] = min(bad) if bad else None
    return {"family": family, "dynamics": dynamics, "rows": rows, "fails_from": fails_from}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxtrav.bench steps", description=__doc__.split("\n")[0])
    p.add_argument("--family", choices=FAMILIES, default="step_down")
    p.add_argument("--heights", type=float, nargs="+", default=None,
                   help="step heights in m (default: " + "; ".join(f"{k} {v}" for k, v in DEFAULT_HEIGHTS.items()) + ")")
    p.add_argument("--terrains", type=int, default=4, help="terrains per height")
    p.add_argument("--dynamics", choices=("nominal", "train", "shifted"), default="nominal",
                   help="the robot, ground and operator: nominal, or drawn per episode in the training ranges or "
                        "outside them (the shifted suite's draws)")
    p.add_argument("--json", default=None)
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    heights = DEFAULT_HEIGHTS[args.family] if args.heights is None else args.heights
    if args.terrains < 1 or not heights or min(heights) <= 0:
        p.error("--terrains must be >= 1 and --heights positive and non-empty")
    out = run(args.family, heights, args.terrains, args.dynamics)
    print(f"{args.family}, {args.dynamics} dynamics")
    print("| config | start | " + " | ".join(f"{h:.2f} m" for h in heights)
          + " |  (goals / flip-overs / falls of episodes)")
    print("|---" * (len(heights) + 2) + "|")
    for r0 in out["rows"][::len(heights)]:
        cells = [f"{r['goal']}/{r['flipped']}/{r['fell']} of {r['episodes']}" for r in out["rows"]
                 if r["config"] == r0["config"] and r["start"] == r0["start"]]
        print(f"| {r0['config']} | {r0['start']} | " + " | ".join(cells) + " |")
    print("fails from (m): " + ", ".join(f"{k} {v if v is not None else 'none'}" for k, v in out["fails_from"].items()))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    print(json.dumps(out))
    return 0
