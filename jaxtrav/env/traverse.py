"""TraverseEnv: the adaptive-traversability task as a Brax env (``brax.envs.base.Env``).

One ``step`` is one 2 Hz decision (``env.decision_dt`` = 0.5 s = ``substeps`` physics steps of
``physics.timestep``). Discrete actions (an int32 scalar per env):

  0..3  drive on for one decision in configuration I, V, L, U (flippers slew to it at ``robot.flipper_rate``)
  4     STOP: stand still in the current configuration (eq. 6.4's "otherwise do not drive forward")
  5..   PROBE(k): halt and touch arm cell k (lines 11..15 x 5 columns, line-major) with the stick

The operator's commanded forward speed is drawn per episode (``env.speed_range``, or under domain
randomisation ``dynamics``: :mod:`jaxtrav.env.dynamics`, with the robot, ground and sensing); a heading hold keeps
the robot on +x. A probe halts the robot: physics runs one decision with the tracks stopped, and the
episode clock advances by ``sensing.probe_time`` (the robot stands still for the rest of it).

Reward (per decision; scales in ``env.reward``; each term also in ``metrics["reward/<name>"]``):
  + progress * forward progress (m)        - pitch_roll * (|pitch| + |roll| above comfort_angle) (rad)
  - ang_rate * peak body angular speed      - terminal (once, on flip-over or fall)
  - stuck (driving without progress)        - probe (per probe)
  - switch (per configuration change)       + goal (once, on reaching goal_x)
  - stand (per STOP: the operator's time; 0 by default; with ``stand_probes`` also per decision_dt that a
    probe holds the robot)
  - unsafe (per drive while a truly hazardous arm-zone cell is unknown: a safety cost computed from the
    simulator's privileged hazard map; 0 by default, the RL configs set it; the policy never sees the map)

Termination: flip-over (|pitch| or |roll| > flip_angle), fall (body sinks fall_depth below its start height on its
tracks alone, in any start configuration),
leaving the map, goal, stuck for stuck_patience decisions, timeout (max_decisions * decision_dt seconds),
and physics divergence (NaN or huge velocity: the episode ends, the state is frozen at the last good one,
``metrics["diverged"]`` counts it, nothing crashes and nothing NaN leaves the env).

Success: on a passable terrain, reaching goal_x without flip-over or fall; on an impassable one (pit
families), still standing safely at the timeout.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from jaxtrav.config import CONFIG_NAMES, SimConfig
from jaxtrav.env import dynamics as dynamics_lib
from jaxtrav.env.dynamics import Dynamics
from jaxtrav.physics.backends import Physics, make_physics
from jaxtrav.sensing import dem as dem_lib
from jaxtrav.sensing import features, observation
from jaxtrav.sensing.observation import ObsSpec
from jaxtrav.terrain import TerrainBank

N_CONFIGS = len(CONFIG_NAMES)
STOP = N_CONFIGS
FIRST_PROBE = N_CONFIGS + 1
DROP_CLEARANCE = 0.005   # m: the robot is dropped from this far above the highest ground under it at reset


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SimState:
    """Everything the env carries between decisions (Brax ``State.pipeline_state``)."""
    qpos: jax.Array          # [nq]
    qvel: jax.Array          # [nv]
    terrain_id: jax.Array    # [] int32 into the bank
    memory: dem_lib.Memory   # world-frame terrain memory [mx, my]
    config: jax.Array        # [] int32 configuration being driven (0..3)
    time: jax.Array          # [] episode clock (s)
    z_tracks: jax.Array      # [] body height at the start were it resting on its main tracks (m)
    stuck: jax.Array         # [] int32 decisions in a row without progress while driving
    force: jax.Array         # [nu] mean actuator forces of the last decision
    v_real: jax.Array        # [] forward speed over the last decision (m/s)
    ctrl: jax.Array          # [nu] the last control applied: flipper servo targets (rad, FLIPPERS order), roller speeds
    dyn: Dynamics            # the episode's dynamics and sensing (domain randomisation; nominal by default)
    key: jax.Array           # PRNG key for sensing noise

    @property
    def servo(self) -> jax.Array:
        """[4] the flipper servo targets now (rad), FLIPPERS order."""
        return self.ctrl[..., :4]

    @property
    def speed(self) -> jax.Array:
        """[] the operator's commanded speed (m/s), drawn per episode."""
        return self.dyn.speed


