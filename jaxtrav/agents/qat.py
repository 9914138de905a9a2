"""The learned adaptive-traversability policy: Q_AT with a NaN-gating head, a probe network, and the
thesis's decision rule (eq. 6.4) over them.

Networks (flax linen), both on the env's NaN-free observation ``obs`` [..., 243] (DEM heights with unknown
cells at 0, the known mask, probe-failed flags of the arm cells, proprioception; see
:mod:`jaxtrav.sensing.observation`), i.e. only what the robot senses:

- ``QAT(obs) -> (q_configs [..., 4], gate [...], q_stop [...])``. ``q_configs[c]`` is the expected discounted
  return of driving on for one decision in configuration c (I, V, L, U) and then following the policy;
  ``q_stop`` that of standing still for one decision (``Agent.stop``: ``"zero"``, fixed at 0, as if standing
  earned nothing and changed nothing; ``"learned"``, an output of its own trained on the STOP transitions, because
  standing is not safe everywhere: a robot whose flippers are over a pit's edge topples standing still, and
  on passable ground standing delays the goal). ``gate`` is the NaN value in the thesis's meaning and units
  of return: the *advantage of probing first*, ``gate(o) = Q(o, probe with the probe policy) - D(o)`` with
  ``D(o) = max(q_stop(o), max_c q_configs(o, c))`` the value of the best decision without probing. It is high
  when the terrain ahead is too unknown to decide, negative when it is known (a probe then costs time and its
  penalty and reveals nothing).
- ``ProbeNet(obs) -> q_cells [..., 25]``: the return of probing arm cell k (lines 11..15 x 5, line-major)
  now; the probe policy is its argmax over the *probeable* cells (unknown and not already failed).

Two ways to get the gate (``Agent.gate``): ``"head"``, QAT's own output regressed onto the advantage of a
probe on the probe rows of the minibatch; ``"derived"``, computed from the other heads,
``gate(o) = max over probeable k of q_cells(o, k) - D(o)``, so it always agrees with the values it gates and
is trained wherever they are (QAT's gate output is then unused). Where no cell is probeable the derived
gate is taken over all cells (finite; the rule never probes there).

``Agent.heads`` returns every value relative to standing still (``q - q_stop``), so that the rule below, the
gate, the distilled student and the exported policy read the same three outputs either way; the TD targets
use the values themselves (``Agent.values``).

The rule (eq. 6.4, ``eps`` in return units, ``jaxtrav.config.EPS`` by default; values relative to STOP):
    probe (cell argmax_k q_cells)     if gate >= eps and some arm cell is probeable,
    drive on in c* = argmax_c q_c      elif q_c* > 0,
    STOP                               otherwise.

With ``Agent.veto_drop`` set (m), the policy's rule is followed by the hazard veto (:func:`veto_drives`): a
drive while the arm's reach holds a failed probe or a known cell more than ``veto_drop`` below the tracks
becomes STOP. It is a hand-written safety filter on the learned rule, not learned (the TD targets use the
rule without it); it can only stop, and only at hazards already sensed.

With ``Agent.v_veto_drop`` or ``Agent.v_veto_rise`` set (m), the V veto takes configuration V out of the
rule's choice while a known cell from under the body centre to the arm's reach lies more than
``v_veto_drop`` below the tracks or more than ``v_veto_rise`` above them (:meth:`ObsSpec.known_step_ahead`):
the rule drives in the best of I, L and U there, or stops if none is worth it. V (flippers folded up, for flat
ground) is the configuration that fails first on a step: down it flips from 0.30 m, up from 0.14 m (``python
-m jaxtrav.bench steps``; I, L and U descend 0.34 m and climb 0.23 m). Hand-written and acting-only like the
hazard veto; it never adds a drive.

With ``Agent.stall_speed`` set, the stall rule takes the configuration being driven out of the rule's choice
while the robot is stalled on sensed ground (:meth:`ObsSpec.stalled`: the last decision's speed under
``stall_speed`` times the commanded one, a main track's current above ``stall_current``, in the observation's
units, and every arm cell known): the rule drives in the best other configuration, or stops; with
``Agent.stall_escape`` set (an index), in that configuration, unless it is the one stalled in
(:func:`stall_escape_to`: the decision to drive or stop is unchanged). With ``Agent.stall_hold`` set too (a speed
fraction), the escape holds (:func:`stall_hold_to`): while the robot is in the escape configuration, every arm cell
known and the last decision's speed under ``stall_hold`` times the commanded one, a drive goes in it, the decision to
drive or stop being the one the rule makes with it choosable (even where the stall rule left it out). The networks were
never taught to: training's terrain and dynamics rarely stall a configuration that another one gets past (a step
up under weak servos, a pallet, stairs, rubble rougher than training's). Hand-written and acting-only like the
V veto, applied with it; it never adds a drive, and off hidden ground only.

With ``Agent.acting_configs`` set (indices), the rule chooses among those configurations only
(:func:`only_configs`, applied before the V veto and the stall rule). The default configs leave V out: under
dynamics outside the training ranges V flips on ground where I, L and U, fixed or switched at random every
decision, never do. Acting-only: the networks keep valuing all four, and the gate's no-probe value D(o) reads
them all, as it does where the V veto or the stall rule takes a configuration out.

With ``Agent.contact`` set, the hazard veto and the V veto measure heights from the robot's lowest contact
instead of the tracks' plane (:meth:`Agent.lift`, :class:`jaxtrav.robot.mjcf.LowestContact`): in U the flippers
hold the tracks 0.139 m above the ground, so a cell 0.45 m below the tracks is only a 0.31 m drop from where the
robot stands, which U descends.
"""
from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxtrav.config import CONFIG_NAMES, EPS, SensingConfig
from jaxtrav.sensing.observation import ObsSpec, known_hazard
from jaxtrav.env.traverse import FIRST_PROBE, N_CONFIGS, STOP
from jaxtrav.robot.mjcf import LowestContact



