"""The RL training job: config, run directory, chunked jitted training over seeds, checkpoints, resume,
metrics, learning curve and the final greedy evaluation.

    checkpoints/RUN/
      config.json        resolved config, seeds, package versions
      state/<iteration>/ orbax checkpoints of the whole training state of all seeds (params, target params,
                         optimiser state, replay buffer, env states, PRNG keys): --resume continues exactly
      metrics.jsonl      one row per chunk of training iterations (per-seed values and their mean): the
                         exploring behaviour policy's, and every ``eval.greedy_every`` chunks the greedy
                         policy's on a small val suite (``greedy_*``)
      tb/                the same rows as TensorBoard event files (``tensorboard --logdir checkpoints``)
      learning_curve.png
      eval.json          greedy policy on the val suite, per seed, every episode, and the across-seed aggregate

With ``eval.select: best`` each checkpoint also holds ``kept``, the iterate each seed keeps (its params,
selection score and iteration), and the final evaluation and :func:`jaxtrav.agents.trained.load_rl` read it.

Training runs in chunks of ``chunk_iters`` iterations, each one call of a jitted ``vmap`` over seeds of a
``lax.scan`` over iterations. Between chunks Python only logs, draws the progress bar and saves. The chunk
boundaries are fixed by the config, so a resumed run replays the same compiled program from the same saved
state as an uninterrupted one.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrav import runs
from jaxtrav.agents.dqn import AgentConfig, make_train
from jaxtrav.agents.qat import Agent
from jaxtrav.config import (CONFIG_NAMES, SHIELD_COLUMNS, SHIELD_FAST_COLUMNS, STALL_ESCAPES, VETO_REFERENCES, SimConfig,
                            check_at_least, check_key, to_dict)
from jaxtrav.env.traverse import TraverseEnv
from jaxtrav.eval import plots
from jaxtrav.eval.rollout import Rollouts
from jaxtrav.eval.suite import suite_env
from jaxtrav.robot.mjcf import LowestContact, build_mjcf
from jaxtrav.sensing.observation import (HEIGHT_CLIP, SHIELD_LINES, SHIELD_PROBES, ObsSpec,
                                         current_unit, shield_fast_speed)
from jaxtrav.terrain import make_bank


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """The greedy evaluation at the end of training. It runs on ``val`` (or ``train``), never on ``test``:
    the test suite is reported once, through ``eval.py``, after every choice was made on ``val``."""
    suite: str = "val"             # terrain split: "val" (selection) or "train"
    per_family: int = 8            # terrains per family
    episodes_per_terrain: int = 3  # episodes per terrain (other speeds, noise, start configurations)
    terrain_seed: int = 12345      # draws the suite's terrains (a stream no training bank uses)
    seed: int = 0                  # episode randomness (start configuration, speed, sensing noise)
    # While training: the greedy policy on a small val suite every ``greedy_every`` chunks (0: never), beside
    # the exploring behaviour policy's numbers, so that a collapse of the greedy gate shows in the logs.
    greedy_every: int = 5
    greedy_per_family: int = 4     # 2 missed a gate that crossed only 54 % of val's foil pits (docs/training.md)
    # Which iterate of each seed the run keeps (what the final evaluation, eval.py, distillation and export
    # read): "last", or "best": at every greedy check, the greedy policy's success on a selection suite of
    # held-out training-range terrains (the train split's families, training-only ones included,
    # ``select_per_family`` a family drawn with ``select_terrain_seed``, a stream the training bank does not
    # use), the later of equal scores winning. Early stopping on data the run may see: val and test are
    # never read, so val still judges the run.
    select: str = "last"
    select_per_family: int = 4
    select_terrain_seed: int = 777

    def validate(self, p: str) -> None:
        check_key(self.suite in ("train", "val"), f"{p}.suite",
               f"must be 'val' or 'train', got {self.suite!r} (the test suite is reached only through eval.py)")
        check_at_least(self, p, {"per_family": 1, "episodes_per_terrain": 1, "greedy_per_family": 1,
                                 "select_per_family": 1})
        check_key(self.greedy_every >= 0, f"{p}.greedy_every", "must be >= 0 (0: no greedy eval while training)")
        check_key(self.select in ("last", "best"), f"{p}.select", f"must be 'last' or 'best', got {self.select!r}")
        check_key(self.select == "last" or self.greedy_every >= 1, f"{p}.select",
                  "'best' picks among the greedy checks: needs eval.greedy_every >= 1")


@dataclasses.dataclass(frozen=True)
class RLConfig:
    """Top-level config of the RL job."""
    job: str = "rl"
    run: str = "rl_quick"              # checkpoints/<run>/
    seed: int = 0                      # the run's seed when ``seeds`` is empty
    seeds: tuple = ()                  # several seeds, trained at once (vmapped); --seeds 0,1,2 overrides
    sim: SimConfig = dataclasses.field(default_factory=SimConfig)
    train_per_family: int = 24         # train-range terrains per family in the training bank
    agent: AgentConfig = dataclasses.field(default_factory=AgentConfig)
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)
    chunk_iters: int = 50              # iterations per compiled chunk: the progress/metrics/checkpoint step
    keep_checkpoints: int = 2

    def validate(self, p: str = "") -> None:
        check_key(self.job == "rl", "job", "must be 'rl' for this config")
        self.sim.validate("sim")
        self.sim.dynamics.check_trainable("sim.dynamics")
        self.agent.validate("agent")
        self.eval.validate("eval")
        check_key(self.train_per_family >= 1, "train_per_family", "must be >= 1")
        check_key(self.chunk_iters >= 1, "chunk_iters", "must be >= 1")
        check_key(self.agent.iterations % self.chunk_iters == 0, "agent.iterations",
               f"must be a multiple of chunk_iters ({self.chunk_iters})")
        check_key(self.keep_checkpoints >= 1, "keep_checkpoints", "must be >= 1")
        check_key(all(isinstance(x, int) for x in self.seeds) and len(set(self.seeds)) == len(self.seeds), "seeds",
               "must be distinct integers")
        check_key(self.agent.eps > -1e9, "agent.eps", "must be a number")
        check_key(not self.agent.hazard_veto or self.sim.terrain.hazard_drop < HEIGHT_CLIP, "sim.terrain.hazard_drop",
                  f"must be below the observation's height clip ({HEIGHT_CLIP} m) for agent.hazard_veto to see it")
        sl = self.agent.shield_line
        if sl is not None:
            s = self.sim.sensing
            check_key(self.agent.track_shield, "agent.shield_line",
                      "is the track shield's window: set agent.track_shield: true, or agent.shield_line: null "
                      "to run without the shield")
            check_key(isinstance(sl, int) and s.arm_first_line <= sl <= s.arm_last_line - SHIELD_LINES + 1,
                      "agent.shield_line", f"must be a DEM line from sensing.arm_first_line ({s.arm_first_line}) to "
                      f"{s.arm_last_line - SHIELD_LINES + 1} (the window's {SHIELD_LINES} lines inside the arm's "
                      f"reach), got {sl!r}")
        check_key(self.agent.shield_probe in SHIELD_PROBES, "agent.shield_probe",
                  f"must be one of {SHIELD_PROBES}, got {self.agent.shield_probe!r}")
        check_key(self.agent.shield_probe == "nearest" or self.agent.track_shield, "agent.shield_probe",
                  "chooses the track shield's probe: set agent.track_shield: true, or agent.shield_probe: nearest")
        check_key(not self.agent.shield_fast or self.agent.track_shield, "agent.shield_fast",
                  "is the track shield's window at speed: set agent.track_shield: true, or agent.shield_fast: false")
        check_shield_columns(self.agent.shield_columns, self.agent.track_shield)
        check_shield_fast_columns(self.agent.shield_fast_columns, self.agent.shield_fast)
        check_v_veto(self.agent.v_veto_drop, "agent.v_veto_drop")
        check_v_veto(self.agent.v_veto_rise, "agent.v_veto_rise")
        check_stall(self.agent.stall_speed, self.agent.stall_current)
        check_acting_configs(self.agent.acting_configs)
        check_veto_reference(self.agent.veto_reference)
        check_stall_escape(self.agent.stall_escape, self.agent.acting_configs, self.agent.stall_speed is not None,
                           hint="set agent.stall_speed, or agent.stall_escape: best")
        check_stall_hold(self.agent.stall_hold, self.agent.stall_escape, self.agent.stall_speed is not None,
                         hint="set agent.stall_escape (and agent.stall_speed), or agent.stall_hold: null")
        check_key(self.eval.select == "last" or self.eval.select_terrain_seed != self.seed,
                  "eval.select_terrain_seed", f"must differ from the training bank's seed ({self.seed})")


def check_v_veto(height, key: str) -> None:
    """``agent.v_veto_drop`` or ``agent.v_veto_rise`` (``key``): null or a height in m the observation can
    show (ConfigError naming the key)."""
    check_key(height is None or (isinstance(height, (int, float)) and not isinstance(height, bool)
                                 and 0 < height < HEIGHT_CLIP),
              key, f"must be null or a height in m between 0 and the observation's height clip "
              f"({HEIGHT_CLIP} m), got {height!r}")


def check_stall(speed, current) -> None:
    """``agent.stall_speed`` (null or a fraction in (0, 1]) and ``agent.stall_current`` (N m, > 0): ConfigError
    naming the key."""
    number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
    check_key(speed is None or (number(speed) and 0 < speed <= 1), "agent.stall_speed",
              f"must be null or a fraction of the commanded speed in (0, 1], got {speed!r}")
    check_key(number(current) and current > 0, "agent.stall_current",
              f"must be a current in N m above 0, got {current!r}")


def check_acting_configs(configs, key: str = "agent.acting_configs") -> None:
    """``agent.acting_configs`` (or the config key ``key``): distinct names of CONFIG_NAMES, at least one
    (ConfigError naming the key)."""
    ok = (isinstance(configs, (list, tuple)) and len(configs) >= 1
          and all(isinstance(c, str) and c in CONFIG_NAMES for c in configs) and len(set(configs)) == len(configs))
    check_key(ok, key, f"must be distinct configurations of {list(CONFIG_NAMES)}, at least one, got {configs!r}")


def check_shield_columns(columns, shield: bool, key: str = "agent.shield_columns") -> None:
    """ConfigError naming ``key`` unless ``columns`` is one of SHIELD_COLUMNS, and "inner" without the shield."""
    check_key(columns in SHIELD_COLUMNS, key, f"must be one of {SHIELD_COLUMNS}, got {columns!r}")
    check_key(columns == "inner" or shield, key,
              "chooses the track shield's columns: set agent.track_shield: true, or agent.shield_columns: inner")


def check_shield_fast_columns(columns, fast: bool, key: str = "agent.shield_fast_columns") -> None:
    """ConfigError naming ``key`` unless ``columns`` is one of SHIELD_FAST_COLUMNS, and "shield" without the fast
    window."""
    check_key(columns in SHIELD_FAST_COLUMNS, key, f"must be one of {SHIELD_FAST_COLUMNS}, got {columns!r}")
    check_key(columns == "shield" or fast, key,
              "chooses the fast window's columns: set agent.shield_fast: true, or agent.shield_fast_columns: shield")


def check_veto_reference(reference, key: str = "agent.veto_reference") -> None:
    """``agent.veto_reference`` (or the config key ``key``): one of VETO_REFERENCES (ConfigError naming the key)."""
    check_key(reference in VETO_REFERENCES, key, f"must be one of {VETO_REFERENCES}, got {reference!r}")


def check_stall_escape(escape, configs, stall: bool = True, key: str = "agent.stall_escape",
                       hint: str = "act with the stall rule, or a stall escape of best") -> None:
    """``agent.stall_escape`` (or the config key ``key``): ``best``, or one of the acting configurations
    ``configs`` (names) under a stall rule (``stall``), so that a stall never drives a configuration the rule
    leaves out and the key never stands where it does nothing (ConfigError naming the key; ``hint`` says how
    to mend the second)."""
    check_key(escape in STALL_ESCAPES, key, f"must be one of {STALL_ESCAPES}, got {escape!r}")
    check_key(escape == "best" or escape in tuple(configs), key,
              f"must be best or one of the acting configurations {list(configs)}, got {escape!r}")
    check_key(escape == "best" or stall, key, f"is where the stall rule drives, and there is none: {hint}")


def check_stall_hold(hold, escape: str, stall: bool = True, key: str = "agent.stall_hold",
                     hint: str = "act with the stall rule and an escape, or no hold") -> None:
    """``agent.stall_hold`` (or the config key ``key``): null, or a fraction of the commanded speed in (0, 1] where a
    stall drives an escape (``escape`` not ``best``) under a stall rule (``stall``), so that the key never stands
    where it does nothing (ConfigError naming the key; ``hint`` says how to mend the second)."""
    number = isinstance(hold, (int, float)) and not isinstance(hold, bool)
    check_key(hold is None or (number and 0 < hold <= 1), key,
              f"must be null or a fraction of the commanded speed in (0, 1], got {hold!r}")
    check_key(hold is None or (escape != "best" and stall), key,
              f"holds the stall rule's escape (agent.stall_escape, under agent.stall_speed), and there is none: "
              f"{hint}")


def hold_under(hold, escape: str, stall_speed) -> float | None:
    """``hold`` where a stall drives ``escape`` under a stall rule at ``stall_speed``, else None (nothing to hold)."""
    return hold if escape != "best" and stall_speed is not None else None


def escape_index(escape: str) -> int | None:
    """``agent.stall_escape`` as the Agent's index into CONFIG_NAMES (None: ``best``)."""
    return None if escape == "best" else CONFIG_NAMES.index(escape)


