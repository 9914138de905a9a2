"""One physics interface, two backends: MJX (MuJoCo XLA) and native MuJoCo (C engine via a callback).

Both step the same MJCF (:func:`jaxtrav.robot.mjcf.build_mjcf`) from the same state with the same controls.
The env above never knows which one runs. The unit of work is one *decision*: ``substeps`` physics steps
with a per-substep control sequence (flipper targets are rate-limited inside a decision).

Per environment the backends take a terrain id (into a :class:`TerrainBank`), the flipper torque limits
of the current configuration (the servos' compliance) and, under domain randomisation, the episode's
:class:`ModelScale` (friction, masses, centre of mass, servo gains, track strength; :func:`scaled_fields` is
the one place that turns it into model fields, for both backends). Each decision starts with a zero solver
warm start in both backends, so that a decision's result depends only on (qpos, qvel, controls, terrain,
model).

Native backend: ``jax.pure_callback`` with ``vmap_method="broadcast_all"`` hands the whole batch to
``mujoco.rollout`` on a persistent thread pool, one ``MjModel`` per batch slot whose height field and
torque limits are set from the inputs. Results depend only on the inputs (each trajectory runs on one
thread, from a fully specified state), so training stays one compiled, reproducible program.
"""
from __future__ import annotations

import dataclasses
import os
import threading

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxtrav.config import SimConfig
from jaxtrav.robot.mjcf import FLIPPERS, RobotLayout, build_mjcf, heights_to_hfield
from jaxtrav.terrain import TerrainBank


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AdvanceResult:
    """What one decision of physics returns, for one env (leading batch dims when vmapped)."""
    qpos: jax.Array            # [nq]
    qvel: jax.Array            # [nv]
    actuator_force: jax.Array  # [nu] mean over the decision's substeps (N m)
    max_ang_speed: jax.Array   # [] peak body angular speed over the substeps (rad/s)
    diverged: jax.Array        # [] bool: NaN, huge velocity, or MuJoCo's own reset on a bad acceleration


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ModelScale:
    """One episode's model parameters, relative to the MJCF's (leading batch dims when vmapped)."""
    friction: jax.Array      # [] scale of every geom's sliding friction
    body_mass: jax.Array     # [] scale of the chassis's mass and inertia
    flipper_mass: jax.Array  # [] scale of each flipper arm body's mass and inertia
    com: jax.Array           # [2] m: the chassis's centre of mass moved along the body's x and y
    servo_gain: jax.Array    # [] scale of the flipper servos' kp and kv
    roller: jax.Array        # [] scale of the roller servos' kv and torque limit

    @staticmethod
    def nominal(xp=jnp) -> "ModelScale":
        one = xp.ones((), xp.float32)
        return ModelScale(friction=one, body_mass=one, flipper_mass=one, com=xp.zeros(2, xp.float32),
                          servo_gain=one, roller=one)

    def vector(self, xp=jnp):
        """[..., 7]: the fields in one array, in field order (what crosses into the native backend)."""
        f = lambda v: xp.asarray(v)[..., None]
        return xp.concatenate([f(self.friction), f(self.body_mass), f(self.flipper_mass), xp.asarray(self.com),
                               f(self.servo_gain), f(self.roller)], axis=-1)

    @staticmethod
    def from_vector(v) -> "ModelScale":
        """The inverse of :meth:`vector`, for one vector [7]."""
        return ModelScale(friction=v[0], body_mass=v[1], flipper_mass=v[2], com=v[3:5], servo_gain=v[5], roller=v[6])


def base_fields(m: mujoco.MjModel) -> dict:
    """The nominal values of the fields :func:`scaled_fields` sets, and which bodies are scaled."""
    flippers = [m.body(f"flipper_{fl}").id for fl in FLIPPERS]
    return {"geom_friction": m.geom_friction.copy(), "body_mass": m.body_mass.copy(),
            "body_inertia": m.body_inertia.copy(), "body_ipos": m.body_ipos.copy(),
            "actuator_gainprm": m.actuator_gainprm.copy(), "actuator_biasprm": m.actuator_biasprm.copy(),
            "roller_forcerange": m.actuator_forcerange[4:].copy(),
            "chassis": m.body("chassis").id, "flippers": np.asarray(flippers)}


def _set(xp, a, index, value):
    """``a`` with ``a[index] = value``, for numpy (a copy) and jax alike."""
    if xp is np:
        a = np.array(a)
        a[index] = value
        return a
    return a.at[index].set(value)