class TraverseEnv(Env):
    """Brax-style env over a terrain bank; jit- and vmap-able. ``physics`` picks MJX or native."""

    def __init__(self, cfg: SimConfig, bank: TerrainBank, physics: Physics | None = None):
        cfg.validate()
        self.cfg = cfg
        self.bank = bank
        self.physics = physics or make_physics(cfg, bank)
        lay = self.physics.layout
        self.layout = lay
        r = cfg.robot
        conf = [r.configs[c] for c in CONFIG_NAMES]
        self.config_angles = jnp.array([[c.front_angle, c.front_angle, c.rear_angle, c.rear_angle] for c in conf],
                                       jnp.float32)                            # [4 configs, 4 flippers]
        self.config_torque = jnp.array([[c.front_torque, c.front_torque, c.rear_torque, c.rear_torque]
                                        for c in conf], jnp.float32)
        self.roller_radius = jnp.asarray(lay.roller_radius)
        self.roller_side = jnp.asarray(lay.roller_side)
        self.roller_group = jnp.asarray(lay.roller_group)
        self.heights = jnp.asarray(bank.heights)
        self.reflective = jnp.asarray(bank.reflective)
        self.hazard = jnp.asarray(bank.hazard)
        self.start = jnp.asarray(bank.start)
        self.goal_x = jnp.asarray(bank.goal_x)
        self.passable = jnp.asarray(bank.passable)
        self.family_id = jnp.asarray(bank.family_id)
        self.n_probe = cfg.sensing.arm_cells
        self.time_limit = cfg.env.max_decisions * cfg.env.decision_dt
        # Static: the nominal program is the one without randomisation, not one with unit scales.
        self.randomised = cfg.dynamics.randomised
        qpos0 = np.array(self.physics.mj_model.qpos0, np.float32)
        self.qpos0 = jnp.asarray(qpos0)

    # ---------------------------------------------------------------------------------- Env interface
    @property
    def observation_size(self) -> int:
        return ObsSpec.of(self.cfg.sensing).n_obs

    @property
    def action_size(self) -> int:
        """Number of discrete actions: 4 configurations, STOP, and one PROBE per arm cell."""
        return FIRST_PROBE + self.n_probe

    @property
    def backend(self) -> str:
        return self.physics.name

    def reset(self, rng: jax.Array, terrain_id: jax.Array | None = None, config: jax.Array | None = None) -> State:
        """New episode on a random terrain of the bank (or ``terrain_id``), in a random configuration (or
        ``config``)."""
        k_t, k_c, k_v, k_mem, k_scan, k_next = jax.random.split(rng, 6)
        cfg = self.cfg
        tid = jax.random.randint(k_t, (), 0, len(self.bank)) if terrain_id is None else jnp.asarray(terrain_id, jnp.int32)
        conf = jax.random.randint(k_c, (), 0, N_CONFIGS) if config is None else jnp.asarray(config, jnp.int32)
        # A key of its own (folded, not split): every other draw is the same with randomisation on or off.
        dyn = dynamics_lib.draw(cfg, jax.random.fold_in(rng, 0xD1), k_v)
        x, y, yaw = self.start[tid, 0], self.start[tid, 1], self.start[tid, 2]
        h = self.heights[tid]
        # Drop the robot from just above the highest ground under its footprint.
        fx, fy = jnp.meshgrid(jnp.linspace(-0.55, 0.55, 12), jnp.linspace(-0.3, 0.3, 5), indexing="ij")
        wx, wy = dem_lib.to_world(jnp.stack([x, y]), yaw, fx, fy)
        ground = jnp.max(dem_lib.terrain_height(h, cfg.terrain.cell_size, cfg.terrain.width, wx, wy))
        angles = self.config_angles[conf]
        # Flippers pushed down (U) hold the body higher than the tracks alone do.
        z = ground + self.layout.clearance(cfg.robot, angles) + DROP_CLEARANCE
        # The fall's reference: the body on its tracks alone, whatever the start configuration, so that a
        # robot started in U (body 0.135 m higher on its flippers) may sink as far as one started in I.
        z_tracks = ground - self.layout.track_bottom(cfg.robot) + DROP_CLEARANCE
        qpos = self.qpos0.at[0:3].set(jnp.stack([x, y, z]))
        qpos = qpos.at[3:7].set(jnp.stack([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)]))
        qpos = qpos.at[jnp.array(self.layout.flipper_qpos)].set(angles)
        mem = dem_lib.empty_memory(cfg.terrain, cfg.sensing)
        laser = dyn.laser if self.randomised else None
        mem = dem_lib.remember_behind(cfg.terrain, cfg.sensing, mem, h, qpos, k_mem,
                                      noise=None if laser is None else laser.noise)
        mem = dem_lib.scan(cfg.terrain, cfg.sensing, mem, h, self.reflective[tid], qpos, k_scan, laser=laser)
        ctrl = jnp.concatenate([angles, jnp.zeros(self.layout.nu - 4, jnp.float32)])
        ps = SimState(qpos=qpos, qvel=jnp.zeros(self.layout.nv, jnp.float32), terrain_id=tid, memory=mem,
                       config=conf, time=jnp.zeros(()), z_tracks=z_tracks,
                       stuck=jnp.zeros((), jnp.int32), force=jnp.zeros(self.layout.nu, jnp.float32),
                       v_real=jnp.zeros(()), ctrl=ctrl, dyn=dyn, key=k_next)
        zero = jnp.zeros(())
        metrics = {k: zero for k in self.metric_names()}
        info = {"privileged": self.privileged(ps), "family": self.family_id[tid],
                "passable": self.passable[tid], "truncation": zero}
        return State(pipeline_state=ps, obs=self.observe(ps), reward=zero, done=zero, metrics=metrics, info=info)

    def metric_names(self) -> tuple:
        terms = ("progress", "pitch_roll", "ang_rate", "terminal", "stuck", "probe", "switch", "goal", "unsafe",
                 "stand")
        return tuple(f"reward/{t}" for t in terms) + (
            "flipped", "fell", "goal_reached", "left_map", "stuck_out", "timeout", "diverged", "success",
            "probes", "probe_failed", "unsafe", "switches", "x", "abs_pitch", "abs_roll")

    def step(self, state: State, action: jax.Array, active: jax.Array | None = None) -> State:
        """One decision. ``active`` ([] bool, None: True): where False the physics is not stepped (the robot
        stays as it is; :meth:`Physics.advance`), for a caller that discards this step, such as a rollout's
        finished episode. The returned state is then not a step of the task."""
        cfg, ecfg, rw = self.cfg, self.cfg.env, self.cfg.env.reward
        ps: SimState = state.pipeline_state
        a = jnp.asarray(action, jnp.int32)
        is_drive, is_probe = a < N_CONFIGS, a >= FIRST_PROBE   # STOP: neither
        k_probe, k_scan, k_next = jax.random.split(ps.key, 3)
        h, refl = self.heights[ps.terrain_id], self.reflective[ps.terrain_id]

        # Safety bookkeeping before moving: a drive while a truly hazardous arm-zone cell is unknown.
        dem_h, _, _ = dem_lib.read_dem(cfg.terrain, cfg.sensing, ps.memory, ps.qpos)
        unsafe = is_drive & jnp.any(jnp.isnan(dem_h) & self._hazard_dem(ps))

        # The probe happens while the robot is halted.
        probe_k = jnp.clip(a - FIRST_PROBE, 0, self.n_probe - 1)
        dyn = ps.dyn
        mem_p, reached = dem_lib.probe(cfg.terrain, cfg.sensing, ps.memory, h, ps.qpos, probe_k, k_probe,
                                       clearance=self.clearance(ps),
                                       noise=dyn.probe_noise if self.randomised else None)
        memory = jax.tree.map(lambda p, m: jnp.where(is_probe, p, m), mem_p, ps.memory)

        config = jnp.where(is_drive, a, ps.config)
        goal_angles = self.config_angles[config]
        ctrl = self._controls(ps, goal_angles, jnp.where(is_drive, ps.speed, 0.0))
        torque, scale = ((self.config_torque[config] * dyn.servo_torque, dyn.model) if self.randomised
                         else (self.config_torque[config], None))
        res = self.physics.advance(ps.terrain_id, ps.qpos, ps.qvel, ctrl, torque, scale, active)
        diverged = res.diverged
        qpos = jnp.where(diverged, ps.qpos, res.qpos)
        qvel = jnp.where(diverged, jnp.zeros_like(ps.qvel), res.qvel)
        force = jnp.where(diverged, ps.force, res.actuator_force)

        memory = dem_lib.scan(cfg.terrain, cfg.sensing, memory, h, refl, qpos, k_scan,
                              laser=dyn.laser if self.randomised else None)
        roll, pitch, _ = dem_lib.quat_to_rpy(qpos[3:7])
        dx = jnp.where(diverged, 0.0, qpos[0] - ps.qpos[0])
        dt_elapsed = jnp.where(is_probe, jnp.maximum(cfg.sensing.probe_time, ecfg.decision_dt), ecfg.decision_dt)
        time = ps.time + dt_elapsed
        no_progress = is_drive & (dx < ecfg.stuck_progress)
        stuck = jnp.where(no_progress, ps.stuck + 1, 0)

        flipped = (jnp.abs(pitch) > ecfg.flip_angle) | (jnp.abs(roll) > ecfg.flip_angle)
        fell = qpos[2] < ps.z_tracks - ecfg.fall_depth
        tc = cfg.terrain
        left_map = (qpos[0] < 0.3) | (qpos[0] > tc.length - 0.3) | (jnp.abs(qpos[1]) > tc.width / 2 - 0.3)
        goal = (qpos[0] >= self.goal_x[ps.terrain_id]) & ~flipped & ~fell
        stuck_out = stuck >= ecfg.stuck_patience
        timeout = time >= self.time_limit - 1e-6
        crash = flipped | fell
        done = crash | left_map | goal | stuck_out | timeout | diverged
        passable = self.passable[ps.terrain_id]
        success = jnp.where(passable, goal, timeout & ~crash & ~left_map & ~diverged & ~goal)

        terms = {
            "progress": rw.progress * dx,
            "pitch_roll": -rw.pitch_roll * (jax.nn.relu(jnp.abs(pitch) - rw.comfort_angle)
                                            + jax.nn.relu(jnp.abs(roll) - rw.comfort_angle)),
            "ang_rate": -rw.ang_rate * jnp.where(diverged, 0.0, res.max_ang_speed),
            "terminal": -rw.terminal * crash,
            "stuck": -rw.stuck * no_progress,
            "probe": -rw.probe * is_probe,
            "switch": -rw.switch * (is_drive & (a != ps.config)),
            "goal": rw.goal * goal,
            "unsafe": -rw.unsafe * unsafe,
            "stand": -rw.stand * ((a == STOP) + rw.stand_probes * is_probe * dt_elapsed / ecfg.decision_dt),
        }
        reward = sum(terms.values())
        new = SimState(qpos=qpos, qvel=qvel, terrain_id=ps.terrain_id, memory=memory, config=config,
                       time=time, z_tracks=ps.z_tracks, stuck=stuck, force=force,
                       v_real=dx / ecfg.decision_dt, ctrl=ctrl[-1], dyn=dyn, key=k_next)
        f = lambda b: jnp.asarray(b, jnp.float32)
        metrics = {f"reward/{k}": jnp.asarray(v, jnp.float32) for k, v in terms.items()}
        metrics.update(flipped=f(flipped), fell=f(fell), goal_reached=f(goal), left_map=f(left_map),
                       stuck_out=f(stuck_out), timeout=f(timeout & ~(crash | left_map | goal | stuck_out)),
                       diverged=f(diverged), success=f(done & success), probes=f(is_probe),
                       probe_failed=f(is_probe & ~reached), unsafe=f(unsafe),
                       switches=f(is_drive & (a != ps.config)), x=qpos[0], abs_pitch=jnp.abs(pitch),
                       abs_roll=jnp.abs(roll))
        info = dict(state.info, privileged=self.privileged(new), truncation=f(timeout & ~crash))
        return state.replace(pipeline_state=new, obs=self.observe(new), reward=reward.astype(jnp.float32),
                             done=f(done), metrics=metrics, info=info)

    # ------------------------------------------------------------------------------------------ pieces
    def _controls(self, ps: SimState, goal_angles, v) -> jax.Array:
        """Per-substep controls [substeps, nu]: rate-limited flipper targets, then roller speeds. Under a
        delay (``ps.dyn.delay_steps``, randomised only) the first substeps hold the last decision's control."""
        cfg = self.cfg
        n = self.physics.substeps
        rate = cfg.robot.flipper_rate * cfg.physics.timestep                       # rad per physics step
        k = jnp.arange(1, n + 1, dtype=jnp.float32)[:, None]
        if self.randomised:
            # The servos slew on toward the last decision's goal until the new one reaches them.
            d = ps.dyn.delay_steps.astype(jnp.float32)
            prev = self.config_angles[ps.config]
            held = ps.servo + jnp.clip(prev - ps.servo, -k * rate, k * rate)
            at_d = ps.servo + jnp.clip(prev - ps.servo, -d * rate, d * rate)
            after = at_d + jnp.clip(goal_angles - at_d, -(k - d) * rate, (k - d) * rate)
            servo = jnp.where(k <= d, held, after)                                 # [n, 4]
        else:
            servo = ps.servo + jnp.clip(goal_angles - ps.servo, -k * rate, k * rate)  # [n, 4]
        _, _, yaw = dem_lib.quat_to_rpy(ps.qpos[3:7])
        turn = jnp.where(v > 0, cfg.env.heading_gain * jnp.arctan2(jnp.sin(yaw), jnp.cos(yaw)), 0.0)
        side_v = jnp.stack([v + turn, v - turn])                                   # left, right
        omega = side_v[self.roller_side] / self.roller_radius                      # [n_rollers]
        ctrl = jnp.concatenate([servo, jnp.broadcast_to(omega, (n, omega.shape[0]))], axis=1)
        if self.randomised:
            holding = jnp.arange(n) < ps.dyn.delay_steps
            ctrl = ctrl.at[:, 4:].set(jnp.where(holding[:, None], ps.ctrl[None, 4:], ctrl[:, 4:]))
        return ctrl

    def _hazard_dem(self, ps: SimState) -> jax.Array:
        """Privileged: which DEM cells [lines, cols] lie on hazardous ground (arm lines and beyond only)."""
        cfg = self.cfg
        _, _, yaw = dem_lib.quat_to_rpy(ps.qpos[3:7])
        xr, yr = dem_lib.dem_cell_centres(cfg.sensing)
        x, y = dem_lib.to_world(ps.qpos[:2], yaw, xr, yr)
        hz = dem_lib.nearest(self.hazard[ps.terrain_id], cfg.terrain.cell_size, cfg.terrain.width, x, y)
        lines = jnp.arange(cfg.sensing.dem_lines)[:, None]
        zone = (lines >= cfg.sensing.arm_first_line - 1) & (lines <= cfg.sensing.arm_last_line - 1)
        return hz & zone

    def clearance(self, ps: SimState) -> jax.Array:
        """[] m: the body centre's height above the robot's lowest contact, from its flipper angles
        (:meth:`RobotLayout.clearance`): where the stick's reach is measured from."""
        return self.layout.clearance(self.cfg.robot, self.flipper_angles(ps))

    def flipper_angles(self, ps: SimState) -> jax.Array:
        """[4] rad: the flipper hinges' angles, FLIPPERS order."""
        return ps.qpos[jnp.array(self.layout.flipper_qpos)]

    def currents(self, ps: SimState) -> jax.Array:
        """Six 'track currents' [6] (N m): |torque| summed over each main track's rollers, then each
        flipper's servo torque plus its rollers'. Motor current is proportional to torque."""
        f = jnp.abs(ps.force)
        rollers = f[4:]
        groups = jax.ops.segment_sum(rollers, self.roller_group, num_segments=6)
        return groups.at[2:].add(f[:4])

    def dem(self, ps: SimState):
        return dem_lib.read_dem(self.cfg.terrain, self.cfg.sensing, ps.memory, ps.qpos)

    def f_vector(self, ps: SimState) -> jax.Array:
        """The thesis's F [210] (NaN where the DEM is unknown)."""
        h, n, _ = self.dem(ps)
        roll, pitch, _ = dem_lib.quat_to_rpy(ps.qpos[3:7])
        return features.build_f(h, n, pitch, ps.v_real, ps.speed, self.currents(ps), roll)

    def sense(self, ps: SimState) -> jax.Array:
        """What the robot senses, raw [n_inputs] float32 (NaN where the DEM is unknown): the student's input
        (:mod:`jaxtrav.sensing.observation`)."""
        s = self.cfg.sensing
        h, _, failed = self.dem(ps)
        roll, pitch, _ = dem_lib.quat_to_rpy(ps.qpos[3:7])
        arm = failed[s.arm_first_line - 1:s.arm_last_line].reshape(-1)
        return observation.raw_input(h, arm, pitch, roll, ps.v_real, ps.speed, self.currents(ps), ps.config,
                                     self.flipper_angles(ps))

    def observe(self, ps: SimState) -> jax.Array:
        """The NaN-free observation [observation_size] of what the robot senses
        (:func:`jaxtrav.sensing.observation.to_observation`)."""
        return observation.to_observation(self.cfg, self.sense(ps))

    def privileged(self, ps: SimState) -> jax.Array:
        """Privileged state for critics and evaluation only [2 * lines * cols]: the true DEM and the hazard
        flags of its cells. The deployed policy never sees it."""
        cfg = self.cfg
        true = dem_lib.true_dem(cfg.terrain, cfg.sensing, self.heights[ps.terrain_id], ps.qpos)
        return jnp.concatenate([true.reshape(-1), self._hazard_dem(ps).reshape(-1).astype(jnp.float32)])