class MLP(nn.Module):
    hidden: tuple
    out: int

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            # LayerNorm keeps TD bootstrapping stable (PQN, Gallici et al. 2024) at high replay ratios.
            x = nn.relu(nn.LayerNorm()(nn.Dense(h)(x)))
        return nn.Dense(self.out)(x)


class QAT(nn.Module):
    """obs [..., n_obs] -> (q_configs [..., 4], gate [...], q_stop [...]); ``q_stop`` is a learned output with
    ``stop_head`` and 0 without."""
    hidden: tuple = (256, 256)
    stop_head: bool = False

    @nn.compact
    def __call__(self, obs):
        out = MLP(self.hidden, N_CONFIGS + 1 + int(self.stop_head))(obs)
        q_stop = out[..., N_CONFIGS + 1] if self.stop_head else jnp.zeros(out.shape[:-1], out.dtype)
        return out[..., :N_CONFIGS], out[..., N_CONFIGS], q_stop


class ProbeNet(nn.Module):
    """obs [..., n_obs] -> q_cells [..., n_arm]."""
    n_arm: int
    hidden: tuple = (128, 128)

    @nn.compact
    def __call__(self, obs):
        return MLP(self.hidden, self.n_arm)(obs)


def masked_argmax(values: jax.Array, mask: jax.Array) -> jax.Array:
    """argmax over the last axis among ``mask`` entries (0 when none is allowed)."""
    return jnp.argmax(jnp.where(mask, values, -jnp.inf), axis=-1)


def no_probe_value(q_configs: jax.Array) -> jax.Array:
    """D(o) [...] relative to standing still: the value of the best decision without probing, driving in the
    best configuration or standing still (0)."""
    return jnp.maximum(jnp.max(q_configs, axis=-1), 0.0)


def derived_gate(q_configs, q_cells, mask) -> jax.Array:
    """gate [...] = max_k q_cells over the probeable cells (all cells where none is) - D(o)."""
    any_ok = jnp.any(mask, axis=-1, keepdims=True)
    best = jnp.max(jnp.where(mask | ~any_ok, q_cells, -jnp.inf), axis=-1)
    return best - no_probe_value(q_configs)