def scaled_fields(base: dict, scale: ModelScale, xp=np) -> dict:
    """Model fields for one episode's ``scale`` (numpy arrays for the native backend, jax for MJX).

    Masses and inertias scale together (a denser body of the same shape); the flipper servos' forcerange
    is not here (the env sets it per configuration). The compiled constants
    derived from masses (``body_invweight0``, ``dof_invweight0``: the constraint solver's regularisation)
    stay the nominal model's in both backends, as MuJoCo Playground leaves them."""
    c, fl = base["chassis"], base["flippers"]
    fric = xp.asarray(base["geom_friction"])
    fric = _set(xp, fric, (slice(None), 0), fric[:, 0] * scale.friction)
    body = xp.ones(base["body_mass"].shape[0], fric.dtype)
    body = _set(xp, _set(xp, body, c, scale.body_mass), fl, scale.flipper_mass)
    ipos = xp.asarray(base["body_ipos"])
    ipos = _set(xp, ipos, (c, slice(0, 2)), ipos[c, :2] + scale.com)
    n_act = base["actuator_gainprm"].shape[0]
    g = xp.concatenate([xp.full(4, scale.servo_gain), xp.full(n_act - 4, scale.roller)])  # flipper servos, rollers
    gain = xp.asarray(base["actuator_gainprm"])
    bias = xp.asarray(base["actuator_biasprm"])
    return {"geom_friction": fric,
            "body_mass": xp.asarray(base["body_mass"]) * body,
            "body_inertia": xp.asarray(base["body_inertia"]) * body[:, None],
            "body_ipos": ipos,
            "actuator_gainprm": _set(xp, gain, (slice(None), 0), gain[:, 0] * g),
            "actuator_biasprm": _set(xp, bias, (slice(None), slice(1, 3)), bias[:, 1:3] * g[:, None]),
            "roller_forcerange": xp.asarray(base["roller_forcerange"]) * scale.roller}


class Physics:
    """Base: builds the model once; subclasses implement :meth:`advance` (one 2 Hz decision interval of physics)."""

    name = "base"

    def __init__(self, cfg: SimConfig, bank: TerrainBank):
        self.cfg = cfg
        self.substeps = cfg.substeps
        xml, layout = build_mjcf(cfg.robot, cfg.physics, cfg.terrain)
        self.xml: str = xml
        self.layout: RobotLayout = layout
        self.mj_model = mujoco.MjModel.from_xml_string(xml)
        self.bank = bank
        self.hfield_bank = np.stack([heights_to_hfield(h) for h in bank.heights])  # [N, ny * nx]
        self.div_speed = float(cfg.env.divergence_speed)
        self.base = base_fields(self.mj_model)

    def advance(self, terrain_id, qpos, qvel, ctrl, torque_limit, scale: ModelScale | None = None,
                active: jax.Array | None = None) -> AdvanceResult:
        """Step one env through one decision.

        terrain_id: [] int32; qpos: [nq]; qvel: [nv]; ctrl: [substeps, nu]; torque_limit: [4] (N m);
        scale: the episode's model parameters, or None for the MJCF's own; active: [] bool, or None (True):
        where False the env is not stepped and comes back as it went in (zero force and angular speed, not
        diverged), so that a batch whose finished slots are discarded pays no physics for them (the native
        backend skips them; MJX computes them and discards). Vmappable over any leading batch dims.
        """
        raise NotImplementedError


def _frozen_where_inactive(res: AdvanceResult, qpos, qvel, active) -> AdvanceResult:
    """``res`` with the inactive env (``active`` False) as it went in: same state, no force, not diverged."""
    if active is None:
        return res
    a = jnp.asarray(active, bool)
    return AdvanceResult(qpos=jnp.where(a, res.qpos, qpos), qvel=jnp.where(a, res.qvel, qvel),
                         actuator_force=jnp.where(a, res.actuator_force, 0.0),
                         max_ang_speed=jnp.where(a, res.max_ang_speed, 0.0), diverged=res.diverged & a)


def _diverged(qpos, qvel, limit):
    bad = ~(jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel)))
    return bad | (jnp.max(jnp.abs(qvel[:6])) > limit) | (jnp.max(jnp.abs(qpos[:3])) > 100.0)


