"""Prototype (val only): the default's acting rule with V never chosen (its value at -inf before the rule, as the
V veto does where it fires), against the default. 16 terrains a family, 3 episodes, every val-only family, the
default's stall rule on.   python nov_prototype.py nominal,shifted"""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax, jax.numpy as jnp, numpy as np
from jaxtrav.agents.trained import load_rl, with_stall_flag
from jaxtrav.agents.qat import decide, V_CONFIG
from jaxtrav.eval.suite import suite_env
from jaxtrav.compare.report import episode_draws
from jaxtrav.eval.rollout import Rollouts
from jaxtrav.studies.gate_eps import with_val_families, val_families_arg
from jaxtrav.baseline.closed_loop import closed_loop_sim
rl = with_stall_flag(load_rl("checkpoints/rl_quick_s5_mm"), "on"); agent = rl.agent
sim = with_val_families(closed_loop_sim(rl.sim), val_families_arg("all"))

def no_v(params, obs, state, key):
    q, g, qc, m = agent.heads(params, obs)
    q = agent.choosable(q, obs).at[..., V_CONFIG].set(-jnp.inf)
    return agent.filtered(decide(q, g, qc, m, agent.eps), obs)

for dyn in sys.argv[1].split(","):
    env = suite_env(sim, "val", 16, 12345, dynamics=dyn)
    tids, drawn, k_run = episode_draws(env, 3, 12345); b = len(tids)
    fams = np.asarray(env.bank.families)[np.asarray(env.bank.family_id)[tids]]
    passable = np.asarray(env.bank.passable)[tids]
    ro = Rollouts(env)
    from jaxtrav.robot.mjcf import RobotLayout
    lay = agent.layout; nd = lay.n_dem; robot = rl.sim.robot
    def no_v_contact(params, obs, state, key, env=env):
        q, g, qc, m = agent.heads(params, obs)
        off = env.layout.clearance(robot, lay.flipper_angles(obs)) + RobotLayout.track_bottom(robot)
        obs_c = obs.at[..., :nd].add(off[..., None] * obs[..., nd:2 * nd])
        q = agent.choosable(q, obs_c).at[..., V_CONFIG].set(-jnp.inf)
        return agent.filtered(decide(q, g, qc, m, agent.eps), obs_c)
    for name, pol in (("V never chosen, drops from the lowest contact", no_v_contact),):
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
