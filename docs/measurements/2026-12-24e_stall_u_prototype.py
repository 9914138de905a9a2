"""Prototype (val only; run from the repo root with PYTHONPATH=.): the default (pp) acting rule, and a variant in which a stall on sensed ground drives U
(the configuration with the highest clearance) unless U is the configuration stalled in; val 16x16, 3 episodes,
every val-only family.   python stall_u_prototype.py nominal,shifted"""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax, jax.numpy as jnp, numpy as np
from jaxtrav.agents.trained import load_rl, with_stall_flag, with_acting_flags
from jaxtrav.agents.qat import decide
from jaxtrav.config import CONFIG_NAMES
from jaxtrav.eval.suite import suite_env
from jaxtrav.compare.report import episode_draws
from jaxtrav.eval.rollout import Rollouts
from jaxtrav.studies.gate_eps import with_val_families, val_families_arg
from jaxtrav.baseline.closed_loop import closed_loop_sim
rl = with_acting_flags(with_stall_flag(load_rl("checkpoints/rl_quick_s5_mm"), "on"), "I,L,U", "contact"); agent = rl.agent
sim = with_val_families(closed_loop_sim(rl.sim), val_families_arg("all"))
U = CONFIG_NAMES.index("U")

def stall_u(params, obs, state, key):
    q, g, qc, m = agent.heads(params, obs)
    qa = agent.choosable(q, obs)
    in_u = agent.layout.config_onehot(obs)[..., U] > 0.5
    lift_u = agent.stalled(obs) & ~in_u & jnp.isfinite(qa[..., U])
    qa = qa.at[..., U].set(jnp.where(lift_u, jnp.max(qa, -1) + 1e-3, qa[..., U]))
    return agent.filtered(decide(qa, g, qc, m, agent.eps), obs)

for dyn in sys.argv[1].split(","):
    env = suite_env(sim, "val", 16, 12345, dynamics=dyn)
    tids, drawn, k_run = episode_draws(env, 3, 12345); b = len(tids)
    fams = np.asarray(env.bank.families)[np.asarray(env.bank.family_id)[tids]]
    passable = np.asarray(env.bank.passable)[tids]
    ro = Rollouts(env)
    for name, pol in (("(pp)", agent.policy()), ("(pp), a stall drives U", stall_u)):
        S = []; line = []; tot = {"crash": 0, "timeout": 0, "stuck": 0}
        for si in range(len(rl.seeds)):
            mt, alive = ro.run(pol, k_run, tids, drawn, params=rl.seed_params(si))
            end = {k: ((mt[k] * alive).sum(0) > 0) for k in ("success", "flipped", "fell", "stuck_out", "timeout")}
            S.append(end["success"])
            cr = (end["flipped"] | end["fell"]).sum(); to = (end["timeout"] & passable).sum(); st = end["stuck_out"].sum()
            tot["crash"] += cr; tot["timeout"] += to; tot["stuck"] += st
            line.append(f"s{si} {end['success'].mean()*100:.1f} crashes {cr} waits {to} stuck {st}")
        S = np.array(S)
        pf = {str(f): round(S[:, fams == f].mean() * 100) for f in np.unique(fams)}
        print(f"{dyn} | {name} | mean {S.mean()*100:.2f} | worst {S.mean(1).min()*100:.1f} | crashes {tot['crash']} | "
              f"waits {tot['timeout']} | stuck {tot['stuck']} | " + "; ".join(line), flush=True)
        print("    below 100:", {k: x for k, x in pf.items() if x < 100}, flush=True)
