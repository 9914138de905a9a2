"""Substep replay (native MuJoCo) of one decision of a val48-shifted episode."""
import sys
import jaxtrav
jaxtrav.configure_xla()
import jax, jax.numpy as jnp, numpy as np, mujoco
from jaxtrav.agents.trained import load_rl
from jaxtrav.baseline.closed_loop import closed_loop_sim
from jaxtrav.compare.report import episode_draws
from jaxtrav.eval.suite import suite_env
from jaxtrav.studies.gate_eps import with_val_families, val_families_arg
from jaxtrav.physics.backends import scaled_fields, ModelScale
from jaxtrav.sensing.dem import quat_to_rpy
import dataclasses
overrides = {}
for a in sys.argv[3:]:
    k, v = a.split("="); overrides[k] = float(v)
rl = load_rl("checkpoints/rl_quick_s5_mm")
sim = with_val_families(closed_loop_sim(rl.sim), val_families_arg("all"))
env = suite_env(sim, "val", 48, 12345, dynamics="shifted")
tids, drawn, k_run = episode_draws(env, 3, 12345)
k0, _ = jax.random.split(k_run)
keys = jax.random.split(k0, len(tids))
slot = int(sys.argv[1]); seq = ["IVLU".index(c) for c in sys.argv[2]]
step = jax.jit(env.step)
st = jax.jit(env.reset)(keys[slot], tids[slot], drawn[slot])
for a in seq[:-1]:
    st = step(st, jnp.int32(a))
ps = st.pipeline_state
a = seq[-1]
ctrl = np.asarray(env._controls(ps, env.config_angles[a], ps.speed), np.float64)
torque = np.asarray(env.config_torque[a] * ps.dyn.servo_torque, np.float64)
ph = env.physics
m = mujoco.MjModel.from_xml_string(ph.xml)
m.hfield_data[:] = ph.hfield_bank[tids[slot]]
sv = np.asarray(ps.dyn.model.vector(np), np.float64)
for i, nm in enumerate(["friction","body","flipper","comx","comy","gain","roller"]):
    if nm in overrides: sv[i] = overrides[nm]
f = scaled_fields(ph.base, ModelScale.from_vector(sv))
for name in ("geom_friction", "body_mass", "body_inertia", "body_ipos", "actuator_gainprm", "actuator_biasprm"):
    getattr(m, name)[:] = f[name]
m.actuator_forcerange[4:] = f["roller_forcerange"]
m.body_sameframe[ph.base["chassis"]] = 0
m.actuator_forcerange[:4, 0] = -torque; m.actuator_forcerange[:4, 1] = torque
for k, v in overrides.items():
    if k == "timestep": m.opt.timestep = v
    if k == "iterations": m.opt.iterations = int(v)
    if k == "noslip": m.opt.noslip_iterations = int(v)
    if k == "setconst": mujoco.mj_setConst(m, mujoco.MjData(m))
    if k == "elliptic": m.opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
sub = int(round(0.02 / m.opt.timestep))
print("scale", dict(zip(["friction","body","flipper","comx","comy","gain","roller"], np.round(sv,3))), "timestep", m.opt.timestep, "torque", torque)
d = mujoco.MjData(m)
d.qpos[:] = np.asarray(ps.qpos, np.float64); d.qvel[:] = np.asarray(ps.qvel, np.float64)
mujoco.mj_forward(m, d)
names = [m.geom(i).name for i in range(m.ngeom)]
for i in range(ctrl.shape[0]):
    d.ctrl[:] = ctrl[i]
    for _ in range(sub):
        mujoco.mj_step(m, d)
    q = d.qpos
    r, p, y = (float(x) for x in quat_to_rpy(jnp.asarray(q[3:7])))
    dists = [d.contact[j].dist for j in range(d.ncon)]
    worst = int(np.argmin(dists)) if d.ncon else -1
    wc = (names[d.contact[worst].geom1] + "/" + names[d.contact[worst].geom2]) if d.ncon else ""
    print(f"sub {i:2d} x={q[0]:.3f} z={q[2]:.3f} roll={r:+.3f} pitch={p:+.3f} |w|={np.linalg.norm(d.qvel[3:6]):.2f} vz={d.qvel[2]:+.2f} "
          f"ncon={d.ncon} mindist={min(dists) if dists else 0:+.4f} {wc} flip={np.round(q[list(ph.layout.flipper_qpos)],2)} ctrl_fl={np.round(ctrl[i,:4],2)} act_f={np.round(d.actuator_force[:4],1)}")
