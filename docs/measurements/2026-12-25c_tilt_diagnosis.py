"""Diagnosis on val (run from the repo root with PYTHONPATH=.): how tilted the default's greedy policy drives. For
every seed and episode of val (every val family, 16 or 48 terrains a family, 3 episodes, gate_eps's episodes and
the default's acting flags), the largest |roll| and |pitch| (rad, the body's, before the decision) at which it
decided to drive, and the episode's outcome; then, for thresholds on |roll|, how many successful episodes drove
at or above it (what a rule that stops there could cost) and how many crashes did so before their last decision
(what it could save).
Usage: nominal|shifted [16|48]."""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax
import jax.numpy as jnp, numpy as np
from jaxtrav.agents.runner import seed_slice
from jaxtrav.agents.trained import load_rl, with_acting_flags, with_stall_flag
from jaxtrav.baseline.closed_loop import closed_loop_sim
from jaxtrav.compare.report import episode_draws
from jaxtrav.env.traverse import N_CONFIGS
from jaxtrav.eval.rollout import Rollouts
from jaxtrav.eval.suite import suite_env
from jaxtrav.sensing.dem import quat_to_rpy
from jaxtrav.studies.gate_eps import acting_shield, eps_policy, val_families_arg, with_val_families

dyn = sys.argv[1]
per_family = int(sys.argv[2]) if len(sys.argv) > 2 else 16
rl = with_acting_flags(with_stall_flag(load_rl("checkpoints/rl_quick_s5_mm"), "on"), "I,L,U", "contact", "U",
                       "on", "run", "wide", "0.5")
shield, shield_line, shield_probe, _ = acting_shield(rl.agent, None, None, None)
env = suite_env(with_val_families(closed_loop_sim(rl.sim), val_families_arg("all")), "val", per_family, 12345,
                dynamics=dyn)
tids, drawn, k_run = episode_draws(env, 3, 12345)
fams = np.asarray(env.bank.families)[np.asarray(env.bank.family_id)[tids]]


def rec(state, action, next_state):
    r, p, _ = jax.vmap(quat_to_rpy)(state.pipeline_state.qpos[:, 3:7])
    return {"action": action, "roll": jnp.abs(r), "pitch": jnp.abs(p)}


ro = Rollouts(env)
pol = eps_policy(rl.agent, float(rl.sim.terrain.hazard_drop), shield_line, shield_probe)
THETAS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
print(f"{dyn}, val {per_family} a family, {len(tids)} episodes a seed; |roll| at a drive decision")
totals = {t: [0, 0] for t in THETAS}
for i, s in enumerate(rl.seeds):
    params = {"net": seed_slice(rl.params, i), "eps": jnp.float32(rl.agent.eps),
              "veto": jnp.bool_(rl.agent.veto_drop is not None), "shield": jnp.bool_(shield)}
    m, alive = ro.run(pol, k_run, tids, drawn, params=params, record=rec)
    drive = (m["action"] < N_CONFIGS) & alive
    last = alive & ~np.vstack([alive[1:], np.zeros_like(alive[:1])])     # each slot's terminal decision
    crash = ((m["flipped"] + m["fell"]) * alive).sum(0) > 0
    success = (m["success"] * alive).sum(0) > 0
    roll_all = np.where(drive, m["roll"], 0).max(0)
    roll_before = np.where(drive & ~last, m["roll"], 0).max(0)        # drives before the last decision
    pitch_all = np.where(drive, m["pitch"], 0).max(0)                 # every drive, the last one too
    row = []
    for t in THETAS:
        cost, save = int((success & (roll_all >= t)).sum()), int((crash & (roll_before >= t)).sum())
        totals[t][0] += cost
        totals[t][1] += save
        row.append(f"{t}: {cost} successes, {save}/{int(crash.sum())} crashes")
    print(f"seed {s}: " + "; ".join(row))
    for b in np.nonzero(crash)[0]:
        t_end = int(alive[:, b].sum())
        seq = " ".join(f"{'IVLUS'[a] if a < 5 else 'p'}{m['roll'][t, b]:.2f}" for t, a in
                       enumerate(m["action"][:t_end, b]))
        print(f"  crash slot {b} {fams[b]}: max drive |roll| before the last {roll_before[b]:.2f}, |pitch| "
              f"{pitch_all[b]:.2f}; {seq}")
    for b in np.nonzero(success & (roll_all >= 0.5))[0]:
        print(f"  success slot {b} {fams[b]}: max drive |roll| {roll_all[b]:.2f}")
print("all seeds: " + "; ".join(f"{t}: {c} successes, {s} crashes" for t, (c, s) in totals.items()))
