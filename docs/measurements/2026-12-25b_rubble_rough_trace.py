"""Trace one val16 episode of the default's greedy policy (its acting flags) per decision: whether the stall rule's
test held before it, the action, the body's x (m), pitch (rad) and speed after it, and the observation's last speed,
commanded speed, main-track currents (observation units) and unknown arm cells before it.
Usage (from the repo root, PYTHONPATH=.): SEED_INDEX SLOT nominal|shifted."""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax, jax.numpy as jnp, numpy as np
from jaxtrav.agents import trained
from jaxtrav.agents.trained import load_rl
from jaxtrav.baseline.closed_loop import closed_loop_sim
from jaxtrav.compare.report import episode_draws, rl_policy, seed_slice
from jaxtrav.eval.suite import suite_env
from jaxtrav.studies.gate_eps import with_val_families, val_families_arg
from jaxtrav.sensing.dem import quat_to_rpy
seed_i, slot, dyn = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
rl = load_rl("checkpoints/rl_quick_s5_mm")
rl = trained.with_acting_flags(trained.with_stall_flag(rl, "on"), "I,L,U", "contact", "U", "on", "run", "wide")
env = suite_env(with_val_families(closed_loop_sim(rl.sim), val_families_arg("all")), "val", 16, 12345, dynamics=dyn)
tids, drawn, k_run = episode_draws(env, 3, 12345)
k0, key = jax.random.split(k_run)
keys = jax.random.split(k0, len(tids))
pol = rl_policy(rl.agent)
params = {"net": seed_slice(rl.params, seed_i), "mode": jnp.int32(0)}
st = jax.vmap(env.reset)(keys[slot][None], jnp.asarray(tids[slot:slot+1]), jnp.asarray(drawn[slot:slot+1]))
step = jax.jit(jax.vmap(env.step))
act = jax.jit(pol)
ag = rl.agent
qf = jax.jit(lambda p, o: ag.q_values(p, o) if hasattr(ag, "q_values") else None)
names = ["I", "V", "L", "U", "STOP"]
for t in range(60):
    key, ka = jax.random.split(key)
    a = act(params, st.obs, st, ka)
    stalled = bool(ag.stalled(st.obs)[0])
    spec = ag.layout
    from jaxtrav.sensing import observation as ob
    p_ = np.asarray(spec.proprio(st.obs))[0]
    kn = np.asarray(spec.known_arm(st.obs))[0]
    extra = f"vr={p_[ob._V_REAL]:.3f} vc={p_[ob._V_CMD]:.3f} cur={np.round(p_[ob._MAIN],2)} unknown_arm={int((~kn).sum())}"
    st = step(st, a)
    ps = st.pipeline_state
    r, p, y = quat_to_rpy(ps.qpos[0, 3:7])
    ai = int(a[0]); an = names[ai] if ai < 5 else f"probe{ai-5}"
    print(f"t={t:2d} stalled_before={int(stalled)} {an:6s} x={float(ps.qpos[0,0]):.3f} pitch={float(p):+.3f} v={float(ps.v_real[0]):+.3f} done={float(st.done[0])} | {extra}")
    if float(st.done[0]): break