def escape_name(index: int | None) -> str:
    """An Agent's or Student's ``stall_escape`` index as the config's name (``best`` for None)."""
    return "best" if index is None else CONFIG_NAMES[index]


def escape_under(escape: str, stall_speed) -> str:
    """``escape`` under a stall rule at ``stall_speed``, or ``best`` without one (a stall then drives nowhere)."""
    return escape if stall_speed is not None else "best"


def acting_indices(configs) -> tuple | None:
    """``agent.acting_configs`` as the Agent's indices into CONFIG_NAMES, in their order (None: all four)."""
    idx = tuple(sorted(CONFIG_NAMES.index(c) for c in configs))
    return None if idx == tuple(range(len(CONFIG_NAMES))) else idx


# ------------------------------------------------------------------------------------------ building

def training_bank(cfg: RLConfig):
    return make_bank(cfg.sim.terrain, "train", cfg.train_per_family, cfg.seed)


def make_agent(cfg: RLConfig) -> Agent:
    """The agent (networks and decision rule) an RL config trains."""
    a = cfg.agent
    bound = (cfg.sim.env.reward.stand, a.gamma) if a.stop_bound else None
    veto = cfg.sim.terrain.hazard_drop if a.hazard_veto else None
    return Agent.make(cfg.sim.sensing, a.qat_hidden, a.probe_hidden, a.eps, a.gate, a.stop, bound, veto,
                      a.track_shield, a.shield_line, a.shield_probe,
                      None if a.v_veto_drop is None else float(a.v_veto_drop),
                      None if a.v_veto_rise is None else float(a.v_veto_rise),
                      None if a.stall_speed is None else float(a.stall_speed),
                      float(a.stall_current) / current_unit(cfg.sim), acting_indices(a.acting_configs),
                      lowest_contact(cfg.sim) if a.veto_reference == "contact" else None,
                      bool(a.learn_acting_configs), escape_index(a.stall_escape),
                      shield_fast_speed(cfg.sim.sensing, cfg.sim.env.decision_dt) if a.shield_fast else None,
                      None if a.shield_columns == "inner" else ObsSpec.of(cfg.sim.sensing).shield_columns(a.shield_columns),
                      ObsSpec.of(cfg.sim.sensing).wide_columns if a.shield_fast_columns == "wide" else None,
                      None if a.stall_hold is None else float(a.stall_hold))


