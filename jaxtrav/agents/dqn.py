"""Double DQN over the gated rule: Q_AT's configuration and gate heads and the probe network learn together
from TD targets in the batched simulator. Reads top to bottom; every hyperparameter is in AgentConfig.

Why this algorithm: a decision costs 25 physics steps of a 40-roller robot, and a gradient step on these
small networks costs about 1 % of that, so experience is the scarce resource and off-policy replay with a
high replay ratio (``updates_per_iter`` gradient steps per batch of env steps) uses it best; PQN-style
on-policy learning would throw each transition away after one pass. The action space is small and
discrete, which suits Q-learning, and eq. 6.4 is a rule over Q values, so learning Q values keeps the
thesis's rule and its eps as they are. Double-Q targets (online net picks, target net evaluates) curb the
over-estimation that would otherwise make an untested configuration look best; LayerNorm and a Polyak
target keep bootstrapping stable.

One iteration, all inside ``lax.scan`` (no Python in the hot loop):
  1. every env takes one decision with the behaviour policy: the rule on the online networks, with
     probability ``explore`` replaced by a random configuration or the start of a burst of probes (see
     :func:`behaviour_action`); STOP is explored only where its value is learned (``stop: learned``);
  2. the B transitions go into a ring replay buffer;
  3. ``updates_per_iter`` gradient steps on uniform minibatches of ``batch_size``:
       y = r + discount * V_target(o'),  V(o') = the value of what the rule would do in o'
           (drive c: q_c; probe k: q_cells[k]; STOP: q_stop, fixed at 0 or learned, ``stop``;
           ``bootstrap: max`` takes the best of these without eq. 6.4's margin instead, :func:`max_value`);
           for a probe, r and o' run through the probes that followed it, for a drive through the next
           ``drive_steps - 1`` transitions (:func:`sample_batch`);
       drive c:  q_c(o) -> y;     probe k:  q_cells(o)[k] -> y   and   gate(o) -> y - D(o);   STOP: q_stop(o) -> y
           (or, ``stop_target: no_probe``, to r + discount * the best of standing and driving in o', never probing)
     (D(o) = max(q_stop(o), max_c q_c(o)) held fixed; STOP rows train only a learned q_stop), so the gate
     learns the advantage of probing first;
  4. Polyak update of the target networks.
Terminal transitions (flip-over, fall, goal, stuck, leaving the map) do not bootstrap; the time limit and
physics divergence do (they are not outcomes of the state).

The probe network's reward is the env's: -probe per probe plus the time a probe costs (every probe delays
the progress reward and eats into the episode's time limit), while the crash it prevents is worth
``terminal``: it is rewarded for reaching a safe decision to drive in few probes. No privileged
information is used anywhere: the networks and the targets see only the robot's observation.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxtrav.agents.qat import Agent, masked_argmax
from jaxtrav.config import CONFIG_NAMES, EPS, STALL_CURRENT, check_key
from jaxtrav.env.traverse import FIRST_PROBE, N_CONFIGS, STOP, AutoReset


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """Every hyperparameter of the learner."""
    num_envs: int = 256                # parallel envs (one decision each per iteration)
    iterations: int = 1500             # training iterations (env steps = iterations * num_envs)
    updates_per_iter: int = 4          # gradient steps per iteration (replay ratio = this * batch / num_envs)
    batch_size: int = 256
    buffer_size: int = 65536           # transitions kept for replay
    learning_starts: int = 8192        # transitions collected before the first gradient step
    lr: float = 3e-4                   # Adam's step size at the first gradient step, ...
    lr_final_frac: float = 1.0         # ... cosine-decayed to lr * this by the last one (1: constant). A
                                       # constant step keeps the greedy policy changing to the end, so the
                                       # iterate training stops at is one draw of that churn
    max_grad_norm: float = 10.0
    gamma: float = 0.95                # per decision (0.5 s): a horizon of about 10 s
    target_tau: float = 0.01           # Polyak rate of the target networks per gradient step
    explore_start: float = 1.0         # probability of a random decision, annealed linearly ...
    explore_end: float = 0.05          # ... to this ...
    explore_fraction: float = 0.4      # ... over this fraction of the iterations
    explore_probe_share: float = 0.5   # share of random decisions that start a probe burst (when possible)
    probe_burst: int = 8               # longest exploratory probe burst
    explore_stop_probe: float = 0.2    # prob. of a probe burst where the rule stops before probeable ground
    anneal_stop_probe: bool = False    # that probability falls to 0 with the exploration schedule, so that by
                                       # the end the probing in the buffer is the greedy gate's own
    burst_follows: bool = False        # a burst probes the probe network's best cell (not half at random) and
                                       # ends once a configuration beats standing still: the chain the greedy
                                       # rule would make if its gate fired
    chain_targets: str = "probes"      # a probe's TD target runs through what followed it: "none", "probes",
                                       # or "probes+stops" (also the waits between probes) ...
    chain_max: int = 8                 # ... for at most this many transitions (sample_batch)
    drive_steps: int = 1               # a drive's target sums the rewards of this many transitions of its env,
                                       # whatever was done in them (uncorrected n-step), and bootstraps after:
                                       # a crash a few decisions on reaches the drive that led there at once
    probe_share: float = 0.0           # share of each minibatch drawn among probe transitions (minibatch_rows):
                                       # q_cells and the gate learn only from probe rows, a few % of the buffer
    bootstrap: str = "rule"            # V(o') in the targets: "rule" (eq. 6.4's choice) or "max" (best action)
    gate: str = "head"                 # "head" (QAT's gate output, trained on probe rows) or "derived"
                                       # (max probeable q_cells - D(o): consistent with the heads; qat.py)
    stop: str = "zero"                 # the value of STOP: "zero" (fixed) or "learned" (QAT's STOP output,
                                       # trained on the STOP rows, and STOP is explored like a configuration)
    stop_target: str = "policy"        # what a learned STOP's target assumes follows the wait: "policy" (the
                                       # same V(o') as every other action, probes included) or "no_probe" (the
                                       # best of waiting and driving, never probing: the value of deciding
                                       # without more information, so the gate is the value of information;
                                       # with "policy" waiting is worth probing one decision later, and the
                                       # gate shrinks to the price of that delay, below eps: docs/training.md)
    action_gap: float = 0.0            # advantage learning (Bellemare et al. 2016) on drives and STOP: a
                                       # target loses action_gap * (D(o) - Q(o, a)) (target networks), which
                                       # keeps the best action's value and pushes the others down, widening
                                       # the gap between moving and waiting that value noise otherwise decides
    stop_bound: bool = False           # with a learned STOP: it is read (acting, targets, gate) as at most
                                       # -stand + gamma * max(best drive, standing for good), its value where
                                       # standing changes nothing (Agent.bound_stop); the head trains unbounded
    cap_waiting: bool = False          # with no_probe: in a STOP's target, standing on at o' is worth at most
                                       # standing for good, r / (1 - gamma). Standing leaves the state as it
                                       # is, so a STOP value bootstraps on itself and an over-estimate decays
                                       # only by (1 - gamma) per target update; the cap ends that drift and
                                       # still lets a crash while standing (a low q_stop(o')) flow back
    eps: float = EPS                   # the gate threshold of eq. 6.4, in return units
    hazard_veto: bool = False          # the policy's rule is followed by the hazard veto at terrain.hazard_drop
                                       # (qat.veto_drives: a drive at a failed probe or a known cell that deep
                                       # in the arm's reach becomes STOP): a hand-written filter of the acting
                                       # policy (greedy evaluation, selection, export), not of the behaviour
                                       # policy nor of the targets
    track_shield: bool = False         # the acting policy's rule (after the veto) is followed by the track
                                       # shield (qat.shield_drives: a drive while the two arm cells of a track's
                                       # column in its window are unknown becomes a probe of one,
                                       # shield_probe), and so is the behaviour policy: the networks learn
                                       # under the filter they act with, and the replay holds its probes
    shield_line: int | None = None     # with track_shield: the shield window's first DEM line (1-based, from
                                       # sensing.arm_first_line to arm_last_line - 1); None: the arm's first
                                       # line. Further out, the robot halts further from ground it has not seen
    shield_probe: str = "nearest"      # with track_shield: which of a blind track's window cells it probes,
                                       # "nearest" or "furthest" (one probe a track per window length driven)
    shield_fast: bool = False          # with track_shield: above the commanded speed at which a decision's
                                       # travel exceeds the window (observation.shield_fast_speed: 0.4 m/s), the
                                       # window is the arm's last lines and any probeable cell of a track's
                                       # column there makes it blind (the furthest is probed): faster, one
                                       # drive carries the robot past the usual window. It never fires at
                                       # training's speeds (dynamics.train.speed up to 0.4 m/s)
    shield_columns: str = "inner"      # with track_shield: the DEM columns it reads (config.SHIELD_COLUMNS):
                                       # "inner", beside the centre line, or "outer", the outermost, under the
                                       # flippers' contact line and the main tracks' outer edge
    shield_fast_columns: str = "shield"  # with shield_fast: the DEM columns its window reads
                                       # (config.SHIELD_FAST_COLUMNS): "shield", the shield's own, or "wide",
                                       # every column but the centre line's
    v_veto_drop: float | None = None   # m, or None: the V veto (qat.without_v): the acting policy does not
                                       # choose V while a known cell from under the body centre to the arm's
                                       # reach is this far below the tracks (V flips first on steps down;
                                       # python -m jaxtrav.bench steps); acting-only, like hazard_veto
    v_veto_rise: float | None = None   # m, or None: the V veto also while a known cell there is this far
                                       # above the tracks (V flips first climbing a step, from 0.14 m)
    stall_speed: float | None = None   # a fraction in (0, 1], or None: the stall rule (qat.without_stalled): the
                                       # acting policy does not choose the configuration it is stalled in (the
                                       # last decision's speed under this fraction of the commanded one, a main
                                       # track's current above stall_current, every arm cell known);
                                       # acting-only, like the V veto (config.STALL_SPEED is the tested value)
    stall_current: float = STALL_CURRENT  # N m: the stall rule's main-track current
    stall_escape: str = "best"         # where the stall rule drives (qat.stall_escape_to): "best" (the best other
                                       # configuration) or a name of acting_configs (that one, unless it is the one
                                       # stalled in; the decision to drive or stop is unchanged); acting-only
    stall_hold: float | None = None    # a fraction in (0, 1], or None: the stall escape holds (qat.stall_hold_to):
                                       # while the robot is in stall_escape's configuration, every arm cell known
                                       # and the last decision's speed under this fraction of the commanded one, a
                                       # drive goes there (the decision to drive or stop as with it choosable);
                                       # needs stall_escape; acting-only, off by default
    acting_configs: tuple = CONFIG_NAMES  # the configurations the acting policy chooses among (qat.only_configs:
                                       # the others' values at -inf before the rule); acting-only, like the V
                                       # veto: training's rule, targets and behaviour policy keep all four. Off
                                       # the nominal model V flips where I, L and U do not (docs/results.md)
    learn_acting_configs: bool = False  # training's rule, targets, behaviour policy and exploration also choose
                                       # only among acting_configs (the others' values at -inf in every head
                                       # the rule and the targets read), so that the networks learn the choice
                                       # they act with; off: acting_configs is acting-only
    veto_reference: str = "tracks"     # where hazard_veto's drop and the V veto's drop and rise are measured from:
                                       # "tracks" (the main tracks' plane, the DEM's zero) or "contact" (the
                                       # robot's lowest contact from the flipper encoders: 0.139 m lower in U)
    huber_delta: float = 1.0           # TD errors beyond this (return units) get a constant-size gradient. The
                                       # rewards are not clipped (a crash is -25): with delta 1 the fit tends to
                                       # the median of the targets and a rare crash hardly moves it, so a delta
                                       # above the reward scale (squared error in practice) is what learns to
                                       # fear a crash (docs/training.md)
    # Safety as a constraint (a constrained MDP, as Safety-Gymnasium's Lagrangian baselines): the weight of the
    # privileged unsafe cost is a multiplier that rises while the greedy policy's drives onto truly hazardous
    # unknown ground exceed unsafe_target per decision, and falls back towards 0 when they stay below it (with
    # unsafe_target 0 it can only rise); it replaces the env's fixed reward.unsafe in the TD targets. Off: the
    # fixed weight.
    unsafe_lagrangian: bool = False
    lagrange_init: float = 3.0         # the multiplier's start (return units per unsafe drive)
    lagrange_lr: float = 2.0           # its step per iteration, times (greedy unsafe rate - unsafe_target)
    unsafe_target: float = 0.0         # allowed unsafe drives per greedy decision
    lagrange_max: float = 100.0
    qat_hidden: tuple = (256, 256)
    probe_hidden: tuple = (128, 128)

    def validate(self, p: str) -> None:
        for name in ("num_envs", "iterations", "updates_per_iter", "batch_size", "buffer_size"):
            check_key(getattr(self, name) >= 1, f"{p}.{name}", "must be >= 1")
        check_key(self.learning_starts >= 0, f"{p}.learning_starts", "must be >= 0")
        check_key(self.buffer_size >= self.num_envs, f"{p}.buffer_size", "must hold at least one batch of envs")
        check_key(self.learning_starts <= self.buffer_size, f"{p}.learning_starts",
                  "must not exceed buffer_size (the buffer would never hold enough to learn)")
        check_key(self.batch_size <= self.buffer_size, f"{p}.batch_size", "must not exceed buffer_size")
        check_key(self.lr > 0, f"{p}.lr", "must be > 0")
        check_key(0 < self.lr_final_frac <= 1, f"{p}.lr_final_frac", "must be in (0, 1]")
        check_key(self.max_grad_norm > 0, f"{p}.max_grad_norm", "must be > 0")
        check_key(0 < self.gamma < 1, f"{p}.gamma", "must be in (0, 1)")
        check_key(self.huber_delta > 0, f"{p}.huber_delta", "must be > 0")
        check_key(0 < self.target_tau <= 1, f"{p}.target_tau", "must be in (0, 1]")
        check_key(self.probe_burst >= 1, f"{p}.probe_burst", "must be >= 1")
        check_key(self.chain_targets in ("none", "probes", "probes+stops"), f"{p}.chain_targets",
               f"must be 'none', 'probes' or 'probes+stops', got {self.chain_targets!r}")
        check_key(self.chain_max >= 1, f"{p}.chain_max", "must be >= 1")
        check_key(self.drive_steps >= 1, f"{p}.drive_steps", "must be >= 1")
        check_key(self.bootstrap in ("max", "rule"), f"{p}.bootstrap", f"must be 'max' or 'rule', got {self.bootstrap!r}")
        check_key(self.gate in ("head", "derived"), f"{p}.gate", f"must be 'head' or 'derived', got {self.gate!r}")
        check_key(self.stop in ("zero", "learned"), f"{p}.stop", f"must be 'zero' or 'learned', got {self.stop!r}")
        check_key(self.stop_target in ("policy", "no_probe"), f"{p}.stop_target",
                  f"must be 'policy' or 'no_probe', got {self.stop_target!r}")
        check_key(self.stop_target == "policy" or self.stop == "learned", f"{p}.stop_target",
                  "'no_probe' needs stop: learned (a fixed STOP has no target)")
        check_key(0 <= self.action_gap < 1, f"{p}.action_gap", "must be in [0, 1)")
        check_key(not self.stop_bound or self.stop_target == "no_probe", f"{p}.stop_bound",
                  "needs stop_target: no_probe (the bound is STOP's value without probing)")
        check_key(not self.cap_waiting or self.stop_target == "no_probe", f"{p}.cap_waiting",
                  "needs stop_target: no_probe")
        for name in ("explore_start", "explore_end", "explore_probe_share", "explore_stop_probe", "probe_share"):
            check_key(0 <= getattr(self, name) <= 1, f"{p}.{name}", "must be in [0, 1]")
        check_key(0 < self.explore_fraction <= 1, f"{p}.explore_fraction", "must be in (0, 1]")
        check_key(self.lagrange_init >= 0 and self.lagrange_max >= self.lagrange_init, f"{p}.lagrange_init",
                  "need 0 <= lagrange_init <= lagrange_max")
        check_key(self.lagrange_lr > 0, f"{p}.lagrange_lr", "must be > 0")
        check_key(0 <= self.unsafe_target < 1, f"{p}.unsafe_target", "must be in [0, 1)")
        for name in ("qat_hidden", "probe_hidden"):
            h = getattr(self, name)
            check_key(len(h) >= 1 and all(isinstance(x, int) and x >= 1 for x in h), f"{p}.{name}",
                   "must be a non-empty list of positive layer widths")


@struct.dataclass
class Buffer:
    """Ring replay buffer of single transitions."""
    obs: jax.Array        # [N, n_obs]
    action: jax.Array     # [N] int32 env action
    reward: jax.Array     # [N]
    next_obs: jax.Array   # [N, n_obs]
    discount: jax.Array   # [N] gamma, or 0 after a terminal transition
    done: jax.Array       # [N] bool: the episode ended here (terminal, time limit or divergence)
    step: jax.Array       # [N] int32 iteration that wrote the entry (-1: never), to follow an env in time
    ptr: jax.Array        # [] int32 next write position
    size: jax.Array       # [] int32 filled entries
    unsafe: jax.Array | None = None   # [N] 1.0 where the drive was unsafe (with unsafe_lagrangian; else None)


@struct.dataclass
class TrainState:
    params: dict
    target: dict
    opt_state: optax.OptState
    env_state: object        # brax State [num_envs, ...]
    buffer: Buffer
    ep_return: jax.Array     # [num_envs] return of the running episodes
    burst: jax.Array         # [num_envs] int32 probes left in the running exploratory probe burst
    iteration: jax.Array     # [] int32
    key: jax.Array
    lagrange: jax.Array | None = None   # [] the unsafe cost's multiplier (with unsafe_lagrangian; else None)


def gradient_steps(cfg: AgentConfig) -> int:
    """Gradient steps in a whole run: updates_per_iter at every iteration once the buffer holds
    learning_starts transitions (each iteration writes num_envs before it learns)."""
    first = min(max(-(-cfg.learning_starts // cfg.num_envs) - 1, 0), cfg.iterations)   # the first that learns
    return (cfg.iterations - first) * cfg.updates_per_iter


def make_optimizer(cfg: AgentConfig) -> optax.GradientTransformation:
    lr = cfg.lr if cfg.lr_final_frac == 1 else optax.cosine_decay_schedule(
        cfg.lr, max(gradient_steps(cfg), 1), alpha=cfg.lr_final_frac)
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr))


def explore_rate(cfg: AgentConfig, iteration: jax.Array) -> jax.Array:
    frac = jnp.clip(iteration / (cfg.explore_fraction * cfg.iterations), 0.0, 1.0)
    return cfg.explore_start + frac * (cfg.explore_end - cfg.explore_start)


def stop_probe_rate(cfg: AgentConfig, iteration: jax.Array) -> jax.Array:
    """Probability [] of a probe burst where the rule stops before probeable ground: explore_stop_probe, or
    with ``anneal_stop_probe`` that times (1 - the exploration schedule's progress), 0 from explore_fraction on."""
    if not cfg.anneal_stop_probe:
        return jnp.float32(cfg.explore_stop_probe)
    frac = jnp.clip(iteration / (cfg.explore_fraction * cfg.iterations), 0.0, 1.0)
    return cfg.explore_stop_probe * (1.0 - frac)


def behaviour_action(agent: Agent, cfg: AgentConfig, params, obs, burst, key, explore, stop_probe=None):
    """obs [B, n_obs], burst [B] (probes left in a running probe burst) -> (env action [B], burst [B],
    greedy [B], the action the rule alone takes).

    The rule on the online networks, explored with probability ``explore``: a random configuration (or STOP,
    where its value is learned: a value is learned only where its action is tried), or
    (share ``explore_probe_share``) the start of a *probe burst* of 1..``probe_burst`` probes. A single
    random probe rarely changes what the robot may safely do, so one-off probes would never show the gate
    what a chain of probes buys; bursts do. Where the rule stops in front of probeable ground, a burst
    starts with probability ``stop_probe`` (:func:`stop_probe_rate`; ``explore_stop_probe`` when not given):
    that is where information has value. Each probe of a burst picks the probe network's best cell or a
    random probeable one, half and half; with ``burst_follows``, the best cell, and after its first probe the
    burst ends once a configuration beats standing still (at most ``probe_burst`` probes).
    """
    stop_probe = cfg.explore_stop_probe if stop_probe is None else stop_probe
    q, g, qc, mask = agent.heads(params, obs)
    greedy = agent.decide(q, g, qc, mask)
    k_on, k_kind, k_cell, k_conf, k_len, k_stop, k_pick = jax.random.split(key, 7)
    b = obs.shape[0]
    can_probe = jnp.any(mask, -1)
    u = lambda k: jax.random.uniform(k, (b,))
    explore_now = u(k_on) < explore
    start = can_probe & ((explore_now & (u(k_kind) < cfg.explore_probe_share))
                         | ((greedy == STOP) & (u(k_stop) < stop_probe)))
    length = cfg.probe_burst if cfg.burst_follows else jax.random.randint(k_len, (b,), 1, cfg.probe_burst + 1)
    new = start & (burst <= 0)
    burst = jnp.where(new, length, burst)
    in_burst = (burst > 0) & can_probe
    if cfg.burst_follows:
        # A burst's first probe is always made: where driving already looks worth it is where a probe can
        # show that it is not (ground that looks passable and hides a drop).
        in_burst = in_burst & ((jnp.max(q, -1) <= 0) | new)
        cell = masked_argmax(qc, mask)
    else:
        cell = jnp.where(u(k_pick) < 0.5, masked_argmax(jax.random.uniform(k_cell, qc.shape), mask),
                         masked_argmax(qc, mask))
    drives = tuple(range(N_CONFIGS)) if not agent.learn_acting or agent.acting_configs is None else agent.acting_configs
    choices = jnp.asarray(drives + ((STOP,) if agent.stop == "learned" else ()), jnp.int32)
    random_drive = choices[jax.random.randint(k_conf, (b,), 0, choices.shape[0])]
    action = jnp.where(in_burst, FIRST_PROBE + cell, jnp.where(explore_now, random_drive, greedy))
    if cfg.track_shield:        # the networks learn under the filter they act with
        action, greedy = agent.shielded(action, obs), agent.shielded(greedy, obs)
    return action.astype(jnp.int32), jnp.where(in_burst, burst - 1, 0).astype(jnp.int32), greedy


def target_value(agent: Agent, target, next_obs, action):
    """The target networks' value [n] of env actions ``action`` [n] in o' (drive c: q_c; probe k:
    q_cells[k]; STOP: q_stop, 0 unless learned)."""
    q_t, stop_t, qc_t, _, _ = agent.values(target, next_obs)
    drive_v = jnp.take_along_axis(q_t, jnp.clip(action, 0, N_CONFIGS - 1)[:, None], 1)[:, 0]
    probe_v = jnp.take_along_axis(qc_t, jnp.clip(action - FIRST_PROBE, 0, qc_t.shape[-1] - 1)[:, None], 1)[:, 0]
    return jnp.where(action >= FIRST_PROBE, probe_v, jnp.where(action < N_CONFIGS, drive_v, stop_t))


def rule_value(agent: Agent, online, target, next_obs):
    """V(o') [n]: the target networks' value of the action the online networks' rule takes in o'."""
    q_o, g_o, qc_o, mask = agent.heads(online, next_obs)
    return target_value(agent, target, next_obs, agent.decide(q_o, g_o, qc_o, mask))


def max_value(agent: Agent, online, target, next_obs):
    """V(o') [n]: the target networks' value of the best action by the online networks among driving in a
    configuration, standing still and probing a probeable cell, without eq. 6.4's margin eps
    (``bootstrap: max``). With the rule's own choice (:func:`rule_value`) a state where the gate has not
    reached eps is valued as if the robot would never probe there, so the worth of the rest of a probe chain
    cannot flow back through it; this lets it (variants measured: docs/training.md)."""
    q_o, _, qc_o, mask = agent.heads(online, next_obs)        # relative to STOP: standing still is 0
    best_k = masked_argmax(qc_o, mask)
    probe_o = jnp.where(jnp.any(mask, -1), jnp.take_along_axis(qc_o, best_k[:, None], 1)[:, 0], -jnp.inf)
    drive_o = jnp.max(q_o, -1)
    action = jnp.where((probe_o > drive_o) & (probe_o > 0), FIRST_PROBE + best_k,
                       jnp.where(drive_o > 0, jnp.argmax(q_o, -1), STOP))
    return target_value(agent, target, next_obs, action)


def no_probe_target_value(agent: Agent, online, target, next_obs, stop_cap=None):
    """V(o') [n] without probing (D(o') of :func:`jaxtrav.agents.qat.no_probe_value`, double-Q): the target
    networks' value of the best of standing still and driving in a configuration, picked by the online
    networks (``stop_target: no_probe``). A STOP trained on it is the value of deciding on what the robot
    sees now, which is what the gate compares probing with. ``stop_cap`` [n] (``cap_waiting``): standing
    on is valued min(q_stop(o'), stop_cap), and the better of that and the online networks' best drive
    is taken."""
    q_o, _, _, _ = agent.heads(online, next_obs)        # relative to STOP: standing still is 0
    if stop_cap is None:
        action = jnp.where(jnp.max(q_o, -1) > 0, jnp.argmax(q_o, -1), STOP)
        return target_value(agent, target, next_obs, action)
    q_t, stop_t, _, _, _ = agent.values(target, next_obs)
    drive = jnp.take_along_axis(q_t, jnp.argmax(q_o, -1)[:, None], 1)[:, 0]
    return jnp.maximum(drive, jnp.minimum(stop_t, stop_cap))


def td_loss(agent: Agent, params, target, batch: dict, bootstrap: str = "rule", huber_delta: float = 1.0,
            stop_target: str = "policy", cap_waiting: bool = False, action_gap: float = 0.0):
    """Huber TD losses (quadratic within ``huber_delta``) of the three heads on a minibatch; returns (loss, aux
    metrics)."""
    obs, a, r = batch["obs"], batch["action"], batch["reward"]
    value = max_value if bootstrap == "max" else rule_value
    y = r + batch["discount"] * jax.lax.stop_gradient(value(agent, params, target, batch["next_obs"]))
    # Standing for good from o' pays r every decision (a STOP row's target is one step): r / (1 - discount).
    forever = r / jnp.maximum(1.0 - batch["discount"], 1e-6) if cap_waiting else None
    y_stop = y if stop_target == "policy" else r + batch["discount"] * jax.lax.stop_gradient(
        no_probe_target_value(agent, params, target, batch["next_obs"], forever))
    y_drive = y
    if action_gap > 0:
        q_t, stop_t = jax.lax.stop_gradient(agent.values(target, obs)[:2])
        d_t = jnp.maximum(stop_t, jnp.max(q_t, -1))                   # D(o) by the target networks
        q_t_a = jnp.take_along_axis(q_t, jnp.clip(a, 0, N_CONFIGS - 1)[:, None], 1)[:, 0]
        y_drive = y - action_gap * (d_t - q_t_a)
        y_stop = y_stop - action_gap * (d_t - stop_t)
    q, q_head, qc, g_head, mask = agent.values(params, obs, raw_stop=True)
    q_stop = agent.bound_stop(q, q_head)                               # what the rule and the gate read
    g = agent.relative(q, q_stop, qc, g_head, mask)[1]                 # the gate the rule reads (for the log)
    is_drive = (a < N_CONFIGS).astype(jnp.float32)
    is_probe = (a >= FIRST_PROBE).astype(jnp.float32)
    is_stop = (a == STOP).astype(jnp.float32)
    q_a = jnp.take_along_axis(q, jnp.clip(a, 0, N_CONFIGS - 1)[:, None], 1)[:, 0]
    qc_a = jnp.take_along_axis(qc, jnp.clip(a - FIRST_PROBE, 0, qc.shape[-1] - 1)[:, None], 1)[:, 0]
    gate_target = y - jax.lax.stop_gradient(jnp.maximum(q_stop, jnp.max(q, -1)))   # y - D(o)
    n_drive, n_probe = jnp.maximum(is_drive.sum(), 1.0), jnp.maximum(is_probe.sum(), 1.0)
    huber = lambda pred, tgt: optax.huber_loss(pred, tgt, delta=huber_delta)
    l_drive = jnp.sum(huber(q_a, y_drive) * is_drive) / n_drive
    l_probe = jnp.sum(huber(qc_a, y) * is_probe) / n_probe
    # A derived gate has no parameters of its own: it is trained through q_configs and q_cells.
    l_gate = jnp.where(agent.gate == "derived", 0.0, jnp.sum(huber(g_head, gate_target) * is_probe) / n_probe)
    l_stop = jnp.sum(huber(q_head, y_stop) * is_stop) / jnp.maximum(is_stop.sum(), 1.0) if agent.stop == "learned" else 0.0
    loss = l_drive + l_probe + l_gate + l_stop
    return loss, {"loss/drive": l_drive, "loss/probe": l_probe, "loss/gate": l_gate, "loss/stop": l_stop,
                  "q/max_config": jnp.mean(jnp.max(q, -1)), "q/gate": jnp.mean(g), "q/stop": jnp.mean(q_stop)}


def sample_batch(buf: Buffer, idx: jax.Array, num_envs: int, max_chain: int, through_stops: bool = False,
                 drive_steps: int = 1) -> dict:
    """Minibatch at buffer rows idx [n]. A STOP keeps its one-step target. A probe's target runs
    through the probes the same env made right after it (at most ``max_chain`` transitions, not past the
    episode's end): reward = the discounted sum over that chain, next_obs = where the chain ended, discount =
    gamma^length (0 if it ended in a terminal state). A single probe rarely makes driving safe; the worth
    of probing shows only at the end of a chain, and a one-step target bootstraps on the rule's choice after
    one probe, which undervalues a chain wherever the gate is still below eps (it helps on average; it does
    not make the gate stable: docs/training.md).

    The entry for the same env one iteration later is ``num_envs`` rows on (the ring is written in blocks
    of num_envs); ``step`` tells whether it is that one or has been overwritten. ``through_stops``: the chain
    also runs through STOPs (waiting between probes) and ends at the first drive. A drive's target runs
    through the next ``drive_steps - 1`` transitions of its env whatever their actions (n-step returns, not
    past the episode's end); ``unsafe`` is then the discounted sum of the chain's unsafe flags, so that the
    Lagrange multiplier prices each of them as the reward would."""
    n = buf.obs.shape[0]
    a0 = buf.action[idx]
    reward, scale, last = buf.reward[idx], buf.discount[idx], idx
    unsafe = None if buf.unsafe is None else buf.unsafe[idx]
    limit = jnp.where(a0 >= FIRST_PROBE, max_chain, jnp.where(a0 < N_CONFIGS, drive_steps, 1))
    going = (limit > 1) & ~buf.done[idx]
    for i in range(max(max_chain, drive_steps) - 1):      # static and short: a loop over index arithmetic
        nxt = (last + num_envs) % n
        follows = jnp.where(a0 < N_CONFIGS, True,
                            (buf.action[nxt] >= FIRST_PROBE) | (through_stops & (buf.action[nxt] == STOP)))
        take = going & (buf.step[nxt] == buf.step[last] + 1) & follows
        reward = jnp.where(take, reward + scale * buf.reward[nxt], reward)
        if unsafe is not None:
            unsafe = jnp.where(take, unsafe + scale * buf.unsafe[nxt], unsafe)
        scale = jnp.where(take, scale * buf.discount[nxt], scale)
        last = jnp.where(take, nxt, last)
        going = take & ~buf.done[nxt] & (i + 2 < limit)   # a chain still going holds i + 2 transitions
    out = {"obs": buf.obs[idx], "action": a0, "reward": reward, "next_obs": buf.next_obs[last],
           "discount": scale}
    if unsafe is not None:
        out["unsafe"] = unsafe
    return out


def minibatch_rows(buf: Buffer, key: jax.Array, batch_size: int, probe_share: float) -> jax.Array:
    """Buffer rows [batch_size] of a minibatch: uniform over what the buffer holds, except that the last
    round(probe_share * batch_size) are drawn uniformly among its probe transitions (uniform rows while it
    holds none). Without the share, one uniform draw from ``key``."""
    n = jnp.maximum(buf.size, 1)
    n_probe = int(round(probe_share * batch_size))
    if n_probe == 0:
        return jax.random.randint(key, (batch_size,), 0, n)
    k_uni, k_probe = jax.random.split(key)
    uni = jax.random.randint(k_uni, (batch_size,), 0, n)
    held = jnp.arange(buf.action.shape[0]) < buf.size
    count = jnp.cumsum((buf.action >= FIRST_PROBE) & held)          # probes at or before each row
    r = jax.random.randint(k_probe, (n_probe,), 0, jnp.maximum(count[-1], 1))
    probe_rows = jnp.searchsorted(count, r, side="right")           # the (r+1)-th probe's row
    return jnp.concatenate([uni[:batch_size - n_probe], jnp.where(count[-1] > 0, probe_rows, uni[batch_size - n_probe:])])


def make_train(env, agent: Agent, cfg: AgentConfig):
    """Returns ``(init(key) -> TrainState, run(TrainState, n_iters) -> (TrainState, metrics [n_iters]))``,
    both pure and jittable; ``run`` is one ``lax.scan`` over iterations (vmap both over seeds for sweeps).
    ``env`` is a TraverseEnv; batching and auto-reset come from AutoReset."""
    venv = AutoReset(env, cfg.num_envs)
    opt = make_optimizer(cfg)
    unsafe_weight = env.cfg.env.reward.unsafe     # the env's fixed cost, inside its reward
    n_obs = env.observation_size
    b = cfg.num_envs

    def init(key: jax.Array) -> TrainState:
        k_net, k_env, k_next = jax.random.split(key, 3)
        params = agent.init(k_net, n_obs)
        zeros = lambda *s, dt=jnp.float32: jnp.zeros(s, dt)
        buf = Buffer(obs=zeros(cfg.buffer_size, n_obs), action=zeros(cfg.buffer_size, dt=jnp.int32),
                     reward=zeros(cfg.buffer_size), next_obs=zeros(cfg.buffer_size, n_obs),
                     discount=zeros(cfg.buffer_size), done=zeros(cfg.buffer_size, dt=jnp.bool_),
                     step=jnp.full(cfg.buffer_size, -1, jnp.int32), ptr=jnp.zeros((), jnp.int32),
                     size=jnp.zeros((), jnp.int32),
                     unsafe=zeros(cfg.buffer_size) if cfg.unsafe_lagrangian else None)
        return TrainState(params=params, target=params, opt_state=opt.init(params), env_state=venv.reset(k_env),
                          buffer=buf, ep_return=zeros(b), burst=zeros(b, dt=jnp.int32), iteration=jnp.zeros((), jnp.int32), key=k_next,
                          lagrange=jnp.float32(cfg.lagrange_init) if cfg.unsafe_lagrangian else None)

    def gradient_step(carry, key):
        params, target, opt_state, buf, lagrange = carry
        idx = minibatch_rows(buf, key, cfg.batch_size, cfg.probe_share)
        batch = sample_batch(buf, idx, b, 1 if cfg.chain_targets == "none" else cfg.chain_max,
                             through_stops=cfg.chain_targets == "probes+stops", drive_steps=cfg.drive_steps)
        if cfg.unsafe_lagrangian:         # the multiplier's cost instead of the env's fixed one
            batch = dict(batch, reward=batch["reward"] + (unsafe_weight - lagrange) * batch.pop("unsafe"))
        loss_of = lambda p: td_loss(agent, p, target, batch, bootstrap=cfg.bootstrap, huber_delta=cfg.huber_delta,
                                    stop_target=cfg.stop_target, cap_waiting=cfg.cap_waiting,
                                    action_gap=cfg.action_gap)
        (loss, aux), grads = jax.value_and_grad(loss_of, has_aux=True)(params)
        updates, opt_state = opt.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        target = optax.incremental_update(params, target, cfg.target_tau)
        return (params, target, opt_state, buf, lagrange), dict(aux, loss=loss)

    def iteration(ts: TrainState, _):
        key, k_act, k_upd = jax.random.split(ts.key, 3)
        explore = explore_rate(cfg, ts.iteration)
        st = ts.env_state
        stop_probe = stop_probe_rate(cfg, ts.iteration)
        action, burst, greedy_action = behaviour_action(agent, cfg, ts.params, st.obs, ts.burst, k_act, explore,
                                                        stop_probe)
        greedy = action == greedy_action    # which decisions the rule would have taken anyway
        nxt = venv.step(st, action)
        m = nxt.metrics
        done = nxt.done > 0
        # The time limit and divergence cut an episode short without making its last state worthless.
        truncated = (m["timeout"] > 0) | (m["diverged"] > 0)
        discount = jnp.where(done & ~truncated, 0.0, cfg.gamma)

        buf = ts.buffer
        pos = (buf.ptr + jnp.arange(b)) % cfg.buffer_size
        buf = buf.replace(obs=buf.obs.at[pos].set(st.obs), action=buf.action.at[pos].set(action),
                          reward=buf.reward.at[pos].set(nxt.reward),
                          next_obs=buf.next_obs.at[pos].set(nxt.info["terminal_obs"]),
                          discount=buf.discount.at[pos].set(discount), done=buf.done.at[pos].set(done),
                          step=buf.step.at[pos].set(ts.iteration),
                          ptr=(buf.ptr + b) % cfg.buffer_size, size=jnp.minimum(buf.size + b, cfg.buffer_size))
        lagrange = ts.lagrange
        if cfg.unsafe_lagrangian:
            buf = buf.replace(unsafe=buf.unsafe.at[pos].set(m["unsafe"]))
            g = greedy.astype(jnp.float32)
            rate = jnp.sum(m["unsafe"] * g) / jnp.maximum(jnp.sum(g), 1.0)
            lagrange = jnp.clip(lagrange + cfg.lagrange_lr * (rate - cfg.unsafe_target), 0.0, cfg.lagrange_max)

        def learn(args):
            return jax.lax.scan(gradient_step, args, jax.random.split(k_upd, cfg.updates_per_iter))
        ready = buf.size >= cfg.learning_starts
        carry = (ts.params, ts.target, ts.opt_state, buf, lagrange)
        zero_aux = {k: jnp.zeros(cfg.updates_per_iter) for k in
                    ("loss/drive", "loss/probe", "loss/gate", "loss/stop", "q/max_config", "q/gate", "q/stop", "loss")}
        (params, target, opt_state, buf, _), aux = jax.lax.cond(ready, learn, lambda args: (args, zero_aux), carry)

        ep_return = ts.ep_return + nxt.reward
        f = done.astype(jnp.float32)
        out = {"episodes": f.sum(), "return_sum": jnp.sum(ep_return * f), "success": jnp.sum(m["success"]),
               "unsafe": jnp.sum(m["unsafe"]), "probes": jnp.sum(m["probes"]), "flipped": jnp.sum(m["flipped"]),
               "fell": jnp.sum(m["fell"]), "diverged": jnp.sum(m["diverged"]), "explore": explore,
               "stop_probe": stop_probe,
               "updates": jnp.where(ready, cfg.updates_per_iter, 0)}
        if cfg.unsafe_lagrangian:
            out["lagrange"] = lagrange
        out.update({k: v.mean() for k, v in aux.items()})
        ts = TrainState(params=params, target=target, opt_state=opt_state, env_state=nxt, buffer=buf,
                        ep_return=jnp.where(done, 0.0, ep_return), burst=jnp.where(done, 0, burst), iteration=ts.iteration + 1, key=key,
                        lagrange=lagrange)
        return ts, out

    def run(ts: TrainState, n_iters: int):
        return jax.lax.scan(iteration, ts, None, length=n_iters)

    return init, run
