"""Physics first (val only): fixed configurations on val48 shifted episodes under physics variants; per family,
crashes and decisions whose peak body angular speed exceeds 3 rad/s."""
import sys, dataclasses, time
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
variant, configs = sys.argv[1], sys.argv[2]
dyn = sys.argv[3] if len(sys.argv) > 3 else "shifted"
over = dict(kv.split("=") for kv in variant.split(",") if "=" in kv)
rl = load_rl("checkpoints/rl_quick_s5_mm")
sim = with_val_families(closed_loop_sim(rl.sim), val_families_arg("all"))
ph = dataclasses.replace(sim.physics, **{k: (float(v) if k == "timestep" else int(v) if k in ("iterations", "ls_iterations") else v) for k, v in over.items()})
sim = dataclasses.replace(sim, physics=ph)
env = suite_env(sim, "val", 48, 12345, dynamics=dyn)
tids, drawn, k_run = episode_draws(env, 3, 12345)
passable = np.asarray(env.bank.passable)[tids]
fam = np.asarray(env.bank.family_id)[tids]
fnames = env.bank.families if hasattr(env.bank, "families") else None
ro = Rollouts(env)
scale = sim.env.reward.ang_rate
for c in configs:
    ci = "IVLU".index(c)
    t0 = time.time()
    pol = lambda obs, state, key, ci=ci: jnp.full(obs.shape[:-1], ci, jnp.int32)
    m, alive = ro.run(pol, k_run, tids, drawn)
    end = {k: (m[k] * alive).sum(0) > 0 for k in ("success", "flipped", "fell")}
    crash = end["flipped"] | end["fell"]
    peak = -m["reward/ang_rate"] / scale * alive
    ep3 = (peak > 3).sum(0) > 0
    rows = []
    for f in np.unique(fam):
        s = fam == f
        name = fnames[f] if fnames is not None else str(f)
        rows.append(f"{name}:{int(crash[s].sum())}/{int(ep3[s].sum())}")
    print(f"[{variant}] fixed {c} ({time.time()-t0:.0f} s): passable success {end['success'][passable].mean()*100:.1f} %, "
          f"passable crashes {int((crash & passable).sum())}, passable episodes with peak |w|>3: {int(ep3[passable].sum())}; "
          f"per family crashes/peak>3 episodes: {' '.join(rows)}", flush=True)