def lowest_contact(sim: SimConfig) -> LowestContact:
    """The robot's :class:`~jaxtrav.robot.mjcf.LowestContact` geometry under ``sim`` (its generated model's rollers)."""
    return build_mjcf(sim.robot, sim.physics, sim.terrain)[1].lowest_contact(sim.robot)


def build(cfg: RLConfig):
    """(env, agent, init, run) for a config; ``init``/``run`` as in :func:`jaxtrav.agents.dqn.make_train`."""
    env = TraverseEnv(cfg.sim, training_bank(cfg))
    agent = make_agent(cfg)
    init, run = make_train(env, agent, cfg.agent)
    return env, agent, init, run


def seed_slice(tree, i: int):
    """Seed i's part of a pytree with a leading seed axis."""
    return jax.tree.map(lambda x: x[i], tree)


def seed_keys(seeds) -> jax.Array:
    return jnp.stack([jax.random.PRNGKey(s) for s in seeds])


def run_record(cfg: RLConfig, seeds) -> dict:
    """The record (``config.json``) of an RL run of ``cfg`` over ``seeds``."""
    return runs.record(to_dict(cfg), seeds)


# ------------------------------------------------------------------------------------------ metrics

# Keys of a run's metric rows and summary that measure wall-clock time: no two runs share them.
WALL_CLOCK_KEYS = ("time_s", "greedy_eval_s", "train_time_s", "wall_s", "eval_time_s")