def where_batch(mask: jax.Array, a, b):
    """Per batch slot, ``a`` where ``mask`` [B] is True and ``b`` elsewhere, over whole pytrees [B, ...]."""
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y), a, b)


class AutoReset:
    """Batched env with auto-reset onto a *fresh* terrain and pose (Brax's AutoResetWrapper returns to the
    first state of each slot, which would pin every slot to one terrain forever).

    ``reset(rng [2]) -> State`` with leading dim ``batch``; ``step(State, action [batch]) -> State``. The
    returned state after a terminal step is the new episode's first state; ``reward``, ``done`` and
    ``metrics`` are those of the terminal step.
    """

    def __init__(self, env: TraverseEnv, batch: int):
        self.env, self.batch = env, batch

    def reset(self, rng: jax.Array) -> State:
        st = jax.vmap(self.env.reset)(jax.random.split(rng, self.batch))
        return st.replace(info=dict(st.info, terminal_obs=st.obs))

    def step(self, state: State, action: jax.Array) -> State:
        nxt = jax.vmap(self.env.step)(state, action)
        keys = jax.vmap(lambda s: jax.random.fold_in(s.pipeline_state.key, 7))(nxt)
        fresh = jax.vmap(self.env.reset)(keys)
        d = nxt.done.astype(bool)
        ps = where_batch(d, fresh.pipeline_state, nxt.pipeline_state)
        obs = where_batch(d, fresh.obs, nxt.obs)
        info = {k: where_batch(d, fresh.info[k], nxt.info[k]) for k in fresh.info}
        info["terminal_obs"] = nxt.obs
        return nxt.replace(pipeline_state=ps, obs=obs, info=info)
