"""Every fixed configuration on val (16 terrains a family, 3 episodes, every val-only family of this version),
the episodes of gate_eps / crash_draws (the same terrains, start configurations and keys); success % per family
(run from the repo root with PYTHONPATH=.; argument: nominal or shifted)."""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax.numpy as jnp, numpy as np
from jaxtrav.agents.trained import load_rl
from jaxtrav.baseline.closed_loop import closed_loop_sim
from jaxtrav.compare.report import episode_draws
from jaxtrav.config import CONFIG_NAMES
from jaxtrav.eval.rollout import Rollouts
from jaxtrav.eval.suite import suite_env
from jaxtrav.studies.gate_eps import val_families_arg, with_val_families

rl = load_rl("checkpoints/rl_quick_s5_mm")  # only its sim config (the default's env) is used
dyn = sys.argv[1] if len(sys.argv) > 1 else "nominal"
env = suite_env(with_val_families(closed_loop_sim(rl.sim), val_families_arg("all")), "val", 16, 12345, dynamics=dyn)
tids, drawn, k_run = episode_draws(env, 3, 12345)
fams = np.asarray(env.bank.families)[np.asarray(env.bank.family_id)[tids]]
ro = Rollouts(env)
rows = {}
for c, name in enumerate(CONFIG_NAMES):
    pol = lambda obs, state, key, c=c: jnp.full(obs.shape[:-1], c, jnp.int32)
    m, alive = ro.run(pol, k_run, tids, drawn)
    succ = (m["success"] * alive).sum(0) > 0
    crash = ((m["flipped"] + m["fell"]) * alive).sum(0) > 0
    rows[name] = {f: (100 * succ[fams == f].mean(), int(crash[fams == f].sum())) for f in env.bank.families}
print(f"## {dyn}: success % (crashes) of {int((fams == env.bank.families[0]).sum())} episodes a family")
print("| family | " + " | ".join(CONFIG_NAMES) + " |")
print("|---|" + "---|" * len(CONFIG_NAMES))
for f in env.bank.families:
    print(f"| {f} | " + " | ".join(f"{rows[n][f][0]:.1f} ({rows[n][f][1]})" for n in CONFIG_NAMES) + " |")