def decide(q_configs, gate, q_cells, mask, eps: float = EPS) -> jax.Array:
    """The rule (module docstring). q_configs [..., 4], gate [...], q_cells [..., n_arm], mask [..., n_arm]
    -> env action [...] int32 (0..3 drive, STOP, FIRST_PROBE + k)."""
    can_probe = jnp.any(mask, axis=-1)
    probe = (gate >= eps) & can_probe
    best = jnp.argmax(q_configs, axis=-1)
    drive = jnp.max(q_configs, axis=-1) > 0
    act = jnp.where(probe, FIRST_PROBE + masked_argmax(q_cells, mask), jnp.where(drive, best, STOP))
    return act.astype(jnp.int32)


V_CONFIG = CONFIG_NAMES.index("V")


def without_v(q_configs: jax.Array, deep: jax.Array) -> jax.Array:
    """The V veto on the rule's input: q_configs [..., 4] with V's value at -inf where ``deep`` [...], so
    that the rule drives in the best other configuration or stops."""
    q_configs = jnp.asarray(q_configs)
    return q_configs.at[..., V_CONFIG].set(jnp.where(deep, -jnp.inf, q_configs[..., V_CONFIG]))


def without_stalled(q_configs: jax.Array, stalled: jax.Array, config_onehot: jax.Array) -> jax.Array:
    """The stall rule on the rule's input: q_configs [..., 4] with the value of the configuration being
    driven (config_onehot [..., 4]) at -inf where ``stalled`` [...], so that the rule drives in the best other
    configuration or stops."""
    return jnp.where(jnp.asarray(stalled)[..., None] & (config_onehot > 0.5), -jnp.inf, q_configs)


def stall_escape_to(q_configs: jax.Array, stalled: jax.Array, config_onehot: jax.Array, escape: int) -> jax.Array:
    """The stall rule's escape on its output: q_configs [..., 4] (the stalled configuration already out) with
    configuration ``escape`` (an index into CONFIG_NAMES) at the best value among them and the others at -inf,
    where ``stalled`` [...], the robot is not in ``escape`` (config_onehot [..., 4]) and ``escape`` is choosable
    (finite): the rule's decision to drive or stop is the same, and a drive goes in ``escape``."""
    q_configs = jnp.asarray(q_configs)
    go = jnp.asarray(stalled) & (config_onehot[..., escape] <= 0.5) & jnp.isfinite(q_configs[..., escape])
    only = jnp.where(jnp.arange(q_configs.shape[-1]) == escape, jnp.max(q_configs, axis=-1, keepdims=True), -jnp.inf)
    return jnp.where(go[..., None], only, q_configs)


def stall_held(q_own: jax.Array, config_onehot: jax.Array, known_arm: jax.Array, v_real: jax.Array,
               v_cmd: jax.Array, escape: int, hold: float) -> jax.Array:
    """[...] bool: the stall escape's hold applies (:func:`stall_hold_to`): the robot is in ``escape``
    (config_onehot [..., 4]), every arm cell is known (known_arm [..., n_arm] bool), the last decision's speed v_real
    [...] (m/s) is under ``hold`` times the commanded v_cmd [...], and ``escape`` was choosable before the stall rule
    (finite in q_own [..., 4]: the hold never brings back what a veto took out)."""
    return ((jnp.asarray(config_onehot)[..., escape] > 0.5) & jnp.all(known_arm, axis=-1)
            & (jnp.asarray(v_real) < hold * jnp.asarray(v_cmd)) & jnp.isfinite(jnp.asarray(q_own)[..., escape]))


def stall_hold_to(q_configs: jax.Array, q_own: jax.Array, held: jax.Array, escape: int) -> jax.Array:
    """The stall escape's hold on the stall rule's output: q_configs [..., 4] (after :func:`without_stalled` and
    :func:`stall_escape_to`) with configuration ``escape`` (an index into CONFIG_NAMES) at the best of their values
    and its own value in q_own [..., 4] (the values the stall rule started from) and the others at -inf, where
    ``held`` [...] (:func:`stall_held`): a drive goes in ``escape``, and the decision to drive or stop is the one the
    rule makes with ``escape`` choosable, even where the stall rule left it out."""
    q_configs = jnp.asarray(q_configs)
    best = jnp.maximum(jnp.max(q_configs, axis=-1, keepdims=True), jnp.asarray(q_own)[..., escape:escape + 1])
    only = jnp.where(jnp.arange(q_configs.shape[-1]) == escape, best, -jnp.inf)
    return jnp.where(jnp.asarray(held)[..., None], only, q_configs)


