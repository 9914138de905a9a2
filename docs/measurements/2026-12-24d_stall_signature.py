"""Diagnostic, kept with its log (not part of the package): on val (shifted or nominal), per episode: RL seed outcome, fixed configs'
outcomes, and for drives the v_real / currents seen before a stall vs after STOP/probe.

    python docs/measurements/2026-12-24d_stall_signature.py shifted val   (from the repo root)
"""
import sys, json
import jaxtrav
jaxtrav.configure_xla()
import jax, jax.numpy as jnp, numpy as np
from jaxtrav.agents.trained import load_rl
from jaxtrav.eval.suite import suite_env, terrain_layout, evaluate_policy
from jaxtrav.eval.rollout import Rollouts, drive_policy
from jaxtrav.sensing.observation import ObsSpec
dyn = sys.argv[1]; suite = sys.argv[2] if len(sys.argv) > 2 else "val"
rl = load_rl("checkpoints/rl_quick_s5_mm")
env = suite_env(rl.sim, suite, 16 if suite == "val" else 8, 12345, dynamics=dyn)
print(env.bank.families, len(env.bank))
spec = ObsSpec.of(rl.sim.sensing); P = 2 * spec.n_dem + spec.n_arm
key = jax.random.PRNGKey(12345)
tids = terrain_layout(env, 3); b = len(tids)
k_conf, k_run = jax.random.split(key)
configs = np.asarray(jax.random.randint(k_conf, (b,), 0, 4), np.int32)
ro = Rollouts(env)
def record(s, a, n):
    o = s.obs
    return {"act": a, "vreal": o[:, P + 2], "vcmd": o[:, P + 3], "cml": o[:, P + 4], "cmr": o[:, P + 5],
            "dx": n.pipeline_state.qpos[:, 0] - s.pipeline_state.qpos[:, 0], "cfg": s.pipeline_state.config}
pol = rl.agent.policy()
out = {}
for si in range(len(rl.seeds)):
    m, alive = ro.run(pol, k_run, tids, configs, params=rl.seed_params(si), record=record)
    out[f"rl{si}"] = (m, alive)
for c in range(4):
    m, alive = ro.run(drive_policy, k_run, tids, np.full(b, c, np.int32), params=jnp.full(b, c, jnp.int32), record=record)
    out["IVLU"[c]] = (m, alive)
def ends(m, alive):
    last = alive.sum(0) - 1
    idx = np.arange(alive.shape[1])
    res = []
    for name in ("success", "flipped", "fell", "stuck_out", "timeout", "goal_reached"):
        res.append(m[name][last, idx] > 0)
    return dict(zip(("success", "flipped", "fell", "stuck", "timeout", "goal"), res))
E = {k: ends(*v) for k, v in out.items()}
fam = np.array([env.bank.families[env.bank.family_id[t]] for t in tids])
fixed_any = np.any([E[c]["success"] for c in "IVLU"], 0)
print("fixed any", fixed_any.mean())
for si in range(len(rl.seeds)):
    e = E[f"rl{si}"]
    lost = fixed_any & ~e["success"]
    print(f"seed {si}: success {e['success'].mean():.3f} stuck {e['stuck'].sum()} flips {e['flipped'].sum()} lost-where-fixed-passes {lost.sum()}",
          {f: int((lost & (fam == f)).sum()) for f in np.unique(fam[lost])})
    for i in np.where(lost)[0][:40]:
        print("   ", i, fam[i], "stuck" if e["stuck"][i] else ("flip" if e["flipped"][i] else ("timeout" if e["timeout"][i] else "?")),
              "fixed ok:", "".join(c for c in "IVLU" if E[c]["success"][i]))
# stall signature: drives whose dx < 0.01 (stalled) vs previous action STOP/probe
rows = []
for si in range(len(rl.seeds)):
    m, alive = out[f"rl{si}"]
    act = m["act"]; prev = np.vstack([np.full((1, b), -1), act[:-1]])
    for t in range(1, act.shape[0]):
        for i in range(b):
            if not alive[t, i]: continue
            rows.append((int(prev[t, i]), int(act[t, i]), float(m["vreal"][t, i]), float(m["vcmd"][t, i]),
                         float(m["cml"][t, i]), float(m["cmr"][t, i]), float(m["dx"][t - 1, i]), int(m["cfg"][t, i])))
R = np.array(rows)
prev_drive = R[:, 0] <= 3; prev_halt = R[:, 0] >= 4
stalled = prev_drive & (R[:, 6] < 0.01)
moving = prev_drive & (R[:, 6] >= 0.01)
cur = np.maximum(R[:, 4], R[:, 5])
for name, msk in (("after stalled drive", stalled), ("after moving drive", moving), ("after STOP/probe", prev_halt)):
    print(name, msk.sum(), "vreal q", np.percentile(R[msk, 2], [5, 50, 95]).round(3) if msk.sum() else None,
          "cur max q", np.percentile(cur[msk], [5, 25, 50, 75, 95]).round(3) if msk.sum() else None,
          "vreal/vcmd", np.percentile(R[msk, 2] / np.maximum(R[msk, 3], 1e-3), [5, 50, 95]).round(3) if msk.sum() else None)