class MJXPhysics(Physics):
    """MuJoCo XLA: pure JAX, differentiable, the reference model and the path to accelerators."""

    name = "mjx"

    def __init__(self, cfg: SimConfig, bank: TerrainBank):
        super().__init__(cfg, bank)
        from mujoco import mjx
        self._mjx = mjx
        self.model = mjx.put_model(self.mj_model)
        self.data0 = mjx.make_data(self.model)
        self.hfield_bank_j = jnp.asarray(self.hfield_bank)

    def advance(self, terrain_id, qpos, qvel, ctrl, torque_limit, scale: ModelScale | None = None,
                active: jax.Array | None = None):
        mjx = self._mjx
        fr = self.model.actuator_forcerange.at[:4].set(
            jnp.stack([-torque_limit, torque_limit], axis=-1).astype(self.model.actuator_forcerange.dtype))
        fields = {}
        if scale is not None:
            dt = self.model.body_mass.dtype
            fields = scaled_fields(self.base, jax.tree.map(lambda x: jnp.asarray(x, dt), scale), xp=jnp)
            rf = fields.pop("roller_forcerange")
            fr = fr.at[4:].set(rf.astype(fr.dtype))
            fields = {k: v.astype(getattr(self.model, k).dtype) for k, v in fields.items()}
        model = self.model.replace(hfield_data=self.hfield_bank_j[terrain_id], actuator_forcerange=fr, **fields)
        # MJX computes in its model's precision (float64 under jax_enable_x64); results keep the env's dtype.
        out_dtype = qpos.dtype
        data = self.data0.replace(qpos=qpos.astype(self.data0.qpos.dtype), qvel=qvel.astype(self.data0.qvel.dtype))

        def substep(carry, u):
            d, fsum, wmax = carry
            d = mjx.step(model, d.replace(ctrl=u))
            return (d, fsum + d.actuator_force, jnp.maximum(wmax, jnp.linalg.norm(d.qvel[3:6]))), None

        zero = jnp.zeros((), data.qvel.dtype)
        (data, fsum, wmax), _ = jax.lax.scan(substep, (data, jnp.zeros(self.mj_model.nu, zero.dtype), zero),
                                             ctrl.astype(zero.dtype))
        res = AdvanceResult(qpos=data.qpos.astype(out_dtype), qvel=data.qvel.astype(out_dtype),
                            actuator_force=(fsum / self.substeps).astype(out_dtype),
                            max_ang_speed=wmax.astype(out_dtype),
                            diverged=_diverged(data.qpos, data.qvel, self.div_speed))
        return _frozen_where_inactive(res, qpos, qvel, active)