def check_hold(hold, escape, stall_speed) -> None:
    """ValueError unless ``hold`` (an Agent's or Student's ``stall_hold``) is None, or a fraction of the commanded
    speed in (0, 1] with a stall escape (``escape`` set) under a stall rule (``stall_speed`` set), as policy.json's
    rule.stall.hold must be."""
    number = isinstance(hold, (int, float)) and not isinstance(hold, bool)
    if hold is not None and not (number and 0 < hold <= 1 and escape is not None and stall_speed is not None):
        raise ValueError(f"stall_hold must be a fraction of the commanded speed in (0, 1], with the stall rule "
                         f"(stall_speed) and its escape (stall_escape), got {hold!r} with stall_escape {escape!r} "
                         f"and stall_speed {stall_speed!r}")


def check_escape(escape, acting_configs: tuple | None, stall_speed) -> None:
    """ValueError unless ``escape`` (an Agent's or Student's ``stall_escape``) is None, or a configuration index
    among ``acting_configs`` (None: all) under a stall rule (``stall_speed`` set), as policy.json's
    rule.stall.escape must be."""
    a = acting_configs
    if escape is not None and not (type(escape) is int and 0 <= escape < N_CONFIGS and (a is None or escape in a)
                                   and stall_speed is not None):
        raise ValueError(f"stall_escape must be a configuration index below {N_CONFIGS} among acting_configs "
                         f"{a!r}, with the stall rule (stall_speed), got {escape!r}")


def acting_mask(configs: tuple | None) -> jax.Array:
    """[4] bool: True for the configurations in ``configs`` (indices into CONFIG_NAMES; None: all four)."""
    return jnp.asarray([configs is None or c in configs for c in range(N_CONFIGS)])


def only_configs(q_configs: jax.Array, configs: tuple) -> jax.Array:
    """The acting configurations on the rule's input: q_configs [..., 4] with every configuration not in
    ``configs`` (indices into CONFIG_NAMES) at -inf, so that the rule drives in the best of ``configs`` or stops."""
    return jnp.where(acting_mask(configs), q_configs, -jnp.inf)


def veto_drives(action: jax.Array, hazard: jax.Array) -> jax.Array:
    """The hazard veto, a filter on any rule's action [...]: a drive (0..3) becomes STOP where ``hazard``
    [...]; probes and STOP pass. Safe by construction against hazards already sensed, blind to unknown ones."""
    return jnp.where((action < N_CONFIGS) & hazard, STOP, action).astype(jnp.int32)


