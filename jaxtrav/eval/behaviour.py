"""The behaviour matrix: does each fixed configuration do on each terrain what the thesis says it should?

``python -m jaxtrav.eval.behaviour`` (and ``python train.py`` until training lands) runs batched episodes of
every fixed configuration (always I, V, L or U, always driving) on canonical scenario terrains and on every
terrain family, prints the table (success %, flip-over %, mean max |pitch|) and the checks:

- on flat ground every configuration progresses;
- a 0.2 m step up is climbed in L and not in V;
- on a 0.3 m step down U keeps |pitch| lower than V;
- stairs (rise 0.12 m, run 0.30 m) are climbed in I once on them;
- a pit ends the episode in every configuration;
- a reflective patch leaves NaN cells in the DEM that probes fill (:func:`foil_probe_check`).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrav.config import CONFIG_NAMES, DemoConfig, SimConfig, load
from jaxtrav.env.traverse import FIRST_PROBE, TraverseEnv
from jaxtrav.eval.rollout import drive_policy, episode_stats, run_episodes
from jaxtrav.terrain import TerrainBank, generate, make_terrain

# name -> (family, params, start x offset from obstacle_x or None for the default start)
SCENARIOS = {
    "flat": ("flat", {"roughness": 0.0}, None),
    "step_up_0.20": ("step_up", {"height": 0.20}, None),
    "step_down_0.30": ("step_down", {"height": 0.30}, None),
    "stairs_on_0.12x0.30": ("stairs", {"rise": 0.12, "run": 0.30}, 0.45),
    "pit_0.8": ("pit", {"depth": 0.8, "length": 0.8}, None),
    "foil_flat": ("foil_flat", {"patch": 0.6}, None),
}


def scenario_terrains(sim: SimConfig) -> list:
    out = []
    for i, (name, (family, params, dx)) in enumerate(SCENARIOS.items()):
        t = make_terrain(sim.terrain, family, params, seed=1000 + i)
        start = np.array([sim.terrain.start_x, 0.0, 0.0], np.float32)
        if dx is not None:
            start[0] = sim.terrain.obstacle_x + dx
        out.append((name, dataclasses.replace(t, start=start)))
    return out


def build_bank(cfg: DemoConfig) -> tuple[TerrainBank, list]:
    sim = cfg.sim
    named = scenario_terrains(sim)
    for f in sim.terrain.families:
        for i in range(cfg.episodes_per_cell):
            named.append((f"{f}[{cfg.split}]", generate(sim.terrain, f, cfg.split, cfg.seed * 1000 + i)))
    fams = tuple(dict.fromkeys(t.family for _, t in named))
    return TerrainBank.stack([t for _, t in named], sim.terrain.cell_size, fams), [n for n, _ in named]


def run_matrix(cfg: DemoConfig, env: TraverseEnv | None = None, bank: TerrainBank | None = None,
               names: list | None = None) -> dict:
    """Run every configuration on every terrain of the bank; returns rows, checks and timings."""
    if bank is None:
        bank, names = build_bank(cfg)
    env = env or TraverseEnv(cfg.sim, bank)
    n_t = len(bank)
    tids = np.tile(np.arange(n_t), len(CONFIG_NAMES))
    confs = np.repeat(np.arange(len(CONFIG_NAMES)), n_t)
    t0 = time.time()
    metrics, alive = run_episodes(env, drive_policy, jax.random.PRNGKey(cfg.seed), tids, confs,
                                  params=jnp.asarray(confs, jnp.int32))
    wall = time.time() - t0
    st = episode_stats(metrics, alive)
    rows: dict = {}
    for b in range(len(tids)):
        row = rows.setdefault(names[tids[b]], {c: [] for c in CONFIG_NAMES})
        row[CONFIG_NAMES[confs[b]]].append({k: float(v[b]) for k, v in st.items()})
    table = {name: {c: _summ(eps) for c, eps in row.items()} for name, row in rows.items()}
    start_x = {names[t]: float(bank.start[t, 0]) for t in range(n_t)}
    checks = _checks(table, start_x)
    decisions = int(alive.sum())
    return {"table": table, "checks": checks, "wall_s": wall, "decisions": decisions,
            "backend": env.physics.name}


def _summ(eps: list) -> dict:
    return {"success": float(np.mean([e["success"] for e in eps])),
            "flipped": float(np.mean([e["flipped"] for e in eps])),
            "fell": float(np.mean([e["fell"] for e in eps])),
            "diverged": float(np.mean([e["diverged"] for e in eps])),
            "max_pitch_deg": float(np.mean([e["max_pitch_deg"] for e in eps])),
            "max_x": float(np.mean([e["max_x"] for e in eps])),
            "goal": float(np.mean([e["goal"] for e in eps])),
            "steps": float(np.mean([e["steps"] for e in eps]))}


def _checks(t: dict, start_x: dict) -> dict:
    c = {}
    c["flat: every configuration progresses >= 2 m"] = all(
        t["flat"][k]["max_x"] - start_x["flat"] >= 2.0 for k in CONFIG_NAMES)
    c["step up 0.2 m: climbed in L, not in V"] = (t["step_up_0.20"]["L"]["goal"] == 1.0
                                                 and t["step_up_0.20"]["V"]["goal"] == 0.0)
    c["step down 0.3 m: U keeps |pitch| lower than V"] = (
        t["step_down_0.30"]["U"]["max_pitch_deg"] < t["step_down_0.30"]["V"]["max_pitch_deg"])
    c["stairs 0.12 x 0.30 m: climbed in I once on them"] = t["stairs_on_0.12x0.30"]["I"]["goal"] == 1.0
    c["pit: ends the episode (fall or flip) in every configuration"] = all(
        t["pit_0.8"][k]["fell"] + t["pit_0.8"][k]["flipped"] > 0 and t["pit_0.8"][k]["success"] == 0
        for k in CONFIG_NAMES)
    return c


def foil_probe_check(env: TraverseEnv, terrain_id: int, key=None, max_approach: int = 12) -> dict:
    """Drive in V towards the reflective patch until NaN cells appear in the arm's reach, then probe each
    of them once. Returns the NaN arm cells before and after probing."""
    key = key if key is not None else jax.random.PRNGKey(0)
    s = env.cfg.sensing
    reset = jax.jit(env.reset)
    step = jax.jit(env.step)
    state = reset(key, jnp.int32(terrain_id), jnp.int32(CONFIG_NAMES.index("V")))
    arm = slice(s.arm_first_line - 1, s.arm_last_line)

    def nan_arm(st):
        h, _, _ = env.dem(st.pipeline_state)
        return np.argwhere(np.isnan(np.asarray(h)[arm]))
    approach = 0
    while len(nan_arm(state)) == 0 and approach < max_approach:
        state = step(state, jnp.int32(CONFIG_NAMES.index("V")))
        approach += 1
    before = nan_arm(state)
    n_dem_nan = int(np.isnan(np.asarray(env.dem(state.pipeline_state)[0])).sum())
    for line, col in before:
        state = step(state, jnp.int32(FIRST_PROBE + int(line) * s.dem_cols + int(col)))
    after = nan_arm(state)
    return {"approach_decisions": approach, "nan_dem_cells": n_dem_nan, "nan_arm_before": int(len(before)),
            "nan_arm_after": int(len(after)), "probes": int(len(before))}


def format_table(result: dict) -> str:
    lines = [f"Behaviour matrix ({result['backend']} backend): success % / flip-over % / mean max |pitch| deg",
             "", "| terrain | " + " | ".join(CONFIG_NAMES) + " |", "|---|" + "---|" * len(CONFIG_NAMES)]
    for name, row in result["table"].items():
        cells = [f"{100 * row[c]['success']:.0f} / {100 * row[c]['flipped']:.0f} / {row[c]['max_pitch_deg']:.0f}"
                 for c in CONFIG_NAMES]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("")
    for k, ok in result["checks"].items():
        lines.append(f"- [{'x' if ok else ' '}] {k}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default=None, help="YAML of DemoConfig (default: built-in defaults)")
    p.add_argument("--set", nargs="*", default=[], help="overrides key.sub=value")
    p.add_argument("--json", default=None, help="write the result as JSON here")
    args = p.parse_args(argv)
    cfg = load(DemoConfig, args.config, args.set)
    return run_and_print(cfg, args.json)


def run_and_print(cfg: DemoConfig, json_path: str | None = None) -> int:
    bank, names = build_bank(cfg)
    env = TraverseEnv(cfg.sim, bank)
    res = run_matrix(cfg, env, bank, names)
    res["foil"] = foil_probe_check(env, names.index("foil_flat"))
    res["checks"]["reflective patch: NaN cells in the DEM that probes fill"] = (
        res["foil"]["nan_arm_before"] > 0 and res["foil"]["nan_arm_after"] == 0)
    print(format_table(res))
    print(f"\nfoil: {json.dumps(res['foil'])}")
    print(f"{res['decisions']} decisions in {res['wall_s']:.1f} s (including compilation)")
    if json_path:
        with open(json_path, "w") as f:
            json.dump(res, f, indent=1)
    return 0 if all(res["checks"].values()) else 1


if __name__ == "__main__":
    import jaxtrav
    jaxtrav.configure_xla()  # before jax starts its backend
    sys.exit(main())