class NativePhysics(Physics):
    """MuJoCo's C engine on all cores, called from jitted code through ``jax.pure_callback``."""

    name = "native"

    def __init__(self, cfg: SimConfig, bank: TerrainBank):
        super().__init__(cfg, bank)
        from mujoco import rollout
        m = self.mj_model
        self._jacobian = {"dense": mujoco.mjtJacobian.mjJAC_DENSE, "sparse": mujoco.mjtJacobian.mjJAC_SPARSE,
                          "auto": mujoco.mjtJacobian.mjJAC_AUTO}[cfg.physics.native_jacobian]
        self.nthread = cfg.physics.native_threads or os.cpu_count() or 1
        self._rollout = rollout.Rollout(nthread=self.nthread)
        self._datas = [mujoco.MjData(m) for _ in range(self.nthread)]
        self._models: list[mujoco.MjModel] = []
        self._model_terrain: list[int] = []
        self._model_scale: list[np.ndarray | None] = []
        self._nominal_vector = np.asarray(ModelScale.nominal(np).vector(np), np.float64)
        self._lock = threading.Lock()
        self.spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.nstate = mujoco.mj_stateSize(m, self.spec)
        # Locate time, qpos and qvel in the state vector once, by writing known values.
        d = mujoco.MjData(m)
        d.time = -7.0
        d.qpos[:] = np.arange(m.nq) + 1000.0
        d.qvel[:] = np.arange(m.nv) + 5000.0
        s = np.zeros(self.nstate)
        mujoco.mj_getState(m, d, s, self.spec)
        self._i_time = int(np.flatnonzero(s == -7.0)[0])
        self._i_qpos = int(np.flatnonzero(s == 1000.0)[0])
        self._i_qvel = int(np.flatnonzero(s == 5000.0)[0])
        self._t_end = self.substeps * m.opt.timestep
        self.nu = m.nu

    def _slot_models(self, n: int) -> list[mujoco.MjModel]:
        while len(self._models) < n:
            model = mujoco.MjModel.from_xml_string(self.xml)
            model.opt.jacobian = self._jacobian
            self._models.append(model)
            self._model_terrain.append(-1)
            self._model_scale.append(None)
        return self._models[:n]

    def _set_scale(self, k: int, model: mujoco.MjModel, v: np.ndarray) -> None:
        """Slot k's model to scale vector v [7], if it is not there already (a new episode's)."""
        if self._model_scale[k] is not None and np.array_equal(self._model_scale[k], v):
            return
        f = scaled_fields(self.base, ModelScale.from_vector(v))
        for name in ("geom_friction", "body_mass", "body_inertia", "body_ipos", "actuator_gainprm",
                     "actuator_biasprm"):
            getattr(model, name)[:] = f[name]
        model.actuator_forcerange[4:] = f["roller_forcerange"]
        # MuJoCo skips body_ipos for a body compiled with its inertia in its own frame; MJX never does.
        model.body_sameframe[self.base["chassis"]] = 0
        self._model_scale[k] = v.copy()

    def _host_advance(self, terrain_id, qpos, qvel, ctrl, torque_limit, active, scale=None):
        lead = qpos.shape[:-1]
        b = int(np.prod(lead)) if lead else 1
        tid = np.asarray(terrain_id).reshape(b)
        qpos = np.asarray(qpos, np.float64).reshape(b, -1)
        qvel = np.asarray(qvel, np.float64).reshape(b, -1)
        ctrl = np.asarray(ctrl, np.float64).reshape(b, self.substeps, -1)
        lim = np.asarray(torque_limit, np.float64).reshape(b, 4)
        sv = None if scale is None else np.asarray(scale, np.float64).reshape(b, -1)
        run = np.flatnonzero(np.broadcast_to(np.asarray(active, bool), lead).reshape(b))   # slots to step
        # Inactive slots come back as they went in (Physics.advance; float32 -> float64 -> float32 is exact).
        qp = qpos.copy()
        qv = qvel.copy()
        force = np.zeros((b, self.nu))
        wmax = np.zeros(b)
        reset = np.zeros(b, bool)
        with self._lock:
            models = self._slot_models(b)
            for k in run:
                if self._model_terrain[k] != tid[k]:
                    models[k].hfield_data[:] = self.hfield_bank[tid[k]]
                    self._model_terrain[k] = int(tid[k])
                if sv is not None:
                    self._set_scale(k, models[k], sv[k])
                elif self._model_scale[k] is not None:
                    self._set_scale(k, models[k], self._nominal_vector)
                models[k].actuator_forcerange[:4, 0] = -lim[k]
                models[k].actuator_forcerange[:4, 1] = lim[k]
            n = len(run)
            if n:
                state0 = np.zeros((n, self.nstate))
                state0[:, self._i_qpos:self._i_qpos + qpos.shape[1]] = qpos[run]
                state0[:, self._i_qvel:self._i_qvel + qvel.shape[1]] = qvel[run]
                # Inputs are built here with the right shapes, so rollout's checks and allocations are skipped.
                states = np.empty((n, self.substeps, self.nstate))
                sens = np.empty((n, self.substeps, self.mj_model.nsensordata))
                self._rollout.rollout([models[k] for k in run], self._datas, state0,
                                      np.ascontiguousarray(ctrl[run]), skip_checks=True, nstep=self.substeps,
                                      initial_warmstart=np.zeros((n, qvel.shape[1])), state=states,
                                      sensordata=sens, chunk_size=max(1, n // (4 * self.nthread)))
                last = states[:, -1]
                qp[run] = last[:, self._i_qpos:self._i_qpos + qpos.shape[1]]
                qv[run] = last[:, self._i_qvel:self._i_qvel + qvel.shape[1]]
                ang = states[:, :, self._i_qvel + 3:self._i_qvel + 6]
                wmax[run] = np.sqrt((ang ** 2).sum(-1)).max(1)
                # MuJoCo resets the data (time back to 0) when an acceleration goes bad: a divergence.
                reset[run] = np.abs(last[:, self._i_time] - self._t_end) > 1e-6
                force[run] = sens[:, :, :self.nu].mean(1)
        out = (qp.reshape(lead + qp.shape[1:]).astype(np.float32),
               qv.reshape(lead + qv.shape[1:]).astype(np.float32),
               force.reshape(lead + (self.nu,)).astype(np.float32),
               wmax.reshape(lead).astype(np.float32),
               reset.reshape(lead))
        return out

    def advance(self, terrain_id, qpos, qvel, ctrl, torque_limit, scale: ModelScale | None = None,
                active: jax.Array | None = None):
        lead = qpos.shape[:-1]
        shapes = (jax.ShapeDtypeStruct(lead + (self.mj_model.nq,), jnp.float32),
                  jax.ShapeDtypeStruct(lead + (self.mj_model.nv,), jnp.float32),
                  jax.ShapeDtypeStruct(lead + (self.nu,), jnp.float32),
                  jax.ShapeDtypeStruct(lead, jnp.float32),
                  jax.ShapeDtypeStruct(lead, jnp.bool_))
        extra = () if scale is None else (scale.vector(),)
        act = jnp.ones(lead, bool) if active is None else jnp.asarray(active, bool)
        qp, qv, f, w, reset = jax.pure_callback(self._host_advance, shapes, terrain_id, qpos, qvel, ctrl,
                                                torque_limit, act, *extra, vmap_method="broadcast_all")
        return AdvanceResult(qpos=qp, qvel=qv, actuator_force=f, max_ang_speed=w,
                              diverged=(reset | _diverged(qp, qv, self.div_speed)) & act)


def make_physics(cfg: SimConfig, bank: TerrainBank) -> Physics:
    """The backend named by ``cfg.physics.backend``."""
    return {"mjx": MJXPhysics, "native": NativePhysics}[cfg.physics.backend](cfg, bank)