def chunk_row(m: dict, iteration: int, num_envs: int, elapsed: float) -> dict:
    """One metrics row from a chunk's per-iteration metrics [seeds, iters]."""
    m = {k: np.asarray(v, np.float64) for k, v in m.items()}
    eps_ = np.maximum(m["episodes"].sum(1), 1.0)
    per_seed = {
        "return": m["return_sum"].sum(1) / eps_,
        "success_rate": m["success"].sum(1) / eps_,
        "flip_or_fall_rate": np.minimum(m["flipped"] + m["fell"], m["episodes"]).sum(1) / eps_,
        "unsafe_per_episode": m["unsafe"].sum(1) / eps_,
        "probes_per_episode": m["probes"].sum(1) / eps_,
        "episodes": m["episodes"].sum(1),
        "diverged": m["diverged"].sum(1),
        "loss": m["loss"].mean(1), "loss_gate": m["loss/gate"].mean(1), "q_gate": m["q/gate"].mean(1),
        "q_stop": m["q/stop"].mean(1),
    }
    if "lagrange" in m:                      # agent.unsafe_lagrangian: the multiplier at the chunk's end
        per_seed["lagrange"] = m["lagrange"][:, -1]
    row = {"iteration": iteration, "env_steps": iteration * num_envs, "explore": float(m["explore"][0, -1]),
           "stop_probe": float(m["stop_probe"][0, -1]), "time_s": round(elapsed, 2)}
    for k, v in per_seed.items():
        row[k] = float(np.mean(v))
        row[f"{k}_per_seed"] = [float(x) for x in v]
    return row


