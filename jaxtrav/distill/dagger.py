"""DAgger distillation of the RL teacher (Q_AT + gate + probe network) into the small student.

    python -m jaxtrav.distill --config configs/distill.yaml --set teacher=checkpoints/RUN

One round (rounds 0 .. R-1), everything on the batched auto-reset env (``AutoReset`` over the train-range
terrains) in one jitted ``lax.scan`` per round:

  1. roll out the mixed policy for ``steps_per_round`` decisions in ``num_envs`` envs: in every slot and
     decision, with probability ``beta_r = beta_start * beta_decay ** r`` the teacher's decision, else the
     student's (round 0 with beta 1 is plain behaviour cloning; later rounds visit the student's own
     states). The student decides on its raw input built from ``state.pipeline_state`` (``TraverseEnv.sense``: NaN and
     all), the teacher on the env's observation of the same state;
  2. label every visited state with the teacher's heads (q_configs, gate, q_cells) and its decision;
  3. aggregate: append to the dataset (nothing is dropped);
  4. regress the student on the whole dataset for ``updates_per_round`` minibatch steps (Adam):
        w_q * Huber(q - q_T) + w_gate * Huber(gate - gate_T) + w_cells * Huber(q_cells - q_cells_T) on the
        probeable cells  +  w_agree * (decision agreement: cross-entropy of the configuration argmax, the
        drive/stop sign of max q, the gate's side of eps where a probe is possible, and the probed cell).
Episodes run on across rounds (the env state carries over). The normalisation is fitted on round 0's data
and then frozen. After the last round, teacher and student run side by side on the held-out suite.

Run directory (``out``, default ``<teacher>_student`` next to the teacher's run):
    config.json          the resolved DistillConfig, the teacher's run, seed and config, student size, versions
    student.npz          weights and normalisation (``layer{i}.weight`` [in, out], ``layer{i}.bias``, ``norm.*``)
    metrics.jsonl        one row per round (beta, dataset size, agreement on the new states before training, losses)
    eval.json            closed-loop retention on the held-out suite: teacher and student side by side
    recorded_inputs.npz  raw inputs from the student's own rollouts (NaN-heavy ones included) and the
                         student's outputs on them: parity and export test vectors
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

import jaxtrav
from jaxtrav import runs
from jaxtrav.agents.qat import Agent, acting_mask, masked_argmax
from jaxtrav.agents.runner import (EvalConfig, acting_indices, check_acting_configs, check_stall, check_stall_escape,
                                   check_stall_hold, check_v_veto, check_veto_reference, escape_index, escape_name,
                                   escape_under, hold_under, lowest_contact)
from jaxtrav.config import CONFIG_NAMES, STALL_SPEED, VETO_REFERENCES, ConfigError, check_key, from_dict, to_dict
from jaxtrav.distill.sense import hide_cells
from jaxtrav.distill.student import Student, flat_arrays, from_flat, to_numpy
from jaxtrav.config import SHIELD_COLUMNS, SHIELD_FAST_COLUMNS
from jaxtrav.sensing.observation import ObsSpec, current_unit, shield_fast_speed, to_observation
from jaxtrav.env.traverse import FIRST_PROBE, N_CONFIGS, STOP, AutoReset, TraverseEnv
from jaxtrav.terrain import make_bank


@dataclasses.dataclass(frozen=True)
class DistillConfig:
    """The distillation job."""
    job: str = "distill"
    teacher: str = "checkpoints/rl_quick"   # the RL run directory (train.py's checkpoints/<run>)
    teacher_seed: int = 0              # index into the teacher run's seeds
    out: str = ""                      # run directory; "" = <teacher>_student next to the teacher
    overwrite: bool = False            # replace an existing run directory
    seed: int = 0
    hidden: tuple = (64, 32)           # student hidden layers (ReLU)
    max_params: int = 20000            # the student must fit this budget
    train_per_family: int = 8          # train-range terrains per family for the DAgger rollouts
    num_envs: int = 128
    steps_per_round: int = 30          # decisions per env per round
    rounds: int = 8
    beta_start: float = 1.0            # probability of the teacher's decision in round 0 ...
    beta_decay: float = 0.5            # ... times this every round
    updates_per_round: int = 1500
    batch_size: int = 512
    lr: float = 1.0e-3                 # Adam, cosine-decayed to lr_final_frac * lr over all updates
    lr_final_frac: float = 0.05
    huber_delta: float = 1.0
    w_q: float = 1.0
    w_gate: float = 1.0
    w_cells: float = 1.0
    w_agree: float = 0.2               # decision-agreement terms
    augment: float = 1.0               # augmented copies per visited state (extra unknown cells, teacher-labelled)
    w_probe_states: float = 4.0        # extra weight of the states where the teacher probes (rare, and missing
                                       # one drives blind: every term of such a state counts 1 + this)
    agree_temp: float = 0.25           # their temperature, in return units
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)
    eval_steps: int = 0                # decisions per eval episode; 0 = the env's limit
    evaluate: bool = True
    recorded: int = 512                # raw inputs kept in recorded_inputs.npz
    save_dataset: bool = False         # also write the whole aggregated dataset (dataset.npz)
    hazard_veto: bool | None = None    # teacher and student act with (true) or without (false) the hazard veto
                                       # (qat.veto_drives, at the teacher's terrain.hazard_drop), whatever the
                                       # teacher run was configured with; null: as it was (agent.hazard_veto)
    v_veto_drop: float | None = None   # m: teacher and student act with the V veto's drop (and rise) at this,
    v_veto_rise: float | None = None   # whatever the teacher run was configured with; null: as it was
                                       # (agent.v_veto_drop, agent.v_veto_rise)
    stall: bool | None = None          # teacher and student act with (true: at the teacher's agent.stall_speed, or
                                       # config.STALL_SPEED if it has none) or without (false) the stall rule
                                       # (qat.without_stalled, at the teacher's agent.stall_current), whatever
                                       # the teacher run was configured with; null: as it was (agent.stall_speed)
    acting_configs: list | None = None  # teacher and student act choosing only among these configurations (names
                                       # of CONFIG_NAMES; qat.only_configs), whatever the teacher run was
                                       # configured with; null: as it was (agent.acting_configs)
    veto_reference: str | None = None  # teacher and student measure the vetoes' heights from "tracks" or "contact"
                                       # (VETO_REFERENCES), whatever the teacher run was configured with; null: as
                                       # it was (agent.veto_reference)
    stall_escape: str | None = None    # teacher and student drive a stall in this configuration (a name of the acting
                                       # configurations, unless stalled in it; qat.stall_escape_to) or the best
                                       # other one ("best"; STALL_ESCAPES), whatever the teacher run was configured
                                       # with; null: as it was (agent.stall_escape)
    stall_hold: float | bool | None = None  # teacher and student hold the stall escape under this fraction of the
                                       # commanded speed (qat.stall_hold_to: in the escape's configuration, every
                                       # arm cell known and slower than that, a drive goes there; it needs an
                                       # escape) or not (false), whatever the teacher run was configured with;
                                       # null: as it was (agent.stall_hold)
    shield_fast: bool | None = None    # teacher and student act with (true) or without (false) the track shield's
                                       # fast window (agent.shield_fast: it needs the teacher's shield), whatever
                                       # the teacher run was configured with; null: as it was. It never fires at
                                       # training's speeds, so a teacher trained without it distils alike
    shield_columns: str | None = None  # teacher and student shield on these DEM columns ("inner" or "outer";
                                       # agent.shield_columns), whatever the teacher run was configured with;
                                       # null: as it was
    shield_fast_columns: str | None = None  # the fast window on these ("shield" or "wide"; agent.shield_fast_columns:
                                       # it needs the fast window); null: as the teacher was configured

    def validate(self, p: str = "") -> None:
        check_key(self.job == "distill", "job", "must be 'distill' for this config")
        check_key(bool(self.teacher), "teacher", "must name the teacher's run directory (checkpoints/RUN)")
        check_key(self.teacher_seed >= 0, "teacher_seed", "must be >= 0")
        check_key(len(self.hidden) >= 1 and all(isinstance(h, int) and h >= 1 for h in self.hidden), "hidden",
               "must be a non-empty list of positive layer widths")
        for k in ("max_params", "train_per_family", "num_envs", "steps_per_round", "rounds",
                  "updates_per_round", "batch_size"):
            check_key(getattr(self, k) >= 1, k, "must be >= 1")
        for k in ("beta_start", "beta_decay", "lr_final_frac"):
            check_key(0 <= getattr(self, k) <= 1, k, "must be in [0, 1]")
        for k in ("lr", "huber_delta", "agree_temp"):
            check_key(getattr(self, k) > 0, k, "must be > 0")
        for k in ("w_q", "w_gate", "w_cells", "w_agree", "w_probe_states", "augment"):
            check_key(getattr(self, k) >= 0, k, "must be >= 0")
        check_key(self.eval_steps >= 0, "eval_steps", "must be >= 0 (0: the env's episode limit)")
        check_key(self.recorded >= 0, "recorded", "must be >= 0")
        check_v_veto(self.v_veto_drop, "v_veto_drop")
        check_v_veto(self.v_veto_rise, "v_veto_rise")
        check_key(self.stall is None or isinstance(self.stall, bool), "stall",
                  f"must be true, false or null (as the teacher acts), got {self.stall!r}")
        if self.acting_configs is not None:
            check_acting_configs(self.acting_configs, "acting_configs")
        check_key(self.veto_reference is None or self.veto_reference in VETO_REFERENCES, "veto_reference",
                  f"must be one of {VETO_REFERENCES} or null (as the teacher acts), got {self.veto_reference!r}")
        check_key(self.shield_fast is None or isinstance(self.shield_fast, bool), "shield_fast",
                  f"must be true, false or null (as the teacher acts), got {self.shield_fast!r}")
        check_key(self.shield_columns in (None,) + SHIELD_COLUMNS, "shield_columns",
                  f"must be one of {SHIELD_COLUMNS} or null (as the teacher acts), got {self.shield_columns!r}")
        check_key(self.shield_fast_columns in (None,) + SHIELD_FAST_COLUMNS, "shield_fast_columns",
                  f"must be one of {SHIELD_FAST_COLUMNS} or null (as the teacher acts), got {self.shield_fast_columns!r}")
        check_key(self.shield_fast_columns != "wide" or self.shield_fast is not False, "shield_fast_columns",
                  "places the fast window: it is off (shield_fast: false)")
        h = self.stall_hold
        check_key(h is None or h is False or (isinstance(h, (int, float)) and not isinstance(h, bool) and 0 < h <= 1),
                  "stall_hold", f"must be a fraction of the commanded speed in (0, 1], false (no hold) or null (as "
                  f"the teacher acts), got {h!r}")
        check_key(h in (None, False) or (self.stall_escape != "best" and self.stall is not False), "stall_hold",
                  "holds the stall rule's escape, and there is none (stall_escape: best, or stall: false)")
        if self.stall_escape is not None:   # against the teacher's own acting configurations once it is loaded
            check_stall_escape(self.stall_escape, CONFIG_NAMES if self.acting_configs is None else self.acting_configs,
                               self.stall is not False, "stall_escape", hint="stall_escape: best, or stall: true")
        self.eval.validate("eval")
        from jaxtrav.config import SimConfig
        n = Student(ObsSpec.of(SimConfig().sensing), tuple(self.hidden)).n_params()
        check_key(n <= self.max_params, "hidden", f"a student of {list(self.hidden)} has {n} parameters, more than "
               f"max_params ({self.max_params})")

    def out_dir(self) -> Path:
        if self.out:
            return Path(self.out)
        t = Path(self.teacher)
        return t.parent / f"{t.name}_student"

    def beta(self, r: int) -> float:
        return float(self.beta_start * self.beta_decay ** r)


class DistillError(RuntimeError):
    """The job cannot run as asked (teacher missing or unreadable, run directory taken)."""


# ------------------------------------------------------------------------------------------ teacher

@dataclasses.dataclass
class Teacher:
    run_dir: str
    seed: int
    cfg: object        # RLConfig
    agent: Agent
    params: dict
    versions: dict

    def with_hazard_veto(self, on: bool) -> Teacher:
        """The same teacher acting with or without the hazard veto (at its ``terrain.hazard_drop``)."""
        drop = float(self.cfg.sim.terrain.hazard_drop) if on else None
        return dataclasses.replace(self, agent=dataclasses.replace(self.agent, veto_drop=drop))

    def with_v_veto(self, drop: float | None, rise: float | None) -> Teacher:
        """The same teacher acting with the V veto at ``drop`` and ``rise`` m (None: no bound that way)."""
        return dataclasses.replace(self, agent=dataclasses.replace(self.agent, v_veto_drop=drop, v_veto_rise=rise))

    def with_stall(self, speed: float | None, current: float | None = None) -> Teacher:
        """The same teacher acting with the stall rule at the speed fraction ``speed`` (None: without it) and
        the main-track current ``current`` N m (None: its ``agent.stall_current``), which its agent reads in
        the observation's units (:func:`jaxtrav.sensing.observation.current_unit`). Out of range: ConfigError
        naming the key. Without the stall rule a stall drives nowhere: its escape becomes ``best``, its hold none."""
        speed = None if speed is None else float(speed)
        current = float(self.cfg.agent.stall_current if current is None else current)
        check_stall(speed, current)
        escape = escape_under(self.cfg.agent.stall_escape, speed)
        hold = hold_under(self.cfg.agent.stall_hold, escape, speed)
        agent = dataclasses.replace(self.agent, stall_speed=speed, stall_current=current / current_unit(self.cfg.sim),
                                    stall_escape=escape_index(escape), stall_hold=hold)
        cfg = dataclasses.replace(self.cfg, agent=dataclasses.replace(self.cfg.agent, stall_speed=speed,
                                                                      stall_current=current, stall_escape=escape,
                                                                      stall_hold=hold))
        return dataclasses.replace(self, cfg=cfg, agent=agent)

    def with_acting(self, configs, reference: str, escape: str | None = None,
                    key: str = "agent.stall_escape") -> Teacher:
        """The same teacher acting with only ``configs`` (names of CONFIG_NAMES), the vetoes' heights
        measured from ``reference`` (VETO_REFERENCES: the lowest contact of its ``sim``'s robot for
        "contact") and a stall driving ``escape`` (STALL_ESCAPES; None: its ``agent.stall_escape``), its config
        in step (``agent.acting_configs``, ``agent.veto_reference``, ``agent.stall_escape``); the networks are
        unchanged; its ``agent.stall_hold`` holds the new escape (none with ``best``). A bad value, or an escape other
        than ``best`` without the stall rule: ConfigError naming the key (the escape's: ``key``)."""
        configs = tuple(configs)
        escape = self.cfg.agent.stall_escape if escape is None else escape
        check_acting_configs(configs)
        check_veto_reference(reference)
        check_stall_escape(escape, configs, self.agent.stall_speed is not None, key,
                           hint=f"{key}: best, or a teacher acting with the stall rule")
        hold = hold_under(self.cfg.agent.stall_hold, escape, self.agent.stall_speed)
        agent = dataclasses.replace(self.agent, acting_configs=acting_indices(configs),
                                    contact=lowest_contact(self.cfg.sim) if reference == "contact" else None,
                                    stall_escape=escape_index(escape), stall_hold=hold)
        cfg = dataclasses.replace(self.cfg, agent=dataclasses.replace(self.cfg.agent, acting_configs=configs,
                                                                      veto_reference=reference, stall_escape=escape,
                                                                      stall_hold=hold))
        return dataclasses.replace(self, cfg=cfg, agent=agent)

    def with_stall_hold(self, hold: float | None, key: str = "agent.stall_hold") -> Teacher:
        """The same teacher holding its stall escape under the speed fraction ``hold`` (None: no hold), its config
        in step (``agent.stall_hold``); the networks are unchanged. Out of range, or a hold without a stall escape:
        ConfigError naming ``key``."""
        hold = None if hold is None else float(hold)
        check_stall_hold(hold, self.cfg.agent.stall_escape, self.agent.stall_speed is not None, key,
                         hint=f"{key}: null, or a teacher acting with the stall rule and an escape")
        cfg = dataclasses.replace(self.cfg, agent=dataclasses.replace(self.cfg.agent, stall_hold=hold))
        return dataclasses.replace(self, cfg=cfg, agent=dataclasses.replace(self.agent, stall_hold=hold))

    def with_shield_columns(self, columns: tuple | None, key: str = "agent.shield_columns") -> Teacher:
        """The same teacher's shield on the DEM columns ``columns`` (0-based; None: the track columns), its config
        in step (``agent.shield_columns``: inner, or outer for the DEM's outermost); the networks are unchanged.
        Other columns than the track ones without the track shield: ConfigError naming ``key``."""
        lay = ObsSpec.of(self.cfg.sim.sensing)
        name = "inner" if columns is None or tuple(columns) == lay.track_columns else "outer"
        check_key(name == "inner" or tuple(columns) == lay.outer_columns, key,
                  f"the shield reads the track columns {lay.track_columns} or the outer ones {lay.outer_columns}, "
                  f"got {columns!r}")
        check_key(name == "inner" or self.agent.shield, key,
                  "chooses the track shield's columns: the teacher acts without the shield (agent.track_shield)")
        agent = dataclasses.replace(self.agent, shield_columns=None if name == "inner" else lay.outer_columns)
        cfg = dataclasses.replace(self.cfg, agent=dataclasses.replace(self.cfg.agent, shield_columns=name))
        return dataclasses.replace(self, cfg=cfg, agent=agent)

    def with_shield_fast_columns(self, columns: tuple | None, key: str = "agent.shield_fast_columns") -> Teacher:
        """The same teacher's fast window on the DEM columns ``columns`` (0-based; None: the shield's own), its
        config in step (``agent.shield_fast_columns``: shield, or wide for every column but the centre line's); the
        networks are unchanged. Other columns, or wide without the fast window: ConfigError naming ``key``."""
        wide = ObsSpec.of(self.cfg.sim.sensing).wide_columns
        check_key(columns is None or tuple(columns) == wide, key,
                  f"the fast window reads the shield's columns (null) or every column but the centre line's {wide}, "
                  f"got {columns!r}")
        check_key(columns is None or self.agent.shield_fast is not None, key,
                  "chooses the fast window's columns: the teacher acts without it (agent.shield_fast)")
        agent = dataclasses.replace(self.agent, shield_fast_columns=None if columns is None else wide)
        cfg = dataclasses.replace(self.cfg, agent=dataclasses.replace(
            self.cfg.agent, shield_fast_columns="shield" if columns is None else "wide"))
        return dataclasses.replace(self, cfg=cfg, agent=agent)

    def with_shield_fast(self, on: bool, key: str = "agent.shield_fast") -> Teacher:
        """The same teacher acting with the shield's fast window on or off (``agent.shield_fast``; the agent's
        speed :func:`jaxtrav.sensing.observation.shield_fast_speed` of its ``sim``), its config in step; the
        networks are unchanged. On without the track shield: ConfigError naming ``key``."""
        check_key(not on or self.agent.shield, key,
                  "is the track shield's window at speed: the teacher acts without the shield (agent.track_shield)")
        sim = self.cfg.sim
        agent = dataclasses.replace(self.agent,
                                    shield_fast=shield_fast_speed(sim.sensing, sim.env.decision_dt) if on else None,
                                    shield_fast_columns=self.agent.shield_fast_columns if on else None)
        cfg = dataclasses.replace(self.cfg, agent=dataclasses.replace(
            self.cfg.agent, shield_fast=bool(on),
            shield_fast_columns=self.cfg.agent.shield_fast_columns if on else "shield"))   # off: no window to place
        return dataclasses.replace(self, cfg=cfg, agent=agent)


def load_teacher(run_dir, seed_index: int = 0) -> Teacher:
    from jaxtrav.agents.trained import load_rl
    try:
        rl = load_rl(run_dir)
    except runs.RunError as e:
        raise DistillError(f"teacher: {e}") from None
    cfg, seeds = rl.cfg, list(rl.seeds)
    if not 0 <= seed_index < len(seeds):
        raise DistillError(f"teacher_seed {seed_index}: the run {run_dir} has seeds {seeds}")
    if cfg.sim.sensing.oracle:
        # its inputs are privileged (the true DEM): an upper bound to compare with, never a robot's policy
        raise DistillError(f"teacher {run_dir}: an oracle run (sim.sensing.oracle) cannot be distilled or deployed")
    return Teacher(str(run_dir), seeds[seed_index], cfg, rl.agent, rl.seed_params(seed_index), rl.versions)


# ------------------------------------------------------------------------------------------ rollouts

LABELS = ("x", "q", "gate", "q_cells", "a_teacher", "a_student", "action", "student_acted")


def build_collect(env: TraverseEnv, agent: Agent, student: Student, num_envs: int, steps: int, n_aug: int = 0):
    """Returns ``(reset(key) -> env_state, collect(net, norm, teacher_params, env_state, key, beta) ->
    (env_state, data, aug, stats))``, both jitted. ``data[k]`` are [steps * num_envs, ...] arrays (the visited
    states' raw inputs ``x`` and their teacher labels, and who acted), ``aug`` the same labels for ``n_aug``
    augmented copies of visited states (:func:`jaxtrav.distill.sense.hide_cells`), ``stats`` sums the
    finished episodes' outcomes."""
    venv = AutoReset(env, num_envs)
    lay = student.layout

    def step(carry, _):
        st, key, net, norm, tparams, beta = carry
        key, k_mix = jax.random.split(key)
        x = jax.vmap(env.sense)(st.pipeline_state)
        q_t, g_t, qc_t, m_t = agent.heads(tparams, st.obs)
        a_t = agent.acting(q_t, g_t, qc_t, m_t, st.obs)    # the teacher's policy
        a_s = student.act(net, norm, x)
        use_student = jax.random.uniform(k_mix, (num_envs,)) >= beta
        a = jnp.where(use_student, a_s, a_t)
        nxt = venv.step(st, a)
        m = nxt.metrics
        out = {"x": x, "q": q_t, "gate": g_t, "q_cells": qc_t, "a_teacher": a_t, "a_student": a_s, "action": a,
               "student_acted": use_student}
        stats = {"episodes": nxt.done, "success": m["success"], "unsafe": m["unsafe"], "flipped": m["flipped"],
                 "fell": m["fell"], "probes": m["probes"]}
        return (nxt, key, net, norm, tparams, beta), (out, stats)

    def collect(net, norm, tparams, env_state, key, beta):
        k_scan, k_pick, k_hide = jax.random.split(key, 3)
        carry = (env_state, k_scan, net, norm, tparams, jnp.asarray(beta, jnp.float32))
        (st, *_), (out, stats) = jax.lax.scan(step, carry, None, length=steps)
        flat = jax.tree.map(lambda v: v.reshape((steps * num_envs,) + v.shape[2:]), out)
        aug = None
        if n_aug:
            idx = jax.random.randint(k_pick, (n_aug,), 0, steps * num_envs)
            xa = hide_cells(lay, env.cfg.sensing.front_first_line, flat["x"][idx], k_hide)
            obs_a = to_observation(env.cfg, xa)
            q, g, qc, mk = agent.heads(tparams, obs_a)
            aug = {"x": xa, "q": q, "gate": g, "q_cells": qc,
                   "a_teacher": agent.acting(q, g, qc, mk, obs_a),
                   "a_student": student.act(net, norm, xa), "student_acted": flat["student_acted"][idx]}
        return st, flat, aug, jax.tree.map(jnp.sum, stats)

    return jax.jit(venv.reset), jax.jit(collect)


class Dataset:
    """The aggregated DAgger dataset: preallocated to its final size so training compiles once."""

    def __init__(self, capacity: int, n_inputs: int, n_arm: int):
        self.capacity, self.size = capacity, 0
        self.x = np.zeros((capacity, n_inputs), np.float32)
        self.q = np.zeros((capacity, N_CONFIGS), np.float32)
        self.gate = np.zeros(capacity, np.float32)
        self.q_cells = np.zeros((capacity, n_arm), np.float32)
        self.a_teacher = np.zeros(capacity, np.int32)
        self.a_student = np.zeros(capacity, np.int32)      # the student's decision when the state was collected
        self.action = np.full(capacity, -1, np.int32)      # the decision taken there (-1: augmented, none taken)
        self.round = np.full(capacity, -1, np.int32)
        self.student_acted = np.zeros(capacity, bool)
        self.augmented = np.zeros(capacity, bool)

    def add(self, data: dict, r: int, augmented: bool = False) -> None:
        n = data["x"].shape[0]
        if self.size + n > self.capacity:
            raise ValueError(f"dataset full ({self.capacity})")
        s = slice(self.size, self.size + n)
        for k in ("x", "q", "gate", "q_cells", "a_teacher", "a_student", "student_acted"):
            getattr(self, k)[s] = np.asarray(data[k])
        if "action" in data:
            self.action[s] = np.asarray(data["action"])
        self.round[s] = r
        self.augmented[s] = augmented
        self.size += n

    def arrays(self) -> dict:
        return {k: jnp.asarray(getattr(self, k)) for k in ("x", "q", "gate", "q_cells", "a_teacher")}

    def save(self, path: Path) -> None:
        n = self.size
        np.savez_compressed(path, **{k: getattr(self, k)[:n] for k in ("x", "q", "gate", "q_cells", "a_teacher",
                                                                      "a_student", "action", "round", "student_acted", "augmented")})


# ------------------------------------------------------------------------------------------ training

def _wmean(v, w):
    return jnp.sum(v * w) / jnp.maximum(jnp.sum(w), 1e-6)


def choice_loss(q, q_t, configs: tuple | None, tau: float, w):
    """(cross-entropy of the student's configuration choice against the teacher's, binary cross-entropy of
    drive-or-stop) over a minibatch: q, q_t [B, 4] the student's and the teacher's values, w [B] the state
    weights. Both read only ``configs`` (indices; None: all four), the configurations the rule acts in: where
    the teacher values a left-out one best, the student learns which of the others it drives, or that it stops."""
    allowed = acting_mask(configs)
    q_a, q_ta = jnp.where(allowed, q, -1e9), jnp.where(allowed, q_t, -1e9)
    ce = _wmean(optax.softmax_cross_entropy_with_integer_labels(q_a / tau, jnp.argmax(q_ta, -1)), w)
    drive_t = (jnp.max(q_ta, -1) > 0).astype(jnp.float32)
    return ce, _wmean(optax.sigmoid_binary_cross_entropy(jnp.max(q_a, -1) / tau, drive_t), w)


def distill_loss(student: Student, cfg: DistillConfig, net, norm, batch: dict):
    """The regression + agreement loss on a minibatch (per-state weights: 1, or 1 + w_probe_states where
    the teacher probes); returns (loss, aux)."""
    q, g, qc, mask = student.heads(net, norm, batch["x"])
    q_t, g_t, qc_t = batch["q"], batch["gate"], batch["q_cells"]
    w = 1.0 + cfg.w_probe_states * (batch["a_teacher"] >= FIRST_PROBE).astype(jnp.float32)
    d = cfg.huber_delta
    # Regress only the configurations the rule acts in: a teacher that learned among them values the others -inf.
    allowed = acting_mask(student.acting_configs)
    q_err = optax.huber_loss(q, jnp.where(allowed, q_t, 0.0), delta=d)
    l_q = _wmean(jnp.sum(jnp.where(allowed, q_err, 0.0), -1) / jnp.sum(allowed), w)
    l_g = _wmean(optax.huber_loss(g, g_t, delta=d), w)
    mf = mask.astype(jnp.float32)
    l_c = jnp.sum(optax.huber_loss(qc, qc_t, delta=d) * mf * w[:, None]) / jnp.maximum(jnp.sum(mf * w[:, None]), 1.0)
    tau, eps = cfg.agree_temp, student.eps
    can_probe = jnp.any(mask, -1).astype(jnp.float32)
    ce_conf, bce_drive = choice_loss(q, q_t, student.acting_configs, tau, w)
    gate_t = (g_t >= eps).astype(jnp.float32)
    bce_gate = _wmean(optax.sigmoid_binary_cross_entropy((g - eps) / tau, gate_t), w * can_probe)
    cell_t = masked_argmax(qc_t, mask)
    logits = jnp.where(mask, qc / tau, -1e9)
    ce_cell = _wmean(optax.softmax_cross_entropy_with_integer_labels(logits, cell_t), w * can_probe * gate_t)
    l_agree = ce_conf + bce_drive + bce_gate + ce_cell
    loss = cfg.w_q * l_q + cfg.w_gate * l_g + cfg.w_cells * l_c + cfg.w_agree * l_agree
    return loss, {"loss": loss, "loss/q": l_q, "loss/gate": l_g, "loss/cells": l_c, "loss/agree": l_agree}


def make_trainer(student: Student, cfg: DistillConfig):
    """(optimizer, train(net, opt_state, norm, data, size, key) -> (net, opt_state, mean aux)), jitted."""
    total = cfg.rounds * cfg.updates_per_round
    sched = optax.cosine_decay_schedule(cfg.lr, total, alpha=cfg.lr_final_frac)
    opt = optax.adam(sched)

    def one(carry, key):
        net, opt_state, norm, data, size = carry
        idx = jax.random.randint(key, (cfg.batch_size,), 0, size)
        batch = jax.tree.map(lambda v: v[idx], data)
        (_, aux), grads = jax.value_and_grad(lambda p: distill_loss(student, cfg, p, norm, batch), has_aux=True)(net)
        upd, opt_state = opt.update(grads, opt_state, net)
        return (optax.apply_updates(net, upd), opt_state, norm, data, size), aux

    @jax.jit
    def train(net, opt_state, norm, data, size, key):
        keys = jax.random.split(key, cfg.updates_per_round)
        (net, opt_state, *_), aux = jax.lax.scan(one, (net, opt_state, norm, data, size), keys)
        return net, opt_state, jax.tree.map(jnp.mean, aux)

    return opt, train


def student_actions(act, net, norm, x, chunk: int = 4096) -> np.ndarray:
    """The student's decisions [N] on raw inputs x [N, n] by ``act = jax.jit(student.act)`` (the caller's, to
    reuse its compilation; fixed-size padded chunks: one compilation)."""
    out = []
    for i in range(0, len(x), chunk):
        xi = np.asarray(x[i:i + chunk])
        k = len(xi)
        if k < chunk:
            xi = np.concatenate([xi, np.zeros((chunk - k, xi.shape[1]), xi.dtype)])
        out.append(np.asarray(act(net, norm, jnp.asarray(xi)))[:k])
    return np.concatenate(out) if out else np.zeros(0, np.int32)


def decision_stats(a_student: np.ndarray, a_teacher: np.ndarray) -> dict:
    """Agreement of two decision arrays: overall, and by kind (probe recall / precision, stop, drive)."""
    a_s, a_t = np.asarray(a_student), np.asarray(a_teacher)
    ps, pt = a_s >= FIRST_PROBE, a_t >= FIRST_PROBE
    rate = lambda num, den: float(num.sum() / den.sum()) if den.sum() else float("nan")
    return {"agreement": float(np.mean(a_s == a_t)) if len(a_s) else float("nan"),
            "teacher_probe_share": float(np.mean(pt)) if len(a_t) else float("nan"),
            "probe_recall": rate(ps & pt, pt), "probe_precision": rate(ps & pt, ps),
            "same_cell_when_both_probe": rate((a_s == a_t) & ps & pt, ps & pt),
            "stop_recall": rate((a_s == STOP) & (a_t == STOP), a_t == STOP),
            "drive_same_config": rate((a_s == a_t) & (a_t < N_CONFIGS), a_t < N_CONFIGS)}


def agreement(act, net, norm, x, a_teacher) -> float:
    """Share of the states x [N, n] where the student's decision (``act``, as :func:`student_actions`) equals
    the teacher's ``a_teacher`` [N]."""
    return decision_stats(student_actions(act, net, norm, x), a_teacher)["agreement"]


# ------------------------------------------------------------------------------------------ evaluation

def side_by_side_policy(env: TraverseEnv, agent: Agent, student: Student):
    """One ParamPolicyFn for both: ``params = {"teacher": ..., "student": {"net", "norm"}, "use_student": bool}``
    (both networks run, the flag picks the action), so the teacher's and the student's episodes share one
    compiled rollout. The student builds its raw input from ``state.pipeline_state``."""
    t_pol, s_pol = agent.policy(), student.policy(env)

    def pol(params, obs, state, k):
        a_t = t_pol(params["teacher"], obs, state, k)
        a_s = s_pol(params["student"], obs, state, k)
        return jnp.where(params["use_student"], a_s, a_t)
    return pol


def retention(sim, eval_cfg: EvalConfig, teacher: Teacher, student: Student, net, norm, n_steps: int = 0,
              env: TraverseEnv | None = None, episodes_per_terrain: int = 1, dynamics: str = "nominal") -> dict:
    """Teacher and student side by side on the eval suite (same key: same start configurations, speeds
    and sensing noise), under ``dynamics`` (``nominal`` or ``shifted``) unless ``env`` is given. Returns {"teacher": result, "student": result, "retention": {...}}."""
    from jaxtrav.eval.rollout import Rollouts
    from jaxtrav.eval.suite import evaluate_policy, suite_env
    if env is None:
        env = suite_env(sim, eval_cfg.suite, eval_cfg.per_family, eval_cfg.terrain_seed, dynamics=dynamics)
    key = jax.random.PRNGKey(eval_cfg.seed)
    pol, rollouts = side_by_side_policy(env, teacher.agent, student), Rollouts(env)
    res = {}
    for name, flag in (("teacher", False), ("student", True)):
        params = {"teacher": teacher.params, "student": {"net": net, "norm": norm}, "use_student": jnp.asarray(flag)}
        res[name] = evaluate_policy(env, pol, key, episodes_per_terrain, n_steps=n_steps or None, params=params,
                                    rollouts=rollouts)
    t, s = res["teacher"]["overall"], res["student"]["overall"]
    ratio = s["success_rate"] / t["success_rate"] if t["success_rate"] > 0 else None   # None: teacher never succeeds
    res["retention"] = {"success_teacher": t["success_rate"], "success_student": s["success_rate"],
                        "success_ratio": ratio, "unsafe_teacher": t["unsafe_moves"], "unsafe_student": s["unsafe_moves"],
                        "goal_success_ratio_0.98": None if ratio is None else bool(ratio >= 0.98),
                        "goal_no_more_unsafe": bool(s["unsafe_moves"] <= t["unsafe_moves"]),
                        "suite": eval_cfg.suite, "per_family": eval_cfg.per_family, "episodes": t["episodes"],
                        "terrain_seed": eval_cfg.terrain_seed, "seed": eval_cfg.seed,
                        "episodes_per_terrain": episodes_per_terrain}
    return res


def format_retention(res: dict) -> str:
    from jaxtrav.eval.suite import format_table
    r = res["retention"]
    ratio = "n/a (the teacher never succeeds)" if r["success_ratio"] is None else f"{r['success_ratio']:.3f}"
    goal = {None: "n/a", True: "met", False: "NOT met"}[r["goal_success_ratio_0.98"]]
    head = (f"retention on the {r['suite']} suite ({r['episodes']} episodes): student success "
            f"{100 * r['success_student']:.1f} % vs teacher {100 * r['success_teacher']:.1f} % (ratio "
            f"{ratio}, goal >= 0.98: {goal}); "
            f"unsafe moves {r['unsafe_student']} vs {r['unsafe_teacher']} (goal no more: "
            f"{'met' if r['goal_no_more_unsafe'] else 'NOT met'})")
    return head + "\n\n" + format_table({"teacher": res["teacher"], "student": res["student"]})


# ------------------------------------------------------------------------------------------ run dir

def save_student(out: Path, net, norm, record: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "student.npz", **flat_arrays(net, norm))
    runs.write_json(out / runs.RECORD, record)


def load_student(path) -> tuple[Student, dict, dict, dict]:
    """(student, net, norm, record) of a student run directory (numpy arrays)."""
    from jaxtrav.config import SensingConfig
    path = Path(path)
    if not (path / "student.npz").exists() or not (path / runs.RECORD).exists():
        raise DistillError(f"{path}: not a student run directory (needs student.npz and {runs.RECORD})")
    try:
        rec = runs.read_record(path, "student run")
    except runs.RunError as e:
        raise DistillError(str(e)) from None
    sens = from_dict(SensingConfig, rec["sensing"], "sensing")
    veto = rec["student"].get("veto_drop")           # absent in runs distilled before the veto
    try:
        st = Student(ObsSpec.of(sens), tuple(rec["student"]["hidden"]), float(rec["student"]["eps"]),
                     None if veto is None else float(veto), bool(rec["student"].get("shield", False)),
                     rec["student"].get("shield_line"),            # absent or None: the arm's first line
                     rec["student"].get("shield_probe", "nearest"),   # absent: distilled before the choice
                     rec["student"].get("v_veto_drop"),               # absent: distilled before the V veto
                     rec["student"].get("v_veto_rise"),               # absent: distilled before its rise
                     rec["student"].get("stall_speed"),               # absent: distilled before the stall rule
                     rec["student"].get("stall_current"), *acting_from_record(rec["student"]),
                     shield_fast=rec["student"].get("shield_fast"),   # absent: distilled before the fast window
                     shield_columns=columns_of(rec["student"].get("shield_columns")),   # absent: the track columns
                     shield_fast_columns=columns_of(rec["student"].get("shield_fast_columns")),  # absent: the shield's
                     stall_hold=rec["student"].get("stall_hold"))   # absent: distilled before the hold
    except ValueError as e:
        raise DistillError(f"{path / runs.RECORD}: {e}") from None
    with np.load(path / "student.npz") as z:
        net, norm = from_flat({k: z[k] for k in z.files})
    return st, net, norm, rec


def columns_of(record) -> tuple | None:
    """A student record's ``shield_columns`` (a list of 0-based DEM columns, or None) as the Student's field."""
    return None if record is None else tuple(int(c) for c in record)


def student_of(teacher: Teacher, hidden) -> Student:
    """A student of ``hidden`` layer widths acting by the teacher's rule: its eps, vetoes, shield (its fast window
    too), stall rule (the current in N m: the agent reads it in observation units), acting configurations, contact,
    stall escape and its hold."""
    a = teacher.agent
    return Student(ObsSpec.of(teacher.cfg.sim.sensing), tuple(hidden), a.eps, a.veto_drop, a.shield, a.shield_line,
                   a.shield_probe, a.v_veto_drop, a.v_veto_rise, a.stall_speed, float(teacher.cfg.agent.stall_current),
                   a.acting_configs, a.contact, a.stall_escape, a.shield_fast, a.shield_columns,
                   a.shield_fast_columns, a.stall_hold)


def acting_record(student: Student) -> dict:
    """The student record's acting configurations (names), vetoes' plane, with the lowest contact's
    geometry (m) when the vetoes read heights from it, and where a stall drives (a name, or ``best``)."""
    configs = range(N_CONFIGS) if student.acting_configs is None else student.acting_configs
    c = student.contact
    return {"acting_configs": [CONFIG_NAMES[i] for i in configs],
            "veto_reference": "tracks" if c is None else "contact",
            "contact": None if c is None else {"roller_s": list(c.roller_s), "roller_excess": list(c.roller_excess)},
            "stall_escape": escape_name(student.stall_escape)}


def acting_from_record(rec: dict) -> tuple:
    """(acting_configs, contact, stall_escape) of a student record's ``student`` entry (:func:`acting_record`); a
    record without them (distilled before these rules): all four configurations, the tracks' plane, ``best``.
    A ValueError naming the entry when malformed."""
    from jaxtrav.robot.mjcf import LowestContact
    names = rec.get("acting_configs", list(CONFIG_NAMES))
    check_acting_configs(names, "student.acting_configs")      # a ConfigError is a ValueError
    ref = rec.get("veto_reference", "tracks")
    check_veto_reference(ref, "student.veto_reference")     # a ConfigError is a ValueError
    escape = rec.get("stall_escape", "best")
    check_stall_escape(escape, names, "student.stall_escape")   # a ConfigError is a ValueError
    if ref == "tracks":
        return acting_indices(names), None, escape_index(escape)
    geo = rec.get("contact")
    keys = ("roller_s", "roller_excess")
    number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
    if not (isinstance(geo, dict) and all(isinstance(geo.get(k), list) and geo[k] and all(number(v) for v in geo[k])
                                          for k in keys) and len(geo["roller_s"]) == len(geo["roller_excess"])):
        raise ValueError(f"student.contact must be {{roller_s, roller_excess: lists of m of one length}} with "
                         f"veto_reference 'contact', got {geo!r}")
    return acting_indices(names), LowestContact(*(tuple(float(v) for v in geo[k]) for k in keys)), escape_index(escape)


def recorded_sample(x: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n raw inputs, half drawn uniformly, half among those with the most unknown arm cells."""
    if n <= 0 or len(x) == 0:
        return x[:0]
    n = min(n, len(x))
    nan_count = np.isnan(x).sum(1)
    heavy = np.argsort(-nan_count, kind="stable")[: n // 2]
    rest = np.setdiff1d(np.arange(len(x)), heavy)
    uni = rng.choice(rest, n - len(heavy), replace=False) if len(rest) else rest
    return x[np.concatenate([heavy, uni])]


# ------------------------------------------------------------------------------------------ the job

def distill(cfg: DistillConfig, teacher: Teacher | None = None, out: Path | None = None, log=print,
            env: TraverseEnv | None = None) -> dict:
    """Run the job; returns the summary (also written under ``out``)."""
    out = Path(out) if out is not None else cfg.out_dir()
    if out.exists() and any(out.iterdir()) and not cfg.overwrite:
        raise DistillError(f"{out} already holds a run; pick another (--set out=DIR) or --set overwrite=true")
    t0 = time.time()
    teacher = teacher or load_teacher(cfg.teacher, cfg.teacher_seed)
    if cfg.hazard_veto is not None:
        teacher = teacher.with_hazard_veto(cfg.hazard_veto)
    if cfg.v_veto_drop is not None or cfg.v_veto_rise is not None:
        a = teacher.agent
        teacher = teacher.with_v_veto(a.v_veto_drop if cfg.v_veto_drop is None else float(cfg.v_veto_drop),
                                      a.v_veto_rise if cfg.v_veto_rise is None else float(cfg.v_veto_rise))
    if cfg.stall is not None:
        trained = teacher.agent.stall_speed
        teacher = teacher.with_stall((STALL_SPEED if trained is None else trained) if cfg.stall else None)
    if cfg.acting_configs is not None or cfg.veto_reference is not None or cfg.stall_escape is not None:
        a = teacher.cfg.agent
        teacher = teacher.with_acting(a.acting_configs if cfg.acting_configs is None else cfg.acting_configs,
                                      a.veto_reference if cfg.veto_reference is None else cfg.veto_reference,
                                      cfg.stall_escape, key="stall_escape")
    if cfg.stall_hold is not None:
        teacher = teacher.with_stall_hold(None if cfg.stall_hold is False else cfg.stall_hold, key="stall_hold")
    lay = ObsSpec.of(teacher.cfg.sim.sensing)
    if cfg.shield_fast is not None:
        teacher = teacher.with_shield_fast(cfg.shield_fast, key="shield_fast")
    if cfg.shield_columns is not None:
        teacher = teacher.with_shield_columns(None if cfg.shield_columns == "inner" else lay.outer_columns,
                                              key="shield_columns")
    if cfg.shield_fast_columns is not None:
        teacher = teacher.with_shield_fast_columns(None if cfg.shield_fast_columns == "shield" else lay.wide_columns,
                                                   key="shield_fast_columns")
    sim = teacher.cfg.sim
    for w in runs.version_warnings(teacher.versions):
        log(f"warning: version differs from the teacher run's: {w}")
    student = student_of(teacher, cfg.hidden)
    if student.n_params() > cfg.max_params:
        raise ConfigError(f"config key 'hidden': {student.n_params()} parameters > max_params {cfg.max_params}")
    if env is None:
        env = TraverseEnv(sim, make_bank(sim.terrain, "train", cfg.train_per_family, cfg.seed))
    per_round = cfg.num_envs * cfg.steps_per_round
    n_aug = round(cfg.augment * per_round)
    reset, collect = build_collect(env, teacher.agent, student, cfg.num_envs, cfg.steps_per_round, n_aug)
    act = jax.jit(student.act)
    opt, train = make_trainer(student, cfg)
    key = jax.random.PRNGKey(cfg.seed)
    k_net, k_env, key = jax.random.split(key, 3)
    net = student.init(k_net)
    norm = {k: jnp.asarray(v) for k, v in student.default_norm().items()}
    opt_state = opt.init(net)
    lay = student.layout
    data = Dataset(cfg.rounds * (per_round + n_aug), lay.n_inputs, lay.n_arm)
    env_state = reset(k_env)
    log(f"distill: teacher {teacher.run_dir} (seed {teacher.seed}) -> student {student.sizes()} "
        f"({student.n_params()} parameters), {cfg.rounds} rounds x {per_round} visited states (+ {n_aug} augmented)")
    rows = []
    for r in range(cfg.rounds):
        tr = time.time()
        key, k_col, k_train = jax.random.split(key, 3)
        beta = cfg.beta(r)
        env_state, new, aug, stats = collect(net, norm, teacher.params, env_state, k_col, beta)
        new, aug = jax.device_get((new, aug))
        stats = {k: float(v) for k, v in jax.device_get(stats).items()}
        t_col = time.time() - tr
        if r == 0:
            norm = {k: jnp.asarray(v) for k, v in student.fit_norm(new["x"]).items()}
        before = decision_stats(new["a_student"], new["a_teacher"])
        agree_new = before["agreement"]
        if aug is not None:
            aug_before = decision_stats(aug["a_student"], aug["a_teacher"])
        data.add(new, r)
        if aug is not None:
            data.add(aug, r, augmented=True)
        net, opt_state, aux = train(net, opt_state, norm, data.arrays(), jnp.int32(data.size), k_train)
        aux = {k: float(v) for k, v in jax.device_get(aux).items()}
        ne = max(stats["episodes"], 1.0)
        row = {"round": r, "beta": beta, "new_states": per_round, "augmented_states": n_aug, "dataset": data.size,
               "student_share": float(np.mean(new["student_acted"])),
               "agreement_new_before": agree_new,
               "agreement_new_after": agreement(act, net, norm, new["x"], new["a_teacher"]),
               **{f"new_{k}": v for k, v in before.items() if k != "agreement"},
               **({f"aug_{k}_before": v for k, v in aug_before.items()} if aug is not None else {}),
               "episodes": stats["episodes"], "success_rate": stats["success"] / ne,
               "unsafe_per_episode": stats["unsafe"] / ne, "probes_per_episode": stats["probes"] / ne,
               "collect_s": round(t_col, 2), "round_s": round(time.time() - tr, 2), **aux}
        rows.append(row)
        log(f"round {r}: beta {beta:.3f}, student acted {row['student_share']:.2f}, dataset {data.size}, "
            f"agreement on the new states {agree_new:.3f} -> {row['agreement_new_after']:.3f} after training "
            f"(before: probe recall {before['probe_recall']:.2f}, precision {before['probe_precision']:.2f}), "
            f"loss {aux['loss']:.4f} (q {aux['loss/q']:.4f} gate {aux['loss/gate']:.4f} cells "
            f"{aux['loss/cells']:.4f} agree {aux['loss/agree']:.4f}), {row['round_s']:.1f} s")
    net_np, norm_np = to_numpy(net), to_numpy(norm)
    a_final = student_actions(act, net, norm, data.x[:data.size])
    final = decision_stats(a_final, data.a_teacher[:data.size])
    final_agree = final["agreement"]
    visited = ~data.augmented[:data.size]
    final["visited"] = decision_stats(a_final[visited], data.a_teacher[:data.size][visited])
    final["augmented"] = decision_stats(a_final[~visited], data.a_teacher[:data.size][~visited])
    student_states = data.student_acted[:data.size][visited]
    summary = {"student_params": student.n_params(), "dataset": data.size, "visited": int(visited.sum()),
               "student_visited_share": float(np.mean(student_states)),
               "agreement_dataset": final_agree, "dataset_decisions": final, "train_s": round(time.time() - t0, 1)}
    record = {"job": "distill", "config": to_dict(cfg), "out": str(out),
              "teacher": {"run": teacher.run_dir, "seed": teacher.seed, "seed_index": cfg.teacher_seed,
                          "eps": teacher.agent.eps, "config": to_dict(teacher.cfg)},
              "sensing": to_dict(sim.sensing),
              "dynamics": to_dict(sim.dynamics),     # the teacher's, which the DAgger data were collected under
              "student": {"hidden": list(student.hidden), "sizes": student.sizes(), "params": student.n_params(),
                          "eps": student.eps, "veto_drop": student.veto_drop, "shield": student.shield,
                          "shield_line": student.shield_line, "shield_probe": student.shield_probe,
                          "shield_fast": student.shield_fast,       # m/s, or None: no fast window
                          "shield_columns": (None if student.shield_columns is None    # None: the track columns
                                             else list(student.shield_columns)),
                          "shield_fast_columns": (None if student.shield_fast_columns is None   # None: the shield's
                                                  else list(student.shield_fast_columns)),
                          "v_veto_drop": student.v_veto_drop, "v_veto_rise": student.v_veto_rise,
                          "stall_speed": student.stall_speed, "stall_current": student.stall_current,
                          "stall_hold": student.stall_hold,      # a speed fraction, or None: no hold
                          **acting_record(student), "inputs": lay.input_names()},
              "versions": runs.installed_versions(), "jaxtrav": jaxtrav.__version__, "summary": summary}
    if out.exists() and cfg.overwrite:
        for name in ("student.npz", "config.json", "metrics.jsonl", "eval.json", "recorded_inputs.npz", "dataset.npz"):
            (out / name).unlink(missing_ok=True)
    save_student(out, net_np, norm_np, record)
    runs.write_jsonl(out / "metrics.jsonl", rows)
    rec_x = recorded_sample(data.x[:data.size], cfg.recorded, np.random.default_rng(cfg.seed))
    q, g, qc, m = jax.device_get(student.heads(net, norm, jnp.asarray(rec_x)))
    np.savez(out / "recorded_inputs.npz", x=rec_x, q_configs=q, gate=g, q_cells=qc, probe_mask=m,
             action=np.asarray(student.acting(q, g, qc, m, jnp.asarray(rec_x))))
    if cfg.save_dataset:
        data.save(out / "dataset.npz")
    log(f"student agrees with the teacher on {100 * final_agree:.1f} % of the {data.size} dataset states "
        f"({100 * final['visited']['agreement']:.1f} % of the visited, {100 * final['augmented']['agreement']:.1f} % "
        f"of the augmented) "
        f"({100 * summary['student_visited_share']:.0f} % visited under the student's own decisions); probe recall "
        f"{final['probe_recall']:.3f}, precision {final['probe_precision']:.3f}, same cell {final['same_cell_when_both_probe']:.3f}")
    if cfg.evaluate:
        te = time.time()
        res = retention(sim, cfg.eval, teacher, student, net, norm, cfg.eval_steps)
        res["setup"] = {"teacher": teacher.run_dir, "student": str(out)}
        summary["retention"] = res["retention"]
        summary["eval_s"] = round(time.time() - te, 1)
        runs.write_json(out / "eval.json", res)
        log(format_retention(res))
    summary["wall_s"] = round(time.time() - t0, 1)
    record["summary"] = summary
    runs.write_json(out / runs.RECORD, record)
    log(f"saved to {out}/ ; export with: python -m jaxtrav.distill.export --checkpoint {out} --out DIR")
    return summary


