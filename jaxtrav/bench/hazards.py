"""``python -m jaxtrav.bench hazards``: from what size on a pit or a hole is a hazard in every configuration.

    python -m jaxtrav.bench hazards [--family pit|hole|pothole|notch|skew_pit] [--lengths 0.35 0.45 0.55 0.65]
                                    [--depths 0.6 0.8] [--terrains 3] [--json OUT.json]

The physics-first check behind the terrain ranges (``RANGES`` / ``TEST_ONLY`` in
``jaxtrav/terrain/generator.py``): a hazard that some fixed configuration bridges is not a hazard, and a
terrain labelled impassable must defeat always-I, V, L and U. For every length (m) it builds ``--terrains``
terrains per depth (obstacle at 2.1, 2.4, 2.7 m, ...; for ``hole`` the width and offset are those of the test
range's lower end, for the training-only ``pothole`` the narrowest width at the largest offset of its range,
for the val-only ``notch`` (``foil_notch``; fixed configurations do not sense, so its patch changes nothing)
its inner edge furthest from the centre line, for the training-only ``skew_pit`` (``foil_skew_pit``) its
steepest angle, whose pit is the narrowest across its edges),
drives each fixed configuration for the full episode and counts goals and crashes (flip-over
or fall). Prints a table and, last, one JSON line: ``{"family", "rows": [{"length", "config", "goal",
"crash", "episodes"}], "hazard_from": the shortest length no configuration crosses (null if none)}``.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def _least_covering(family: str, test_only: dict, train_only: dict, val_only: dict) -> tuple[str, dict]:
    """The terrain family a check builds and the fixed parameters of its least covering hazard (the one a
    configuration is likeliest to bridge). The notch and the skewed pit are built through their hidden
    variant: fixed configurations do not sense, so the patch changes nothing."""
    side = {"side": 1.0}
    return {
        "pit": ("pit", {}),
        "hole": ("hole", {"width": test_only["hole"]["width"][0], "offset": test_only["hole"]["offset"][0],
                          **side}),
        "pothole": ("pothole", {"width": train_only["pothole"]["width"][0],
                                "offset": train_only["pothole"]["offset"][1], **side}),
        "notch": ("foil_notch", {"inner": val_only["foil_notch"]["inner"][1],
                                 "margin": val_only["foil_notch"]["margin"][0], **side}),
        "skew_pit": ("foil_skew_pit", {"angle": train_only["foil_skew_pit"]["angle"][1],
                                       "margin": train_only["foil_skew_pit"]["margin"][0], **side}),
    }[family]


FAMILIES_CHECKED = ("pit", "hole", "pothole", "notch", "skew_pit")


def run(family: str, lengths, depths, terrains: int) -> dict:
    import jax
    import jax.numpy as jnp

    from jaxtrav.config import CONFIG_NAMES, SimConfig
    from jaxtrav.env.traverse import TraverseEnv
    from jaxtrav.eval.rollout import drive_policy, run_episodes
    from jaxtrav.terrain import TEST_ONLY, TRAIN_ONLY, VAL_ONLY, TerrainBank, make_terrain

    sim = SimConfig()
    built_family, extra = _least_covering(family, TEST_ONLY, TRAIN_ONLY, VAL_ONLY)
    built, length_of = [], []
    for length in lengths:
        for depth in depths:
            for i in range(terrains):
                ox = sim.terrain.obstacle_x + (i - (terrains - 1) / 2) * 0.3
                p = {"depth": depth, "length": length, "obstacle_x": ox, "start_yaw": 0.0, **extra}
                built.append(make_terrain(sim.terrain, built_family, p, i))
                length_of.append(length)
    bank = TerrainBank.stack(built, sim.terrain.cell_size)
    env = TraverseEnv(sim, bank)
    n, length_of = len(built), np.asarray(length_of)
    rows = []
    for c, name in enumerate(CONFIG_NAMES):
        m, alive = run_episodes(env, drive_policy, jax.random.PRNGKey(0), np.arange(n), np.full(n, c, np.int32),
                                params=jnp.full(n, c, jnp.int32))
        goal = (m["goal_reached"] * alive).sum(0) > 0
        crash = ((m["flipped"] + m["fell"]) * alive).sum(0) > 0
        for length in lengths:
            sel = length_of == length
            rows.append({"length": float(length), "config": name, "goal": int(goal[sel].sum()),
                         "crash": int(crash[sel].sum()), "episodes": int(sel.sum())})
    crossed = {r["length"] for r in rows if r["goal"] > 0}
    hazard_from = next((float(x) for x in sorted(lengths) if all(y not in crossed for y in lengths if y >= x)), None)
    return {"family": family, "rows": rows, "hazard_from": hazard_from}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxtrav.bench hazards", description=__doc__.split("\n")[0])
    p.add_argument("--family", choices=FAMILIES_CHECKED, default="pit")
    p.add_argument("--lengths", type=float, nargs="+", default=[0.35, 0.45, 0.55, 0.65])
    p.add_argument("--depths", type=float, nargs="+", default=[0.6, 0.8])
    p.add_argument("--terrains", type=int, default=3, help="terrains per length and depth")
    p.add_argument("--json", default=None)
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.terrains < 1 or not args.lengths or not args.depths:
        p.error("--terrains must be >= 1 and --lengths / --depths non-empty")
    out = run(args.family, args.lengths, args.depths, args.terrains)
    print(f"| {args.family} length (m) | " + " | ".join("IVLU") + " |  (goals / crashes of episodes)")
    print("|---|---|---|---|---|")
    for length in args.lengths:
        cells = [f"{r['goal']}/{r['crash']} of {r['episodes']}" for r in out["rows"] if r["length"] == length]
        print(f"| {length:.2f} | " + " | ".join(cells) + " |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    import jaxtrav
    jaxtrav.configure_xla()  # before jax starts its backend
    sys.exit(main())