# ------------------------------------------------------------------------------------------ evaluation

def greedy_eval(cfg: RLConfig, agent: Agent, params_per_seed, env: TraverseEnv | None = None,
                rollouts=None, policy=None) -> dict:
    """Greedy rule policy on the eval suite (``cfg.eval``: val by default), per seed. ``params_per_seed``:
    params with a leading seed axis. Returns {"per_seed": [suite results], "seeds": across-seed aggregate
    (:func:`jaxtrav.eval.metrics.seed_aggregate` of the per-family success), "success_rate": mean, ...}
    (suite results as :func:`jaxtrav.eval.suite.evaluate_policy`). To reuse one compilation across calls, pass
    the same ``policy`` (``agent.policy()``) and ``rollouts`` (:class:`jaxtrav.eval.rollout.Rollouts` on ``env``)."""
    from jaxtrav.eval.metrics import seed_aggregate
    from jaxtrav.eval.suite import evaluate_policy
    if env is None:
        env = suite_env(cfg.sim, cfg.eval.suite, cfg.eval.per_family, cfg.eval.terrain_seed)
    policy = policy if policy is not None else agent.policy()
    n = jax.tree.leaves(params_per_seed)[0].shape[0]
    per_seed = [evaluate_policy(env, policy, jax.random.PRNGKey(cfg.eval.seed), cfg.eval.episodes_per_terrain,
                                params=seed_slice(params_per_seed, i), rollouts=rollouts) for i in range(n)]
    fams = list(per_seed[0]["per_family"])
    out = {"suite": cfg.eval.suite, "per_seed": per_seed,
           "seeds": seed_aggregate([[r["per_family"][f]["success_rate"] for f in fams] for r in per_seed]),
           "families": fams}
    for k in ("success_rate", "unsafe_moves", "flipovers", "falls", "probes_per_episode", "needless_stops"):
        vals = [r["overall"][k] for r in per_seed]
        out[k] = float(np.mean(vals))
        out[f"{k}_std"] = float(np.std(vals))
    out["success_rate_worst"] = float(min(r["overall"]["success_rate"] for r in per_seed))
    return out


