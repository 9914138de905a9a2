"""The student: a small MLP on the raw sensed vector (:mod:`jaxtrav.sensing.observation`), NaN handled inside.

    x [..., n]                       raw input, NaN where the DEM is unknown
    nan  = isnan(x)
    v    = where(nan, 0, (clip(x, clip_low, clip_high) - shift) / scale)        [..., n]
    m    = float(nan[..., :n_dem])                                             [..., n_dem] (unknown-cell mask)
    z    = concat(v, m)                                                         [..., n + n_dem]
    h    = relu(z @ W_0 + b_0) ... relu(. @ W_{k-1} + b_{k-1})
    out  = h @ W_k + b_k = (q_configs [4], gate [1], q_cells [n_arm])

``clip``/``shift``/``scale`` (the normalisation, per input) are fixed constants, not trained: heights are
clipped to +-1 m like the teacher's observation; shift and scale are the mean and standard deviation of
the first DAgger round's data (known values only). The decision is the teacher's rule
(:func:`jaxtrav.agents.qat.decide`) with the same eps, and the probe mask comes from the input itself (unknown and
not failed arm cells); with ``acting_configs`` (the teacher's) the rule chooses only among those configurations, the
others left out first (:func:`jaxtrav.agents.qat.only_configs`); with ``v_veto_drop`` or ``v_veto_rise`` (the
teacher's, m) it then does not choose V while a known height from under the body centre to the arm's reach lies
below -v_veto_drop or above v_veto_rise (:func:`jaxtrav.agents.qat.without_v`); with ``stall_speed`` (the teacher's)
the stall rule then leaves out the configuration being driven while the robot is stalled on sensed ground
(:meth:`ObsSpec.input_stalled`: the input's v_real under stall_speed times its v_cmd, a main track's current above
``stall_current`` N m, every arm cell known; :func:`jaxtrav.agents.qat.without_stalled`) and, with ``stall_escape``
(the teacher's, an index), a drive it leaves goes in that configuration unless the robot is in it
(:func:`jaxtrav.agents.qat.stall_escape_to`: the decision to drive or stop unchanged), and with ``stall_hold`` (the
teacher's, a speed fraction) a drive goes there while the robot is in it, every arm cell known and the input's v_real
under stall_hold times its v_cmd, the decision to drive or stop the one with it choosable
(:func:`jaxtrav.agents.qat.stall_hold_to`); with ``veto_drop`` (the
teacher's, m) the hazard veto follows it (:func:`jaxtrav.agents.qat.veto_drives`, read from the input: a failed
flag, or a known arm height below -veto_drop); with ``shield`` (the teacher's ``agent.track_shield``) the track
shield follows that (:func:`jaxtrav.agents.qat.shield_drives`: a drive while both arm cells of a track's column in
the shield's window, from line ``shield_line`` on, are probeable becomes a probe of one of them, the nearest or the
furthest by ``shield_probe``, read from the input's probe mask; with ``shield_fast`` (the teacher's, m/s), where the
input's v_cmd is above it (:func:`jaxtrav.sensing.observation.is_fast`) the window is the arm's last lines instead
and any probeable cell of a track's column there makes it blind, the furthest probed:
:meth:`ObsSpec.input_blind_ahead`). With ``contact`` (the teacher's) the V veto and the
hazard veto read every known height raised by the lowest contact's depth below the tracks' plane, from the input's
flipper angles (:meth:`Student.lift`, :class:`jaxtrav.robot.mjcf.LowestContact`: 0.139 m in U), so that their drop
and rise are measured from the robot's lowest contact, not its main tracks. ``jaxtrav.deploy`` (numpy) and the
exported ONNX graph compute exactly this, in float32.
"""
from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrav.agents.qat import (check_escape, check_hold, decide, only_configs, shield_drives, stall_escape_to,
                                stall_held, stall_hold_to, veto_drives, without_stalled, without_v)
from jaxtrav.config import EPS
from jaxtrav.robot.mjcf import LowestContact
from jaxtrav.sensing.observation import ObsSpec, known_hazard
from jaxtrav.env.traverse import N_CONFIGS

