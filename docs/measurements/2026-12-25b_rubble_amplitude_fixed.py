"""Physics first (run from the repo root with PYTHONPATH=.): how rough rubble can be before no fixed
configuration crosses it. Rubble terrains of each amplitude (m), the default's env stepped at the eval step,
nominal and shifted dynamics; goals / stuck / crashes of always-I, V, L and U, one episode a terrain."""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax, jax.numpy as jnp, numpy as np
from jaxtrav.agents.trained import load_rl
from jaxtrav.baseline.closed_loop import closed_loop_sim
from jaxtrav.config import CONFIG_NAMES
from jaxtrav.env.traverse import TraverseEnv
from jaxtrav.eval.rollout import drive_policy, run_episodes
from jaxtrav.terrain import TerrainBank, make_terrain

amps = [float(a) for a in sys.argv[1].split(",")] if len(sys.argv) > 1 else [0.06, 0.08, 0.09, 0.10, 0.11, 0.12, 0.14]
per = int(sys.argv[2]) if len(sys.argv) > 2 else 12
sim = closed_loop_sim(load_rl("checkpoints/rl_quick_s5_mm").sim)
rng = np.random.default_rng(2025)
built, amp_of = [], []
for a in amps:
    for i in range(per):
        p = {"amplitude": a, "obstacle_x": float(rng.uniform(sim.terrain.obstacle_x - sim.terrain.obstacle_jitter,
                                                              sim.terrain.obstacle_x + sim.terrain.obstacle_jitter)),
             "start_yaw": float(rng.uniform(-sim.terrain.start_yaw, sim.terrain.start_yaw))}
        built.append(make_terrain(sim.terrain, "rubble", p, 1000 + i))
        amp_of.append(a)
bank = TerrainBank.stack(built, sim.terrain.cell_size)
amp_of = np.asarray(amp_of)
n = len(built)
for dyn in ("nominal", "shifted"):
    env = TraverseEnv(sim.under(dyn, "eval"), bank)
    print(f"## {dyn}: goals / crashes of {per} terrains an amplitude")
    print("| amplitude (m) | " + " | ".join(CONFIG_NAMES) + " |")
    print("|---|" + "---|" * len(CONFIG_NAMES))
    res = {}
    for c, name in enumerate(CONFIG_NAMES):
        m, alive = run_episodes(env, drive_policy, jax.random.PRNGKey(0), np.arange(n), np.full(n, c, np.int32),
                                params=jnp.full(n, c, jnp.int32))
        res[name] = ((m["goal_reached"] * alive).sum(0) > 0, ((m["flipped"] + m["fell"]) * alive).sum(0) > 0)
    for a in amps:
        sel = amp_of == a
        print(f"| {a:.2f} | " + " | ".join(f"{int(g[sel].sum())}/{int(k[sel].sum())}" for g, k in res.values()) + " |",
              flush=True)
