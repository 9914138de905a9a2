"""Trace one val48-shifted episode's physics per decision under a given action sequence."""
import sys, json
import jaxtrav
jaxtrav.configure_xla()
import jax, jax.numpy as jnp, numpy as np
from jaxtrav.agents.trained import load_rl
from jaxtrav.baseline.closed_loop import closed_loop_sim
from jaxtrav.compare.report import episode_draws
from jaxtrav.eval.suite import suite_env
from jaxtrav.studies.gate_eps import with_val_families, val_families_arg
from jaxtrav.env.dynamics import FIELDS
from jaxtrav.sensing.dem import quat_to_rpy
rl = load_rl("checkpoints/rl_quick_s5_mm")
env = suite_env(with_val_families(closed_loop_sim(rl.sim), val_families_arg("all")), "val", 48, 12345, dynamics="shifted")
tids, drawn, k_run = episode_draws(env, 3, 12345)
k0, _ = jax.random.split(k_run)
keys = jax.random.split(k0, len(tids))
step = jax.jit(env.step)
reset = jax.jit(env.reset)
def trace(slot, seq, hold=None, n=30):
    st = reset(keys[slot], tids[slot], drawn[slot])
    ps = st.pipeline_state
    print(f"slot {slot} terrain {tids[slot]} start config {drawn[slot]} speed {float(ps.dyn.speed):.3f} delay {int(ps.dyn.delay_steps)}")
    for t in range(n):
        a = seq[t] if t < len(seq) else (hold if hold is not None else seq[-1])
        st = step(st, jnp.int32(a))
        ps = st.pipeline_state
        r, p, y = quat_to_rpy(ps.qpos[3:7])
        fl = np.asarray(env.flipper_angles(ps))
        print(f"t={t:2d} a={a} x={float(ps.qpos[0]):.3f} z={float(ps.qpos[2]):.3f} pitch={float(p):+.3f} roll={float(r):+.3f} "
              f"flip={np.round(fl,2)} v={float(ps.v_real):.3f} done={float(st.done)}")
        if float(st.done): break
I, V, L, U = 0, 1, 2, 3
for arg in sys.argv[1:]:
    slot, seq = arg.split(":")
    seq = [ "IVLU".index(c) for c in seq]
    trace(int(slot), seq)