HEIGHT_CLIP = 1.0        # m, as the teacher's observation
F32_MAX = float(np.finfo(np.float32).max)


@dataclasses.dataclass(frozen=True)
class Student:
    layout: ObsSpec
    hidden: tuple = (64, 32)
    eps: float = EPS
    veto_drop: float | None = None   # m: the hazard veto after the rule (the teacher's), or None
    shield: bool = False             # the track shield after the veto (the teacher's agent.track_shield)
    shield_line: int | None = None   # its window's first DEM line (the teacher's agent.shield_line)
    shield_probe: str = "nearest"    # which window cell it probes (the teacher's agent.shield_probe)
    v_veto_drop: float | None = None  # m: the V veto on the rule's choice (the teacher's), or None
    v_veto_rise: float | None = None  # m: its rise (the teacher's), or None
    stall_speed: float | None = None  # the stall rule's speed fraction after the V veto (the teacher's), or None
    stall_current: float | None = None  # N m (the raw input's unit): the stall rule's main-track current
    acting_configs: tuple | None = None  # indices into CONFIG_NAMES the rule chooses among (the teacher's), or
                                         # None: all
    contact: LowestContact | None = None  # the vetoes' heights from the lowest contact (the teacher's), or None:
                                          # from the tracks' plane
    stall_escape: int | None = None  # the configuration (index) a stall drives (the teacher's), or None: the best
                                     # other one
    shield_fast: float | None = None  # m/s: the commanded speed above which the shield's fast window applies (the
                                      # teacher's agent.shield_fast), or None: never
    shield_columns: tuple | None = None  # the DEM columns (0-based) the shield reads (the teacher's), or None: the
                                         # track columns
    shield_fast_columns: tuple | None = None  # the DEM columns its fast window reads (the teacher's), or None:
                                              # shield_columns
    stall_hold: float | None = None  # the speed fraction under which a drive in the escape holds (the teacher's), or
                                     # None: no hold

    def __post_init__(self):
        if self.stall_speed is not None and self.stall_current is None:
            raise ValueError("the stall rule (stall_speed) needs its main-track current (stall_current)")
        a = self.acting_configs
        if a is not None and not (isinstance(a, tuple) and a and all(type(c) is int and 0 <= c < N_CONFIGS for c in a)
                                  and len(set(a)) == len(a)):
            raise ValueError(f"acting_configs must be distinct configuration indices below {N_CONFIGS}, at least "
                             f"one, got {a!r}")
        check_escape(self.stall_escape, a, self.stall_speed)
        check_hold(self.stall_hold, self.stall_escape, self.stall_speed)
        f = self.shield_fast
        if f is not None and not (self.shield and isinstance(f, (int, float)) and not isinstance(f, bool) and f > 0):
            raise ValueError(f"shield_fast must be null or a speed in m/s > 0 with the track shield (shield), got "
                             f"{f!r} with shield {self.shield!r}")
        for name, c, needs in (("shield_columns", self.shield_columns, self.shield),
                               ("shield_fast_columns", self.shield_fast_columns, self.shield_fast is not None)):
            if c is not None and not (needs and len(c) >= 1
                                      and all(isinstance(k, int) and 0 <= k < self.layout.cols for k in c)):
                raise ValueError(f"{name} must be null or DEM columns (0-based, below {self.layout.cols}) with the "
                                 f"track shield{' and its fast window' if name == 'shield_fast_columns' else ''}, "
                                 f"got {c!r}")

    @property
    def v_veto(self) -> bool:
        """Whether the rule's choice goes through the V veto (a drop or a rise is set)."""
        return self.v_veto_drop is not None or self.v_veto_rise is not None

    @property
    def n_out(self) -> int:
        return N_CONFIGS + 1 + self.layout.n_arm

    @property
    def n_net_in(self) -> int:
        return self.layout.n_inputs + self.layout.n_dem

    def sizes(self) -> list:
        return [self.n_net_in, *self.hidden, self.n_out]

    def n_params(self) -> int:
        s = self.sizes()
        return sum(a * b + b for a, b in itertools.pairwise(s))

    def init(self, key: jax.Array) -> dict:
        """He-uniform weights, zero biases: {"layers": [{"w": [in, out], "b": [out]}, ...]}."""
        s = self.sizes()
        keys = jax.random.split(key, len(s) - 1)
        layers = []
        for k, a, b in zip(keys, s[:-1], s[1:]):
            lim = np.sqrt(6.0 / a) if b != self.n_out else np.sqrt(1.0 / a)
            layers.append({"w": jax.random.uniform(k, (a, b), jnp.float32, -lim, lim), "b": jnp.zeros(b, jnp.float32)})
        return {"layers": layers}

    def default_norm(self) -> dict:
        """Normalisation before any data: heights clipped to +-1 m, nothing shifted or scaled."""
        n, nd = self.layout.n_inputs, self.layout.n_dem
        low = np.full(n, -F32_MAX, np.float32)
        high = np.full(n, F32_MAX, np.float32)
        low[:nd], high[:nd] = -HEIGHT_CLIP, HEIGHT_CLIP
        return {"clip_low": low, "clip_high": high, "shift": np.zeros(n, np.float32), "scale": np.ones(n, np.float32)}

    def fit_norm(self, x: np.ndarray, min_scale: float = 0.01) -> dict:
        """Normalisation from raw inputs x [N, n]: per-input mean and std of the (clipped) known values;
        flags and one-hots keep shift 0, scale 1; a constant input gets scale 1."""
        lay = self.layout
        norm = self.default_norm()
        xc = np.clip(np.asarray(x, np.float64), norm["clip_low"], norm["clip_high"])
        known = ~np.isnan(xc)
        cnt = known.sum(0)
        mean = np.where(cnt > 0, np.nansum(xc, 0) / np.maximum(cnt, 1), 0.0)
        var = np.where(cnt > 0, np.nansum((xc - mean) ** 2, 0) / np.maximum(cnt, 1), 1.0)
        std = np.sqrt(var)
        scale = np.where(std > 1e-6, np.maximum(std, min_scale), 1.0)
        binary = np.zeros(lay.n_inputs, bool)
        binary[lay.failed_slice] = True
        names = lay.input_names()
        for i, nm in enumerate(names):
            if nm.startswith("config_"):
                binary[i] = True
        mean[binary], scale[binary] = 0.0, 1.0
        norm["shift"] = mean.astype(np.float32)
        norm["scale"] = scale.astype(np.float32)
        return norm

    def net_input(self, norm: dict, x: jax.Array) -> jax.Array:
        nan = jnp.isnan(x)
        xc = jnp.clip(x, norm["clip_low"], norm["clip_high"])
        v = jnp.where(nan, 0.0, (xc - norm["shift"]) / norm["scale"])
        m = nan[..., :self.layout.n_dem].astype(jnp.float32)
        return jnp.concatenate([v, m], axis=-1)

    def heads(self, params: dict, norm: dict, x: jax.Array):
        """x [..., n] -> (q_configs [..., 4], gate [...], q_cells [..., n_arm], probe mask [..., n_arm])."""
        h = self.net_input(norm, x)
        layers = params["layers"]
        for layer in layers[:-1]:
            h = jax.nn.relu(h @ layer["w"] + layer["b"])
        out = h @ layers[-1]["w"] + layers[-1]["b"]
        return out[..., :N_CONFIGS], out[..., N_CONFIGS], out[..., N_CONFIGS + 1:], self.layout.input_probe_mask(x)

    def act(self, params: dict, norm: dict, x: jax.Array) -> jax.Array:
        """x [..., n] -> the action [...] by the rule over the choosable configurations (only
        ``acting_configs``, if set, then the V veto, if ``v_veto_drop`` or ``v_veto_rise``, then the stall
        rule, if ``stall_speed``, its escape, if ``stall_escape``, and the escape's hold, if ``stall_hold``), then
        the veto (if ``veto_drop``), then the
        shield (if ``shield``)."""
        return self.acting(*self.heads(params, norm, x), x)

    def lift(self, x: jax.Array) -> jax.Array:
        """[...] m >= 0 added to the raw input x [..., n]'s known heights before the vetoes read them: the
        lowest contact's depth below the tracks' plane from the input's flipper angles with ``contact``, else
        0 (as :meth:`jaxtrav.agents.qat.Agent.lift` on the observation of the same state)."""
        if self.contact is None:
            return jnp.zeros(jnp.shape(x)[:-1], jnp.float32)
        return self.contact.depth(self.layout.input_flipper_angles(x))

    def acting(self, q_configs, gate, q_cells, mask, x: jax.Array) -> jax.Array:
        """:meth:`act` from :meth:`heads`' outputs and the raw input x [..., n]."""
        if self.acting_configs is not None:
            q_configs = only_configs(q_configs, self.acting_configs)
        if self.v_veto:
            q_configs = without_v(q_configs, self.layout.input_step_ahead(x, self.v_veto_drop, self.v_veto_rise,
                                                                          self.lift(x)))
        if self.stall_speed is not None:
            stalled = self.layout.input_stalled(x, self.stall_speed, self.stall_current)
            onehot = self.layout.input_config_onehot(x)
            q = without_stalled(q_configs, stalled, onehot)
            if self.stall_escape is not None:
                q = stall_escape_to(q, stalled, onehot, self.stall_escape)
            if self.stall_hold is not None:   # the escape's own value as the stall rule found it
                held = stall_held(q_configs, onehot, ~jnp.isnan(x[..., self.layout.arm_dem_slice]),
                                  *self.layout.input_speeds(x), self.stall_escape, self.stall_hold)
                q = stall_hold_to(q, q_configs, held, self.stall_escape)
            q_configs = q
        return self.filtered(decide(q_configs, gate, q_cells, mask, self.eps), x)

    def filtered(self, action: jax.Array, x: jax.Array) -> jax.Array:
        """action [...] through the hazard veto (its known heights raised by :meth:`lift`) and then the track
        shield (its fast window above ``shield_fast``), each read from the raw input x [..., n] (each only if set)."""
        lay = self.layout
        if self.veto_drop is not None:
            h = x[..., lay.arm_dem_slice]
            hazard = known_hazard(h + self.lift(x)[..., None], ~jnp.isnan(h), x[..., lay.failed_slice] >= 0.5,
                                  self.veto_drop)
            action = veto_drives(action, hazard)
        if self.shield:
            action = shield_drives(action, *lay.input_blind_ahead(x, self.shield_line, self.shield_probe,
                                                                  self.shield_fast, self.shield_columns,
                                                                  self.shield_fast_columns))
        return action

    def policy(self, env):
        """An eval ParamPolicyFn ``(params, obs, state, key) -> action``, ``params = {"net": ..., "norm": ...}``:
        builds the raw input from ``state.pipeline_state`` (NaN and all); ignores the env's observation."""

        def pol(params, obs, state, key):
            return self.act(params["net"], params["norm"], jax.vmap(env.sense)(state.pipeline_state))
        return pol


def to_numpy(tree):
    return jax.tree.map(lambda a: np.array(a), tree)


def flat_arrays(net: dict, norm: dict) -> dict:
    """The npz form: layer{i}.weight [in, out], layer{i}.bias [out], norm.<name> [n]."""
    out = {}
    for i, layer in enumerate(net["layers"]):
        out[f"layer{i}.weight"] = np.asarray(layer["w"], np.float32)
        out[f"layer{i}.bias"] = np.asarray(layer["b"], np.float32)
    for k, v in norm.items():
        out[f"norm.{k}"] = np.asarray(v, np.float32)
    return out


def from_flat(arrays) -> tuple[dict, dict]:
    """Inverse of :func:`flat_arrays`: (net, norm) as numpy arrays."""
    n = len([k for k in arrays if k.startswith("layer") and k.endswith(".weight")])
    net = {"layers": [{"w": np.asarray(arrays[f"layer{i}.weight"]), "b": np.asarray(arrays[f"layer{i}.bias"])}
                      for i in range(n)]}
    norm = {k.split(".", 1)[1]: np.asarray(arrays[k]) for k in arrays if k.startswith("norm.")}
    return net, norm
