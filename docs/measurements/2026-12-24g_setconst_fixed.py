"""Physics first (val only): fixed I, L, U on val48 shifted episodes; crashes on passable ground and decisions
whose peak body angular speed exceeds 4 rad/s, with the native backend as it is (A) or with the model's
mass-derived constants recomputed for each episode's masses (B: mj_setConst after scaling)."""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax.numpy as jnp, numpy as np, mujoco
from jaxtrav.agents.trained import load_rl
from jaxtrav.baseline.closed_loop import closed_loop_sim
from jaxtrav.compare.report import episode_draws
from jaxtrav.eval.rollout import Rollouts
from jaxtrav.eval.suite import suite_env
from jaxtrav.studies.gate_eps import with_val_families, val_families_arg
from jaxtrav.config import CONFIG_NAMES
from jaxtrav.physics import backends
variant = sys.argv[1]
if variant == "B":
    orig = backends.NativePhysics._set_scale
    def _set_scale(self, k, model, v):
        fresh = self._model_scale[k] is None or not np.array_equal(self._model_scale[k], v)
        orig(self, k, model, v)
        if fresh:
            mujoco.mj_setConst(model, self._datas[0])
    backends.NativePhysics._set_scale = _set_scale
rl = load_rl("checkpoints/rl_quick_s5_mm")
sim = with_val_families(closed_loop_sim(rl.sim), val_families_arg("all"))
env = suite_env(sim, "val", 48, 12345, dynamics=sys.argv[2] if len(sys.argv) > 2 else "shifted")
tids, drawn, k_run = episode_draws(env, 3, 12345)
passable = np.asarray(env.bank.passable)[tids]
fam = np.asarray(env.bank.family_id)[tids]
names = env.bank.family_names if hasattr(env.bank, "family_names") else None
ro = Rollouts(env)
scale = sim.env.reward.ang_rate
for c in (0, 2, 3):
    pol = lambda obs, state, key, c=c: jnp.full(obs.shape[:-1], c, jnp.int32)
    m, alive = ro.run(pol, k_run, tids, drawn)
    end = {k: (m[k] * alive).sum(0) > 0 for k in ("success", "flipped", "fell")}
    crash = end["flipped"] | end["fell"]
    peak = -m["reward/ang_rate"] / scale * alive
    print(f"{variant} fixed {CONFIG_NAMES[c]}: success on passable {end['success'][passable].mean()*100:.1f} %, crashes on passable "
          f"{int((crash & passable).sum())}, crashes all {int(crash.sum())}; decisions with peak |w| > 4 rad/s: {int((peak > 4).sum())} "
          f"in {int(((peak > 4).sum(0) > 0).sum())} episodes; on passable ground: {int((peak[:, passable] > 4).sum())} in {int(((peak[:, passable] > 4).sum(0) > 0).sum())} episodes, "
          f"> 2.5: {int((peak[:, passable] > 2.5).sum())}, max {peak[:, passable].max():.1f}", flush=True)
