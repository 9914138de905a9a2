"""Trace one val48-shifted episode of a run's greedy policy (acting flags of the default), per decision.
Usage: RUN SEED_INDEX SLOT [dem] [fast [wide]]; with ``dem``, also the observed DEM lines 20..10 (height, or ? where unknown)
before each decision (the 2026-12-24h traces); with ``fast``, acting with --shield-fast on (the 2026-12-24i traces);
with ``wide`` as well, its window on every column but the centre line's, --shield-fast-columns wide (the default since
(xx); the 2026-12-25 traces). With ``val16`` the episode is val16's (16 terrains a family) instead of val48's, with
``nominal`` under nominal dynamics, and with ``stall`` each line says whether the stall rule's test held before the
decision and what it read (the last speed, the commanded one, the main tracks' currents in observation units, the
unknown arm cells) in place of height, roll and flippers (the 2026-12-25b rubble_rough traces). With ``five``, val has
the five val-only families it had before 2026-12-25b (every episode's draw then), which the earlier traces need."""
FIVE = "foil_notch,foil_shelf,foil_long_flat,foil_long_step_down,foil_long_pit"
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
from jaxtrav.sensing import observation
from jaxtrav.sensing.dem import quat_to_rpy
ckpt, seed_i, slot = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
extra = sys.argv[4:]
if not set(extra) <= {"dem", "fast", "wide", "val16", "nominal", "stall", "five"} or ("wide" in extra and "fast" not in extra):
    raise SystemExit(f"unknown arguments {extra}: expected dem, fast, fast wide, val16, nominal, stall and five")
show_dem = "dem" in extra
rl = load_rl(ckpt)
rl = trained.with_acting_flags(trained.with_stall_flag(rl, "on"), "I,L,U", "contact", "U",
                               "on" if "fast" in extra else "run", "run",
                               "wide" if "wide" in extra else "run")
env = suite_env(with_val_families(closed_loop_sim(rl.sim), val_families_arg(FIVE if "five" in extra else "all")), "val",
                16 if "val16" in extra else 48, 12345, dynamics="nominal" if "nominal" in extra else "shifted")
tids, drawn, k_run = episode_draws(env, 3, 12345)
k0, key = jax.random.split(k_run)
keys = jax.random.split(k0, len(tids))
pol = rl_policy(rl.agent)
params = {"net": seed_slice(rl.params, seed_i), "mode": jnp.int32(0)}
st = jax.vmap(env.reset)(keys[slot][None], jnp.asarray(tids[slot:slot+1]), jnp.asarray(drawn[slot:slot+1]))
step = jax.jit(jax.vmap(env.step))
act = jax.jit(pol)
names = ["I", "V", "L", "U", "STOP"]
L = rl.agent.layout; nd = L.n_dem; C = L.cols
for t in range(60):
    key, ka = jax.random.split(key)
    a = act(params, st.obs, st, ka)
    if show_dem:
        o = np.asarray(st.obs[0]); h = o[:nd].reshape(-1, C); kn = o[nd:2*nd].reshape(-1, C) > 0.5
        for li in range(19, 8, -1): print(f"   l{li+1:02d} " + " ".join(f"{h[li,c]:+.2f}" if kn[li,c] else "  ?  " for c in range(C)))
    if "stall" in extra:   # what the stall rule read before the decision
        stalled = int(bool(rl.agent.stalled(st.obs)[0]))
        pr = np.asarray(L.proprio(st.obs))[0]
        read = (f"vr={pr[observation._V_REAL]:.3f} vc={pr[observation._V_CMD]:.3f} cur={np.round(pr[observation._MAIN],2)} "
                f"unknown_arm={int((~np.asarray(L.known_arm(st.obs))[0]).sum())}")
    st = step(st, a)
    ps = st.pipeline_state
    r, p, y = quat_to_rpy(ps.qpos[0, 3:7])
    ai = int(a[0]); an = names[ai] if ai < 5 else f"probe{ai-5}"
    if "stall" in extra:
        print(f"t={t:2d} stalled_before={stalled} {an:6s} x={float(ps.qpos[0,0]):.3f} pitch={float(p):+.3f} v={float(ps.v_real[0]):+.3f} done={float(st.done[0])} | {read}")
    else:
        fl = np.asarray(jax.vmap(env.flipper_angles)(ps))[0]
        print(f"t={t:2d} {an:8s} x={float(ps.qpos[0,0]):.3f} z={float(ps.qpos[0,2]):.3f} pitch={float(p):+.3f} roll={float(r):+.3f} v={float(ps.v_real[0]):+.3f} flip={np.round(fl,2)} done={float(st.done[0])}")
    if float(st.done[0]): break
