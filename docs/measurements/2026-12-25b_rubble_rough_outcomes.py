"""Diagnosis on val (run from the repo root with PYTHONPATH=.): the default's greedy policy on val's rubble_rough
episodes (16 terrains a family, 3 episodes, gate_eps's episodes), nominal or shifted; for every seed and every
episode that fails, its outcome, its decisions by action, and always-U's outcome on the same episode.
Usage: [nominal|shifted]. "other" is an episode ended before the time limit without the goal or a crash (stuck)."""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax.numpy as jnp, numpy as np
from jaxtrav.agents.runner import seed_slice
from jaxtrav.agents.trained import load_rl, with_acting_flags, with_stall_flag
from jaxtrav.baseline.closed_loop import closed_loop_sim
from jaxtrav.compare.report import episode_draws
from jaxtrav.config import CONFIG_NAMES
from jaxtrav.env.traverse import FIRST_PROBE, STOP
from jaxtrav.eval.rollout import Rollouts
from jaxtrav.eval.suite import suite_env
from jaxtrav.studies.gate_eps import acting_shield, eps_policy, val_families_arg, with_val_families

dyn = sys.argv[1] if len(sys.argv) > 1 else "nominal"
rl = with_acting_flags(with_stall_flag(load_rl("checkpoints/rl_quick_s5_mm"), "on"), "I,L,U", "contact", "U",
                       "on", "run", "wide")
shield, shield_line, shield_probe, _ = acting_shield(rl.agent, None, None, None)
env = suite_env(with_val_families(closed_loop_sim(rl.sim), val_families_arg("all")), "val", 16, 12345, dynamics=dyn)
tids, drawn, k_run = episode_draws(env, 3, 12345)
fams = np.asarray(env.bank.families)[np.asarray(env.bank.family_id)[tids]]
sel = np.nonzero(fams == "rubble_rough")[0]
ro = Rollouts(env)
rec = lambda state, action, next_state: {"action": action}
outcome_keys = ("goal_reached", "stuck", "timeout", "flipped", "fell")

def outcome(m, alive, b):
    for k in outcome_keys:
        if k in m and (m[k][:, b] * alive[:, b]).sum() > 0:
            return k
    return "other"

mu, au = ro.run(lambda obs, state, key: jnp.full(obs.shape[:-1], 3, jnp.int32), k_run, tids, drawn, record=rec)
pol = eps_policy(rl.agent, float(rl.sim.terrain.hazard_drop), shield_line, shield_probe)
names = list(CONFIG_NAMES) + ["STOP"]
print(f"{dyn}: rubble_rough, {len(sel)} episodes a seed; always-U fails "
      f"{sum(outcome(mu, au, b) != 'goal_reached' for b in sel)}")
for i, s in enumerate(rl.seeds):
    params = {"net": seed_slice(rl.params, i), "eps": jnp.float32(rl.agent.eps),
              "veto": jnp.bool_(rl.agent.veto_drop is not None), "shield": jnp.bool_(shield)}
    m, alive = ro.run(pol, k_run, tids, drawn, params=params, record=rec)
    fails = [b for b in sel if outcome(m, alive, b) != "goal_reached"]
    print(f"seed {s}: {len(sel) - len(fails)} of {len(sel)} reach the goal")
    for b in fails:
        t_end = int(alive[:, b].sum())
        acts = m["action"][:t_end, b]
        hist = {n: int((acts == k).sum()) for k, n in enumerate(names) if (acts == k).sum()}
        hist["probe"] = int((acts >= FIRST_PROBE).sum())
        seq = "".join("IVLUS"[a] if a < 5 else "p" for a in acts)
        print(f"  slot {b} terrain {tids[b]} start {CONFIG_NAMES[drawn[b]]}: {outcome(m, alive, b)} after {t_end}; "
              f"always-U {outcome(mu, au, b)}; {hist}; {seq}")
