"""Physics first (val only; run from the repo root with PYTHONPATH=.): every fixed configuration on val (16 terrains a family, 3 episodes, every val-only family)
under shifted dynamics, the episodes of crash_draws/gate_eps; flip-overs per family and by the drawn friction."""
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
env = suite_env(with_val_families(closed_loop_sim(rl.sim), val_families_arg("all")), "val", 16, 12345, dynamics=dyn)
tids, drawn, k_run = episode_draws(env, 3, 12345)
fams = np.asarray(env.bank.families)[np.asarray(env.bank.family_id)[tids]]
passable = np.asarray(env.bank.passable)[tids]
ro = Rollouts(env)
for c, name in enumerate(CONFIG_NAMES):
    pol = lambda obs, state, key, c=c: jnp.full(obs.shape[:-1], c, jnp.int32)
    m, alive = ro.run(pol, k_run, tids, drawn, record=_record)
    fr = m["friction"][0]
    flip = ((m["flipped"] * alive).sum(0) > 0); fell = ((m["fell"] * alive).sum(0) > 0)
    succ = ((m["success"] * alive).sum(0) > 0)
    byf = {f: int(flip[fams == f].sum()) for f in np.unique(fams) if flip[fams == f].sum()}
    lo = fr < 0.7
    print(f"{dyn} fixed {name}: success on passable {succ[passable].mean()*100:.1f} %, flips {flip.sum()} "
          f"(passable {flip[passable].sum()}), falls {fell.sum()}; flips on passable with friction<0.7: "
          f"{(flip & passable & lo).sum()} of {(passable & lo).sum()}, friction>=0.7: {(flip & passable & ~lo).sum()} of {(passable & ~lo).sum()}; by family {byf}", flush=True)
