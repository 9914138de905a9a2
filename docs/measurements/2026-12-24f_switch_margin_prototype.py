"""Prototype (val only; run from the repo root with PYTHONPATH=.): the default (rr) acting rule, and a variant with a
switching margin: the configuration being driven keeps its place unless another choosable one is worth more than
``margin`` above it (return units, values relative to STOP); the stall rule, which takes the stalled configuration
out first, still leaves. Val, every val-only family, 3 episodes a terrain.
    python switch_margin_prototype.py DYNAMICS PER_FAMILY MARGIN[,MARGIN...]"""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax.numpy as jnp, numpy as np
from jaxtrav.agents.trained import load_rl, with_stall_flag, with_acting_flags
from jaxtrav.agents.qat import decide
from jaxtrav.eval.suite import suite_env
from jaxtrav.compare.report import episode_draws
from jaxtrav.eval.rollout import Rollouts
from jaxtrav.studies.gate_eps import with_val_families, val_families_arg
from jaxtrav.baseline.closed_loop import closed_loop_sim
rl = with_acting_flags(with_stall_flag(load_rl("checkpoints/rl_quick_s5_mm"), "on"), "I,L,U", "contact", "U")
agent = rl.agent
sim = with_val_families(closed_loop_sim(rl.sim), val_families_arg("all"))
dyn, per_family, margins = sys.argv[1], int(sys.argv[2]), [float(m) for m in sys.argv[3].split(",")]


def with_margin(margin):
    def pol(params, obs, state, key):
        q, g, qc, m = agent.heads(params, obs)
        qa = agent.choosable(q, obs)                      # [B, 4], -inf where not choosable
        here = agent.layout.config_onehot(obs) > 0.5
        rank = jnp.argmax(jnp.where(here, qa + margin, qa), -1)          # the driven one ranked margin higher
        qd = jnp.where(jnp.arange(4) == rank[..., None], jnp.max(qa, -1, keepdims=True), -jnp.inf)
        return agent.filtered(decide(qd, g, qc, m, agent.eps), obs)   # drive or stop as without the margin
    return pol


env = suite_env(sim, "val", per_family, 12345, dynamics=dyn)
tids, drawn, k_run = episode_draws(env, 3, 12345)
fams = np.asarray(env.bank.families)[np.asarray(env.bank.family_id)[tids]]
passable = np.asarray(env.bank.passable)[tids]
ro = Rollouts(env)
for name, pol in [("(rr)", agent.policy())] + [(f"(rr), switching margin {m:g}", with_margin(m)) for m in margins]:
    S = []; line = []; tot = {"crash": 0, "timeout": 0, "stuck": 0, "switches": 0.0}
    for si in range(len(rl.seeds)):
        mt, alive = ro.run(pol, k_run, tids, drawn, params=rl.seed_params(si))
        end = {k: ((mt[k] * alive).sum(0) > 0) for k in ("success", "flipped", "fell", "stuck_out", "timeout")}
        S.append(end["success"])
        cr = (end["flipped"] | end["fell"]).sum(); to = (end["timeout"] & passable).sum(); st = end["stuck_out"].sum()
        sw = float((mt["switches"] * alive).sum(0).mean())
        tot["crash"] += cr; tot["timeout"] += to; tot["stuck"] += st; tot["switches"] += sw / len(rl.seeds)
        line.append(f"s{si} {end['success'].mean()*100:.1f} crashes {cr} waits {to} stuck {st}")
    S = np.array(S)
    pf = {str(f): round(S[:, fams == f].mean() * 100) for f in np.unique(fams)}
    print(f"{dyn} | {name} | mean {S.mean()*100:.2f} | worst {S.mean(1).min()*100:.1f} | crashes {tot['crash']} | "
          f"waits {tot['timeout']} | stuck {tot['stuck']} | switches/episode {tot['switches']:.2f} | " + "; ".join(line),
          flush=True)
    print("    below 100:", {k: x for k, x in pf.items() if x < 100}, flush=True)
