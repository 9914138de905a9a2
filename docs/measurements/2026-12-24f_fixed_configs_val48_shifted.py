"""Physics first (val only; run from the repo root with PYTHONPATH=.): fixed I, L and U on the episodes of
crash_draws --per-family 48 --dynamics shifted (every val family, 3 episodes a terrain): how often each flips on
passable ground, and what each does on the episodes where the default (rr) crashed.
    python fixed_configs_val48_shifted.py CRASHES.json"""
import json, sys
import jaxtrav
jaxtrav.configure_xla()
import jax.numpy as jnp, numpy as np
from jaxtrav.agents.trained import load_rl
from jaxtrav.baseline.closed_loop import closed_loop_sim
from jaxtrav.compare.report import episode_draws
from jaxtrav.eval.rollout import Rollouts
from jaxtrav.eval.suite import suite_env
from jaxtrav.studies.gate_eps import with_val_families, val_families_arg
from jaxtrav.config import CONFIG_NAMES
crashes = json.load(open(sys.argv[1]))["crashes"]
rl = load_rl("checkpoints/rl_quick_s5_mm")  # only its sim config (the default's env) is used
env = suite_env(with_val_families(closed_loop_sim(rl.sim), val_families_arg("all")), "val", 48, 12345, dynamics="shifted")
tids, drawn, k_run = episode_draws(env, 3, 12345)
passable = np.asarray(env.bank.passable)[tids]
ro = Rollouts(env)
at = {}
for c in (0, 2, 3):
    name = CONFIG_NAMES[c]
    pol = lambda obs, state, key, c=c: jnp.full(obs.shape[:-1], c, jnp.int32)
    m, alive = ro.run(pol, k_run, tids, drawn)
    end = {k: (m[k] * alive).sum(0) > 0 for k in ("success", "flipped", "fell")}
    crash = end["flipped"] | end["fell"]
    print(f"fixed {name}: {len(tids)} episodes, success on passable {end['success'][passable].mean()*100:.1f} %, "
          f"crashes on passable {int((crash & passable).sum())}", flush=True)
    at[name] = {"success": end["success"], "crash": crash}
print("the default's crash episodes, and what each fixed configuration does there:")
for cr in crashes:
    s = cr["slot"]
    row = ", ".join(f"{n} {'crash' if at[n]['crash'][s] else 'success' if at[n]['success'][s] else 'neither'}"
                    for n in at)
    print(f"  seed {cr['seed']} slot {s} {cr['family']} (passable {bool(passable[s])}): {row}", flush=True)