def greedy_row(cfg: RLConfig, agent: Agent, params_per_seed, env: TraverseEnv, rollouts=None, policy=None,
               prefix: str = "greedy_") -> dict:
    """The greedy policy's success, unsafe moves, crashes and probes per episode on ``env`` (the small val
    suite of ``cfg.eval.greedy_per_family`` terrains a family, or the selection suite), one episode a
    terrain, per seed and their mean, as ``<prefix>*`` keys of a metrics row (``rollouts``, ``policy``: as
    :func:`greedy_eval`)."""
    ev = greedy_eval(dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, episodes_per_terrain=1)),
                     agent, params_per_seed, env, rollouts, policy)
    row = {}
    for k in ("success_rate", "unsafe_moves", "probes_per_episode", "needless_stops"):
        vals = [r["overall"][k] for r in ev["per_seed"]]
        row[f"{prefix}{k}"] = float(np.mean(vals))
        row[f"{prefix}{k}_per_seed"] = [float(v) for v in vals]
    crashes = [r["overall"]["flipovers"] + r["overall"]["falls"] for r in ev["per_seed"]]
    row[f"{prefix}crashes"], row[f"{prefix}crashes_per_seed"] = float(np.mean(crashes)), [float(c) for c in crashes]
    return row


def final_read_is_greedy_check(cfg: RLConfig) -> bool:
    """Whether the run's final val read can reuse the greedy checks' env and compiled rollout: the same suite and
    terrains, and the same physics step (the checks step as training does, the final read as an evaluation)."""
    return (cfg.eval.suite == "val" and cfg.eval.per_family == cfg.eval.greedy_per_family
            and cfg.sim.physics.timestep == cfg.sim.physics.eval_timestep)


def selection_env(cfg: RLConfig) -> TraverseEnv:
    """The suite ``eval.select: best`` scores iterates on: held-out terrains of the training split, stepped at
    training's ``sim.physics.timestep`` (part of training, not an evaluation)."""
    return suite_env(cfg.sim, "train", cfg.eval.select_per_family, cfg.eval.select_terrain_seed, step="train")


def greedy_check_env(cfg: RLConfig) -> TraverseEnv:
    """The small val suite training watches its greedy policy on every ``eval.greedy_every`` chunks
    (``eval.greedy_per_family`` terrains a family), stepped at training's ``sim.physics.timestep``; the run's
    final val read (:func:`greedy_eval`) steps at ``sim.physics.eval_timestep``, as every evaluation does."""
    return suite_env(cfg.sim, "val", cfg.eval.greedy_per_family, cfg.eval.terrain_seed, step="train")


def initial_kept(params_per_seed) -> dict:
    """The kept iterate before any check: {"params": params [S, ...], "score": f32 [S] (-1, below any
    success rate), "iteration": int32 [S]}."""
    n = jax.tree.leaves(params_per_seed)[0].shape[0]
    return {"params": params_per_seed, "score": jnp.full((n,), -1.0, jnp.float32),
            "iteration": jnp.zeros((n,), jnp.int32)}


def keep_best(kept: dict, params_per_seed, score, iteration: int) -> dict:
    """Per seed, the better of the kept iterate and this one (params with a leading seed axis, ``score``
    [S], higher is better); on equal scores the later iterate (more trained, same evidence)."""
    score = jnp.asarray(score, jnp.float32)
    better = score >= kept["score"]
    pick = lambda k, p: jnp.where(better.reshape((-1,) + (1,) * (p.ndim - 1)), p, k)
    return {"params": jax.tree.map(pick, kept["params"], params_per_seed),
            "score": jnp.where(better, score, kept["score"]),
            "iteration": jnp.where(better, jnp.int32(iteration), kept["iteration"])}


