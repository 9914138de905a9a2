"""Physics first (val only; run from the repo root with PYTHONPATH=.): every fixed configuration on val at 48 terrains
a family (3 episodes, every val-only family) under shifted dynamics, the episodes of crash_draws at --per-family 48;
flip-overs per family, and the rubble_rough slots where each configuration flips (to set beside the default's
crash_draws listing at the same slots)."""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax.numpy as jnp, numpy as np
from jaxtrav.agents.trained import load_rl
from jaxtrav.baseline.closed_loop import closed_loop_sim
from jaxtrav.compare.report import episode_draws
from jaxtrav.eval.rollout import Rollouts
from jaxtrav.eval.suite import suite_env
from jaxtrav.studies.gate_eps import with_val_families, val_families_arg
from jaxtrav.studies.crash_draws import _record
from jaxtrav.config import CONFIG_NAMES
rl = load_rl("checkpoints/rl_quick_s5_mm")  # only its sim config (the default's env) is used
dyn = sys.argv[1] if len(sys.argv) > 1 else "shifted"
per_family = int(sys.argv[2]) if len(sys.argv) > 2 else 48
env = suite_env(with_val_families(closed_loop_sim(rl.sim), val_families_arg("all")), "val", per_family, 12345,
                dynamics=dyn)
tids, drawn, k_run = episode_draws(env, 3, 12345)
fams = np.asarray(env.bank.families)[np.asarray(env.bank.family_id)[tids]]
passable = np.asarray(env.bank.passable)[tids]
ro = Rollouts(env)
for c, name in enumerate(CONFIG_NAMES):
    pol = lambda obs, state, key, c=c: jnp.full(obs.shape[:-1], c, jnp.int32)
    m, alive = ro.run(pol, k_run, tids, drawn, record=_record)
    flip = ((m["flipped"] * alive).sum(0) > 0); fell = ((m["fell"] * alive).sum(0) > 0)
    succ = ((m["success"] * alive).sum(0) > 0)
    byf = {str(f): int(flip[fams == f].sum()) for f in np.unique(fams) if flip[fams == f].sum()}
    rr = fams == "rubble_rough"
    print(f"{dyn} fixed {name}, {per_family} a family: success on passable {succ[passable].mean()*100:.1f} %, "
          f"rubble_rough success {succ[rr].mean()*100:.1f} % of {rr.sum()}, flips {flip.sum()} "
          f"(passable {flip[passable].sum()}), falls {fell.sum()}; by family {byf}; rubble_rough flip slots "
          f"{np.nonzero(flip & rr)[0].tolist()}", flush=True)
