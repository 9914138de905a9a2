"""Prototype, kept with its log (not part of the package): the default's acting rule with the hazard veto's and the V veto's
heights measured from the robot's lowest contact (flipper geometry, RobotLayout.clearance) instead of the tracks'
plane. The networks read the observation as it is. Reads val only (16 terrains a family, 3 episodes, every
val-only family), nominal and shifted, the default's stall rule on.

    python docs/measurements/2026-12-24d_contact_prototype.py nominal,shifted
"""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax, jax.numpy as jnp, numpy as np
from jaxtrav.agents.trained import load_rl, with_stall_flag
from jaxtrav.agents.qat import decide
from jaxtrav.eval.suite import suite_env, terrain_layout
from jaxtrav.eval.rollout import Rollouts
from jaxtrav.robot.mjcf import RobotLayout
from jaxtrav.studies.gate_eps import with_val_families, val_families_arg
from jaxtrav.baseline.closed_loop import closed_loop_sim
rl = with_stall_flag(load_rl("checkpoints/rl_quick_s5_mm"), "on"); agent = rl.agent
lay = agent.layout; nd = lay.n_dem
sim = with_val_families(closed_loop_sim(rl.sim), val_families_arg("all"))

def contact_policy(env):
    robot = rl.sim.robot
    def pol(params, obs, state, key):
        q, g, qc, m = agent.heads(params, obs)
        off = env.layout.clearance(robot, lay.flipper_angles(obs)) + RobotLayout.track_bottom(robot)  # m >= 0
        obs_c = obs.at[..., :nd].add(off[..., None] * obs[..., nd:2 * nd])   # known heights from the lowest contact
        return agent.filtered(decide(agent.choosable(q, obs_c), g, qc, m, agent.eps), obs_c)
    return pol

for dyn in sys.argv[1].split(","):
    env = suite_env(sim, "val", 16, 12345, dynamics=dyn)
    fams = env.bank.families
    key = jax.random.PRNGKey(12345); tids = terrain_layout(env, 3); b = len(tids)
    k_conf, k_run = jax.random.split(key)
    configs = np.asarray(jax.random.randint(k_conf, (b,), 0, 4), np.int32)
    fam = np.array([fams[env.bank.family_id[t]] for t in tids])
    passable = np.asarray(env.bank.passable)[tids]
    ro = Rollouts(env)
    for name, pol in (("tracks' plane (the default)", agent.policy()), ("lowest contact", contact_policy(env))):
        S = []; line = []; tot = {"crash": 0, "timeout": 0}
        for si in range(len(rl.seeds)):
            mt, alive = ro.run(pol, k_run, tids, configs, params=rl.seed_params(si))
            last = alive.sum(0) - 1; idx = np.arange(b)
            end = {k: mt[k][last, idx] > 0 for k in ("success", "flipped", "fell", "stuck_out", "timeout")}
            S.append(end["success"])
            cr = (end["flipped"] | end["fell"]).sum(); to = (end["timeout"] & passable).sum()
            tot["crash"] += cr; tot["timeout"] += to
            line.append(f"s{si} {end['success'].mean()*100:.1f} crashes {cr} waits {to}")
        S = np.array(S)
        pf = {f: round(S[:, fam == f].mean() * 100) for f in fams}
        print(f"{dyn} | {name} | mean {S.mean()*100:.2f} | worst {S.mean(1).min()*100:.1f} | crashes {tot['crash']/5:.1f} a seed | "
              f"waits on passable ground {tot['timeout']/5:.1f} a seed | " + "; ".join(line), flush=True)
        print("    below 100:", {k: x for k, x in pf.items() if x < 100}, flush=True)
