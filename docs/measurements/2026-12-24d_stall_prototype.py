"""Prototype, kept with its log (not part of the package): the default's acting rule with a stall rule in front: the configuration the robot
is stalled in is not choosable. Reads val only.

    python docs/measurements/2026-12-24d_stall_prototype.py nominal,shifted 0.1:0.02:1 0.1:0.0:1   (SPEED:CURRENT[:KNOWN])
"""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax, jax.numpy as jnp, numpy as np
from jaxtrav.agents.trained import load_rl
from jaxtrav.agents.qat import decide
from jaxtrav.eval.suite import suite_env, terrain_layout
from jaxtrav.eval.rollout import Rollouts
rl = load_rl("checkpoints/rl_quick_s5_mm"); agent = rl.agent
spec = agent.layout; P = 2 * spec.n_dem + spec.n_arm
def make(frac, cur_thr, known=0.0):
    def pol(params, obs, state, key):
        q, g, qc, m = agent.heads(params, obs)
        q = agent.choosable(q, obs)
        vreal, vcmd = obs[:, P + 2], obs[:, P + 3]
        cur = jnp.maximum(obs[:, P + 4], obs[:, P + 5])
        cfg = jnp.argmax(obs[:, P + 10:P + 14], -1)
        stalled = (vreal < frac * vcmd) & (cur > cur_thr)
        if known >= 1: stalled = stalled & jnp.all(spec.known_arm(obs), -1)
        if known >= 2: stalled = stalled & ~jnp.any(spec.failed_arm(obs), -1)
        q = jnp.where(stalled[:, None] & (jnp.arange(4)[None] == cfg[:, None]), -jnp.inf, q)
        return agent.filtered(decide(q, g, qc, m, agent.eps), obs)
    return pol
variants = [(None, None)] + [tuple(map(float, v.split(":"))) for v in sys.argv[2:]]
for dyn in sys.argv[1].split(","):
    env = suite_env(rl.sim, "val", 16, 12345, dynamics=dyn)
    fams = env.bank.families
    key = jax.random.PRNGKey(12345); tids = terrain_layout(env, 3); b = len(tids)
    k_conf, k_run = jax.random.split(key)
    configs = np.asarray(jax.random.randint(k_conf, (b,), 0, 4), np.int32)
    fam = np.array([fams[env.bank.family_id[t]] for t in tids])
    ro = Rollouts(env)
    for v in variants:
        pol = rl.agent.policy() if v[0] is None else make(*v)
        S = []; line = []
        for si in range(len(rl.seeds)):
            mt, alive = ro.run(pol, k_run, tids, configs, params=rl.seed_params(si))
            last = alive.sum(0) - 1; idx = np.arange(b)
            end = {k: mt[k][last, idx] > 0 for k in ("success", "flipped", "fell", "stuck_out", "timeout")}
            sw = (mt["switches"] * alive).sum(0)
            S.append(end["success"])
            crf = sorted(set(fam[end["flipped"] | end["fell"]])); line.append(f"s{si} {crf} {end['success'].mean()*100:.1f} st{end['stuck_out'].sum()} cr{(end['flipped']|end['fell']).sum()} to{(end['timeout'] & env.bank.passable[tids]).sum()} sw{sw.mean():.2f}")
        S = np.array(S)
        pf = {f: round(S[:, fam == f].mean() * 100) for f in fams}
        print(dyn, "baseline" if v[0] is None else f"frac={v[0]} cur>{v[1]} known={v[2:]}", f"mean {S.mean()*100:.2f} worst {S.mean(1).min()*100:.1f}", "|", "; ".join(line), flush=True)
        print("    ", {k: x for k, x in pf.items() if x < 100}, flush=True)
