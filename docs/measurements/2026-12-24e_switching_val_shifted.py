"""Physics first (val only; run from the repo root with PYTHONPATH=.): configurations switched at random every decision (a fair coin
between two, or uniform over several) on val under shifted dynamics; flip-overs on passable ground, by family and by drawn friction."""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax, jax.numpy as jnp, numpy as np
from jaxtrav.agents.trained import load_rl
from jaxtrav.baseline.closed_loop import closed_loop_sim
from jaxtrav.compare.report import episode_draws
from jaxtrav.eval.rollout import Rollouts
from jaxtrav.eval.suite import suite_env
from jaxtrav.studies.gate_eps import with_val_families, val_families_arg
from jaxtrav.studies.crash_draws import _record
rl = load_rl("checkpoints/rl_quick_s5_mm")  # only its sim config (the default's env) is used
dyn = sys.argv[1] if len(sys.argv) > 1 else "shifted"
env = suite_env(with_val_families(closed_loop_sim(rl.sim), val_families_arg("all")), "val", 16, 12345, dynamics=dyn)
tids, drawn, k_run = episode_draws(env, 3, 12345)
fams = np.asarray(env.bank.families)[np.asarray(env.bank.family_id)[tids]]
passable = np.asarray(env.bank.passable)[tids]
ro = Rollouts(env)
pols = {}
for a, b in (("I", "V"), ("L", "V"), ("U", "V"), ("I", "L"), ("I", "U"), ("L", "U")):
    ia, ib = "IVLU".index(a), "IVLU".index(b)
    # a fair coin each decision between the two
    pols[f"{a}<->{b}"] = lambda obs, state, key, ia=ia, ib=ib: jnp.where(jax.random.bernoulli(key, 0.5, obs.shape[:-1]), ia, ib).astype(jnp.int32)
pols["random IVLU"] = lambda obs, state, key: jax.random.randint(key, obs.shape[:-1], 0, 4).astype(jnp.int32)
pols["random ILU"] = lambda obs, state, key: jnp.array([0, 2, 3])[jax.random.randint(key, obs.shape[:-1], 0, 3)].astype(jnp.int32)
for name, pol in pols.items():
    m, alive = ro.run(pol, k_run, tids, drawn, record=_record)
    fr = m["friction"][0]
    flip = ((m["flipped"] * alive).sum(0) > 0)
    lo = fr < 0.7
    byf = {str(f): int((flip & passable)[fams == f].sum()) for f in np.unique(fams) if (flip & passable)[fams == f].sum()}
    print(f"{dyn} {name} (coin each decision): flips on passable {(flip & passable).sum()} of {passable.sum()}; "
          f"friction<0.7: {(flip & passable & lo).sum()} of {(passable & lo).sum()}; by family {byf}", flush=True)