class TensorBoard:
    """Metrics rows as TensorBoard scalars (tensorboardX, which brax already installs): ``mean/<key>``
    and ``seed<s>/<key>`` for every per-seed value."""

    def __init__(self, logdir: Path, seeds):
        from tensorboardX import SummaryWriter
        self.writer, self.seeds = SummaryWriter(str(logdir)), list(seeds)

    def write(self, row: dict) -> None:
        step = row["env_steps"]
        for k, v in row.items():
            if k.endswith("_per_seed"):
                for s, x in zip(self.seeds, v):
                    self.writer.add_scalar(f"seed{s}/{k[:-9]}", x, step)
            elif isinstance(v, (int, float)) and k not in ("iteration", "env_steps"):
                self.writer.add_scalar(f"mean/{k}", v, step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


# ------------------------------------------------------------------------------------------ the job

def train(cfg: RLConfig, out: Path, seeds=None, resume: bool = False, log=print, progress: bool = True,
          evaluate: bool = True, on_chunk=None) -> dict:
    """Train ``cfg`` for every seed at once (vmapped) under ``out``; returns the summary (also eval.json).
    ``on_chunk(row)``, if given, is called with each chunk's metrics row once its checkpoint is saved."""
    seeds = tuple(seeds) if seeds else (tuple(cfg.seeds) or (cfg.seed,))
    runs.prepare(out, run_record(cfg, seeds), resume, log)
    t0 = time.time()
    _, agent, init, run = build(cfg)
    init_v = jax.jit(jax.vmap(init))
    run_v = jax.jit(jax.vmap(lambda ts: run(ts, cfg.chunk_iters)))
    ts = init_v(seed_keys(seeds))
    select = cfg.eval.select == "best"
    kept = initial_kept(ts.params) if select else None
    mngr = runs.checkpoint_manager(out, cfg.keep_checkpoints)
    rows, start = [], 0
    if resume and mngr.latest_step() is not None:
        got = runs.restore(mngr, ts, {"kept": kept} if select else None)
        start, ts, rows = got.step, got.state, got.rows
        kept = got.extra.get("kept")
        for e in got.errors:
            log(f"warning: {e}")
        log(f"resumed from iteration {start}")
    n_chunks = cfg.agent.iterations // cfg.chunk_iters
    greedy_env = greedy_rollouts = greedy_policy = None
    if cfg.eval.greedy_every:
        greedy_env = greedy_check_env(cfg)
        greedy_rollouts, greedy_policy = Rollouts(greedy_env), agent.policy()   # one compilation for the run
    if select:
        sel_env = selection_env(cfg)
        sel_rollouts = Rollouts(sel_env)
    tb = TensorBoard(out / "tb", seeds)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=cfg.agent.iterations, initial=start, unit="it", desc=cfg.run, dynamic_ncols=True)
    elapsed0 = rows[-1]["time_s"] if rows else 0.0
    t_run = time.time()
    for c in range(start // cfg.chunk_iters, n_chunks):
        ts, m = run_v(ts)
        it = (c + 1) * cfg.chunk_iters
        row = chunk_row(jax.device_get(m), it, cfg.agent.num_envs, elapsed0 + time.time() - t_run)
        if greedy_env is not None and ((c + 1) % cfg.eval.greedy_every == 0 or c + 1 == n_chunks):
            t_g = time.time()
            row.update(greedy_row(cfg, agent, ts.params, greedy_env, greedy_rollouts, greedy_policy))
            if select:
                row.update(greedy_row(cfg, agent, ts.params, sel_env, sel_rollouts, greedy_policy, "select_"))
                kept = keep_best(kept, ts.params, row["select_success_rate_per_seed"], it)
                row["kept_iteration_per_seed"] = [int(x) for x in np.asarray(kept["iteration"])]
            row["greedy_eval_s"] = round(time.time() - t_g, 2)
        rows.append(row)
        tb.write(row)
        runs.save(mngr, it, ts, rows, {"kept": kept} if select else None)
        runs.write_jsonl(out / "metrics.jsonl", rows)
        if on_chunk is not None:
            on_chunk(row)
        if bar is not None:
            bar.update(cfg.chunk_iters)
            post = dict(ret=f"{row['return']:.2f}", success=f"{row['success_rate']:.2f}",
                        probes=f"{row['probes_per_episode']:.1f}", explore=f"{row['explore']:.2f}")
            if "greedy_success_rate" in row:
                post.update(greedy=f"{row['greedy_success_rate']:.2f}", g_probes=f"{row['greedy_probes_per_episode']:.1f}")
            bar.set_postfix(**post)
        else:
            greedy = (f"; greedy on val: success {row['greedy_success_rate']:.2f} unsafe "
                      f"{row['greedy_unsafe_moves']:.1f} probes/ep {row['greedy_probes_per_episode']:.2f}"
                      if "greedy_success_rate" in row else "")
            log(f"iteration {it}/{cfg.agent.iterations}: return {row['return']:.2f} "
                f"success {row['success_rate']:.2f} probes/ep {row['probes_per_episode']:.2f} (exploring)" + greedy)
    if bar is not None:
        bar.close()
    tb.close()
    runs.write_jsonl(out / "metrics.jsonl", rows)
    if rows:
        plots.learning_curve(rows, out / "learning_curve.png", f"{cfg.run}, seeds {list(seeds)}")
    summary = {"run": cfg.run, "seeds": list(seeds), "iterations": cfg.agent.iterations,
               "env_steps": cfg.agent.iterations * cfg.agent.num_envs,
               "train_time_s": rows[-1]["time_s"] if rows else 0.0, "wall_s": round(time.time() - t0, 1)}
    params = ts.params
    if select:
        params = kept["params"]
        summary["kept_iteration"] = [int(x) for x in np.asarray(kept["iteration"])]
    if evaluate:
        t1 = time.time()
        summary["eval"] = (greedy_eval(cfg, agent, params, greedy_env, greedy_rollouts, greedy_policy)
                           if final_read_is_greedy_check(cfg) else greedy_eval(cfg, agent, params))
        summary["eval_time_s"] = round(time.time() - t1, 1)
        runs.write_json(out / "eval.json", summary)
    return summary


def format_summary(summary: dict) -> str:
    """A few lines for the terminal: training time and the greedy eval (success with its bootstrap
    interval per seed, the worst seed, the across-seed mean and IQM with their intervals)."""
    lines = [(f"run {summary['run']}: {summary['env_steps']} decisions per seed in {summary['train_time_s']:.0f} s "
             f"of training ({summary['wall_s']:.0f} s in all), seeds {summary['seeds']}")]
    if "kept_iteration" in summary:
        lines.append("kept iterate per seed (best greedy success on the selection suite): "
                     + ", ".join(f"{s}: {i}" for s, i in zip(summary["seeds"], summary["kept_iteration"])))
    ev = summary.get("eval")
    if ev:
        from jaxtrav.eval.suite import pct_ci
        agg = ev["seeds"]
        ci = lambda v: f"[{100 * v[0]:.1f}, {100 * v[1]:.1f}]"
        lines.append(f"greedy policy on the {ev['suite']} suite ({ev['per_seed'][0]['overall']['episodes']} episodes "
                     f"a seed): success % per seed " + ", ".join(
                         f"{s}: {pct_ci(r['overall'], 1)}" for s, r in zip(summary["seeds"], ev["per_seed"])))
        lines.append(f"  mean {100 * agg['mean']:.1f} {ci(agg['mean_ci'])}, worst seed {100 * agg['worst']:.1f}, "
                     f"IQM {100 * agg['iqm']:.1f} {ci(agg['iqm_ci'])} (per-family success, stratified bootstrap); "
                     f"unsafe moves {ev['unsafe_moves']:.1f}, flip-overs {ev['flipovers']:.1f}, falls {ev['falls']:.1f}, "
                     f"needless stops {ev['needless_stops']:.1f}, probes/episode {ev['probes_per_episode']:.2f} "
                     "(means over seeds)")
        lines.append("  success per family (mean over seeds): " + ", ".join(
            f"{f} {np.mean([r['per_family'][f]['success_rate'] for r in ev['per_seed']]):.2f}" for f in ev["families"]))
    return "\n".join(lines)