def shield_drives(action: jax.Array, blind: jax.Array, cell: jax.Array) -> jax.Array:
    """The track shield, a filter on any rule's action [...] after the veto: a drive (0..3) becomes PROBE(cell)
    where ``blind`` [...] (the ground right ahead of a track is unknown: :meth:`ObsSpec.blind_ahead`, which
    gives ``cell``); probes and STOP pass. It bounds how far the robot drives blind, not where the gate probes."""
    return jnp.where((action < N_CONFIGS) & blind, FIRST_PROBE + cell, action).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class Agent:
    """The two networks and the rule; ``params = {"qat": ..., "probe": ...}``."""
    layout: ObsSpec
    qat: QAT
    probe: ProbeNet
    eps: float = EPS
    gate: str = "head"          # "head" (QAT's gate output) or "derived" (from q_configs and q_cells)
    # (stand cost per STOP decision, gamma), or None: a learned STOP is read as at most what standing in an
    # unchanging state is worth by the same heads (:meth:`bound_stop`); the head itself is trained unbounded.
    stop_bound: tuple | None = None
    veto_drop: float | None = None   # m: the hazard veto's drop (module docstring), or None: no veto
    shield: bool = False             # the track shield after the veto (:func:`shield_drives`)
    shield_line: int | None = None   # the shield window's first DEM line (1-based; None: the arm's first)
    shield_probe: str = "nearest"    # which window cell of a blind track the shield probes (SHIELD_PROBES)
    v_veto_drop: float | None = None  # m: the V veto's drop (module docstring), or None: none that way
    v_veto_rise: float | None = None  # m: the V veto's rise, or None: none that way
    stall_speed: float | None = None  # the stall rule's speed fraction (module docstring), or None: no stall rule
    stall_current: float | None = None  # the stall rule's main-track current, in the observation's units
    acting_configs: tuple | None = None  # indices into CONFIG_NAMES the acting rule chooses among, or None: all
    contact: LowestContact | None = None  # the vetoes' heights from the lowest contact (:meth:`lift`), or None:
                                          # from the tracks' plane
    learn_acting: bool = False  # the values themselves read only acting_configs (:meth:`values`): training's
                                # rule and targets choose among them too
    stall_escape: int | None = None  # the configuration (index) a stall drives, or None: the best other one
    shield_fast: float | None = None  # m/s: with the shield, the commanded speed above which its fast window
                                      # applies (ObsSpec.blind_ahead), or None: never
    shield_columns: tuple | None = None  # the DEM columns (0-based) the shield reads, or None: the track columns
    shield_fast_columns: tuple | None = None  # the DEM columns its fast window reads, or None: shield_columns
    stall_hold: float | None = None  # the speed fraction under which a drive in the escape holds (stall_hold_to),
                                     # or None: no hold

    def __post_init__(self):
        if self.stall_speed is not None and self.stall_current is None:
            raise ValueError("the stall rule (stall_speed) needs its main-track current (stall_current)")
        check_escape(self.stall_escape, self.acting_configs, self.stall_speed)
        check_hold(self.stall_hold, self.stall_escape, self.stall_speed)

    @staticmethod
    def make(sensing: SensingConfig, qat_hidden=(256, 256), probe_hidden=(128, 128), eps: float = EPS,
             gate: str = "head", stop: str = "zero", stop_bound: tuple | None = None,
             veto_drop: float | None = None, shield: bool = False, shield_line: int | None = None,
             shield_probe: str = "nearest", v_veto_drop: float | None = None,
             v_veto_rise: float | None = None, stall_speed: float | None = None,
             stall_current: float | None = None, acting_configs: tuple | None = None,
             contact: LowestContact | None = None, learn_acting: bool = False,
             stall_escape: int | None = None, shield_fast: float | None = None,
             shield_columns: tuple | None = None, shield_fast_columns: tuple | None = None,
             stall_hold: float | None = None) -> Agent:
        lay = ObsSpec.of(sensing)
        return Agent(lay, QAT(tuple(qat_hidden), stop_head=stop == "learned"), ProbeNet(lay.n_arm, tuple(probe_hidden)),
                     eps, gate, stop_bound, veto_drop, shield, shield_line, shield_probe, v_veto_drop,
                     v_veto_rise, stall_speed, stall_current, acting_configs, contact, learn_acting, stall_escape,
                     shield_fast, shield_columns, shield_fast_columns, stall_hold)

    @property
    def stop(self) -> str:
        """"zero" (standing still is worth 0) or "learned" (QAT's STOP value)."""
        return "learned" if self.qat.stop_head else "zero"

    def init(self, key: jax.Array, n_obs: int) -> dict:
        k1, k2 = jax.random.split(key)
        x = jnp.zeros((1, n_obs), jnp.float32)
        return {"qat": self.qat.init(k1, x), "probe": self.probe.init(k2, x)}

    def values(self, params: dict, obs: jax.Array, raw_stop: bool = False):
        """The learned action values in return units: obs [..., n_obs] -> (q_configs [..., 4], q_stop [...],
        q_cells [..., n_arm], gate head [...], mask [..., n_arm]). What the TD targets use. ``q_stop`` is
        :meth:`bound_stop`'s unless ``raw_stop`` (the STOP head's own output, what its loss trains). With
        ``learn_acting`` the configurations outside ``acting_configs`` are at -inf (:meth:`restricted`)."""
        q, g, q_stop = self.qat.apply(params["qat"], obs)
        if self.learn_acting:     # no rule, target or gate of training or acting ever reads a left-out one
            q = self.restricted(q)
        if not raw_stop:
            q_stop = self.bound_stop(q, q_stop)
        return q, q_stop, self.probe.apply(params["probe"], obs), g, self.layout.probe_mask(obs)

    def bound_stop(self, q_configs: jax.Array, q_stop: jax.Array) -> jax.Array:
        """q_stop [...] read through ``stop_bound`` (unchanged without it). Where standing changes nothing,
        STOP is worth ``-stand + gamma * max(max_c q_c, -stand / (1 - gamma))`` (stand once, then drive in
        the best configuration or stand for good), below the best drive wherever that beats standing for
        good: a STOP head above it is value noise (the action gap is small), never a reason to wait. Below
        it the head stands (standing that is not harmless: flippers over a pit's edge)."""
        if self.stop_bound is None or not self.qat.stop_head:
            return q_stop
        stand, gamma = self.stop_bound
        forever = -stand / (1.0 - gamma)
        return jnp.minimum(q_stop, -stand + gamma * jnp.maximum(jnp.max(q_configs, axis=-1), forever))

    def heads(self, params: dict, obs: jax.Array):
        """obs [..., n_obs] -> (q_configs [..., 4], gate [...], q_cells [..., n_arm], mask [..., n_arm]), the
        values *relative to standing still* (q - q_stop; q_stop = 0 without a learned STOP value), so that
        the rule, the gate, the student and the exported policy read them the same way either way."""
        return self.relative(*self.values(params, obs))

    def relative(self, q, q_stop, qc, g, mask):
        """:meth:`values`' outputs -> :meth:`heads`' (for a caller that needs both from one forward pass)."""
        q, qc = q - q_stop[..., None], qc - q_stop[..., None]
        if self.gate == "derived":
            g = derived_gate(q, qc, mask)
        return q, g, qc, mask

    def decide(self, q_configs, gate, q_cells, mask) -> jax.Array:
        """The rule alone (no veto): what the TD targets and the behaviour policy follow."""
        return decide(q_configs, gate, q_cells, mask, self.eps)

    def lift(self, obs: jax.Array) -> jax.Array:
        """[...] m >= 0 added to obs [..., n_obs]'s known heights before the vetoes read them: the lowest
        contact's depth below the tracks' plane from the flipper angles (:class:`LowestContact`) with ``contact``,
        else 0 (the tracks' plane)."""
        if self.contact is None:
            return jnp.zeros(obs.shape[:-1], jnp.float32)
        return self.contact.depth(self.layout.flipper_angles(obs))

    def hazard(self, obs: jax.Array, drop: float) -> jax.Array:
        """[...] bool: :func:`known_hazard` of obs [..., n_obs], its heights raised by :meth:`lift`."""
        return self.layout.known_hazard(obs, drop, self.lift(obs))

    def choosable(self, q_configs: jax.Array, obs: jax.Array) -> jax.Array:
        """q_configs [..., 4] the acting rule chooses among: only ``acting_configs`` when set
        (:func:`only_configs`), through the V veto when ``v_veto_drop`` or ``v_veto_rise`` is set
        (:func:`without_v`) and the stall rule when ``stall_speed`` is (:func:`without_stalled`, then
        :func:`stall_escape_to` when ``stall_escape`` is set and :func:`stall_hold_to` when ``stall_hold`` is),
        else unchanged."""
        q_configs = self.without_v_veto(self.restricted(q_configs), obs)
        q = q_configs
        if self.stall_speed is not None:
            stalled, onehot = self.stalled(obs), self.layout.config_onehot(obs)
            q = without_stalled(q, stalled, onehot)
            if self.stall_escape is not None:
                q = stall_escape_to(q, stalled, onehot, self.stall_escape)
            if self.stall_hold is not None:
                q = stall_hold_to(q, q_configs, self.held(q_configs, obs), self.stall_escape)
        return q

    def held(self, q_configs: jax.Array, obs: jax.Array) -> jax.Array:
        """[...] bool: :func:`stall_held` for obs [..., n_obs], q_configs [..., 4] the values the stall rule starts
        from (after the acting restriction and the V veto); all False without a hold."""
        if self.stall_hold is None:
            return jnp.zeros(obs.shape[:-1], bool)
        return stall_held(q_configs, self.layout.config_onehot(obs), self.layout.known_arm(obs),
                          *self.layout.speeds(obs), self.stall_escape, self.stall_hold)

    def restricted(self, q_configs: jax.Array) -> jax.Array:
        """q_configs [..., 4] with only ``acting_configs`` choosable (:func:`only_configs`; unchanged without it)."""
        return q_configs if self.acting_configs is None else only_configs(q_configs, self.acting_configs)

    def without_v_veto(self, q_configs: jax.Array, obs: jax.Array) -> jax.Array:
        """q_configs [..., 4] through the V veto alone (:func:`without_v`; unchanged without its bounds)."""
        if self.v_veto_drop is None and self.v_veto_rise is None:
            return q_configs
        return without_v(q_configs, self.layout.known_step_ahead(obs, self.v_veto_drop, self.v_veto_rise,
                                                                  self.lift(obs)))

    def stalled(self, obs: jax.Array) -> jax.Array:
        """[...] bool: the stall rule's test on obs [..., n_obs] (:meth:`ObsSpec.stalled`); False without it."""
        if self.stall_speed is None:
            return jnp.zeros(obs.shape[:-1], bool)
        return self.layout.stalled(obs, self.stall_speed, self.stall_current)

    def acting(self, q_configs, gate, q_cells, mask, obs: jax.Array) -> jax.Array:
        """The acting policy's action [...] from :meth:`heads`' outputs and obs [..., n_obs]: the rule over the
        choosable configurations, then the hazard veto and the shield (:meth:`filtered`)."""
        return self.filtered(decide(self.choosable(q_configs, obs), gate, q_cells, mask, self.eps), obs)

    def filtered(self, action: jax.Array, obs: jax.Array) -> jax.Array:
        """action [...] through the hazard veto when ``veto_drop`` is set, then the track shield when
        ``shield``; else unchanged."""
        if self.veto_drop is not None:
            action = veto_drives(action, self.hazard(obs, self.veto_drop))
        return self.shielded(action, obs)

    def shielded(self, action: jax.Array, obs: jax.Array) -> jax.Array:
        """action [...] through the track shield when ``shield`` (:func:`shield_drives`), else unchanged."""
        if not self.shield:
            return action
        return shield_drives(action, *self.blind_ahead(obs))

    def blind_ahead(self, obs: jax.Array, first_line: int | None = None, probe: str | None = None):
        """The shield's (blind [...], cell [...]) on obs [..., n_obs] (:meth:`ObsSpec.blind_ahead`): its window
        from ``first_line`` (None: ``shield_line``), probing as ``probe`` says (None: ``shield_probe``), and its
        fast window above ``shield_fast`` as well; the shield on ``shield_columns``, its fast window on
        ``shield_fast_columns`` (None: the shield's)."""
        return self.layout.blind_ahead(obs, self.shield_columns,
                                       first_line=self.shield_line if first_line is None else first_line,
                                       probe=self.shield_probe if probe is None else probe,
                                       fast_speed=self.shield_fast, fast_columns=self.shield_fast_columns)

    def act(self, params: dict, obs: jax.Array, use_gate: bool = True) -> jax.Array:
        """Greedy action [...] by the rule (and the V veto, the hazard veto and the shield, if set). ``use_gate=False`` is the no-gate ablation
        (never probes)."""
        q, g, qc, m = self.heads(params, obs)
        g = g if use_gate else jnp.full_like(g, -jnp.inf)
        return self.acting(q, g, qc, m, obs)

    def policy(self, use_gate: bool = True, random_probe: bool = False):
        """An eval policy ``(params, obs [B, n], state, key) -> action [B]`` (jaxtrav.eval.rollout.ParamPolicyFn).
        ``use_gate=False`` is the no-gate ablation (never probes, drives on what it sees); ``random_probe``
        replaces the probe network by a uniform choice among the probeable cells."""
        def pol(params, obs, state, key):
            q, g, qc, m = self.heads(params, obs)
            if random_probe:
                qc = jax.random.uniform(key, qc.shape)
            if not use_gate:
                g = jnp.full_like(g, -jnp.inf)
            return self.acting(q, g, qc, m, obs)
        return pol
