"""The thesis's trees-plus-labels pipeline, reimplemented on the simulator (read top to bottom).

1. Record driving data at 2 Hz on the train terrain ranges: the operator drives forward and a scripted
   flipper policy, the one a competent operator would use, picks the configuration (with a random one a
   fraction ``random_action_prob`` of the time, so that every configuration and the dangerous states appear),
   and probes unknown arm cells like the thesis's random strategy.
2. Label automatically (the annotator): from every recorded state, branch a batched rollout of every
   configuration for ``horizon`` decisions and score the outcomes (see :func:`label_outcomes`); the NaN-mode
   label in [-0.5, 1.0] says how much the missing DEM information matters (:func:`nan_labels`).
3. Fit a regression forest per configuration and one for the NaN mode (:mod:`jaxtrav.baseline.trees`) on
   F_H Model 4 and, as the thesis's first model, on the raw F (210).
4. Learn the probe strategy Q_EX by first-visit Monte Carlo control (:mod:`jaxtrav.baseline.probe_mc`) on
   recorded full DEMs with the arm lines hidden, gated by the NaN forest.

``python train.py --config configs/tree_baseline.yaml`` runs it and saves under ``checkpoints/<run>/``.
"""
from __future__ import annotations

import dataclasses
import json
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrav.baseline import probe_mc
from jaxtrav.baseline.trees import Forest, fit_forest
from jaxtrav.config import CONFIG_NAMES, EPS, SimConfig, check_at_least, check_key, to_dict
from jaxtrav.env.traverse import FIRST_PROBE, N_CONFIGS, STOP, TraverseEnv, where_batch
from jaxtrav.sensing import dem as dem_lib
from jaxtrav.sensing import features
from jaxtrav.terrain import make_bank

I, V, L, U = range(4)


@dataclasses.dataclass(frozen=True)
class ForestConfig:
    n_trees: int = 10
    max_depth: int = 8
    min_leaf: int = 5
    max_features: int = 0          # features tried per split (0: all)

    def validate(self, p: str) -> None:
        check_at_least(self, p, {"n_trees": 1, "max_depth": 1, "min_leaf": 1, "max_features": 0})


@dataclasses.dataclass(frozen=True)
class TreeBaselineConfig:
    """Every setting of the tree baseline, with its default."""
    job: str = "tree_baseline"
    run: str = "tree_baseline"           # checkpoints/<run>/
    sim: SimConfig = dataclasses.field(default_factory=SimConfig)
    seed: int = 0
    # recording
    per_family: int = 4                  # train-range terrains per family
    repeats: int = 2                     # episodes per terrain
    record_decisions: int = 40           # decisions recorded per episode (2 Hz)
    random_action_prob: float = 0.2      # the scripted operator picks a random configuration this often
    rise: float = 0.06                   # m: a rise ahead above this calls for L (scripted operator)
    drop: float = 0.06                   # m: a drop ahead below -drop calls for U
    slope: float = 0.15                  # rad of |pitch| above which the scripted operator uses I
    # annotator
    horizon: int = 4                     # decisions each configuration is rolled out for (2 s)
    optimal_margin: float = 0.02         # score within this of the best: optimal (1.0)
    suboptimal_margin: float = 0.10      # within this: suboptimal (0.5); else indifferent (0.0)
    comfort_angle: float = 0.35          # rad of |pitch| or |roll| beyond which the score is penalised
    angle_weight: float = 0.5            # score per rad beyond the comfort angle
    hidden_change: float = 0.05          # m: a hidden cell "matters" if its true height differs this much
    # trees
    forest: ForestConfig = dataclasses.field(default_factory=ForestConfig)
    raw_forest: ForestConfig = dataclasses.field(default_factory=lambda: ForestConfig(n_trees=5, max_features=30))
    # probe strategy
    eps: float = EPS
    qex_episodes: int = 200_000
    qex_explore: float = 0.1
    qex_batch: int = 4096
    # offline evaluation
    test_seed: int = 1                   # seed of the unseen test states
    perturb_std: float = 0.04            # m: DEM noise of the perturbed train states (thesis: N(0, 4 cm))

    def validate(self, p: str = "") -> None:
        self.sim.validate("sim")
        self.sim.dynamics.check_trainable("sim.dynamics")
        check_key(self.job == "tree_baseline", "job", "must be 'tree_baseline' for this config")
        for k in ("per_family", "repeats", "record_decisions", "horizon", "qex_batch"):
            check_key(getattr(self, k) >= 1, k, "must be >= 1")
        check_key(0 <= self.random_action_prob <= 1, "random_action_prob", "must be in [0, 1]")
        check_key(0 <= self.optimal_margin <= self.suboptimal_margin, "suboptimal_margin",
               "need 0 <= optimal_margin <= suboptimal_margin")
        check_key(self.qex_episodes >= 0, "qex_episodes", "must be >= 0")
        check_key(0 <= self.qex_explore <= 1, "qex_explore", "must be in [0, 1]")
        check_key(self.perturb_std >= 0, "perturb_std", "must be >= 0")
        self.forest.validate("forest")
        self.raw_forest.validate("raw_forest")


# ------------------------------------------------------------------------------------ 1. recording

def scripted_action(env: TraverseEnv, cfg: TreeBaselineConfig, sim, key) -> jax.Array:
    """The competent operator's choice for one env (vmappable): probe unknown arm cells, stop before a
    failed probe, L before a rise, U before a drop, I on slopes, V on the flat; sometimes a random
    configuration."""
    s = env.cfg.sensing
    h, n, failed = env.dem(sim)
    roll, pitch, _ = dem_lib.quat_to_rpy(sim.qpos[3:7])
    arm = slice(s.arm_first_line - 1, s.arm_last_line)
    unknown = jnp.isnan(h[arm]).reshape(-1)
    k_cell, k_rand, k_c = jax.random.split(key, 3)
    probe_cell = jnp.argmax(jax.random.uniform(k_cell, unknown.shape) * unknown)
    ahead = h[s.front_first_line - 1:s.front_first_line + 5]                    # lines 11..16
    lines = jnp.where(jnp.isnan(ahead).all(1), 0.0, jnp.nanmean(jnp.where(jnp.isnan(ahead), jnp.nan, ahead), 1))
    rise, drop = jnp.max(lines), jnp.min(lines)
    conf = jnp.where(rise > cfg.rise, L, jnp.where(drop < -cfg.drop, U, jnp.where(jnp.abs(pitch) > cfg.slope, I, V)))
    conf = jnp.where(jax.random.uniform(k_rand) < cfg.random_action_prob, jax.random.randint(k_c, (), 0, 4), conf)
    act = jnp.where(failed[arm].any(), STOP, conf)
    return jnp.where(unknown.sum() > 2, FIRST_PROBE + probe_cell, act).astype(jnp.int32)


def record(env: TraverseEnv, cfg: TreeBaselineConfig, terrain_ids: np.ndarray, key) -> dict:
    """Drive one episode per terrain id; returns per-sample arrays (alive steps only) including the
    simulator states to branch from."""
    tids = jnp.asarray(terrain_ids, jnp.int32)
    b = len(terrain_ids)

    @jax.jit
    def run(key):
        k0, key = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k0, b), tids, jnp.full(b, V, jnp.int32))

        def body(carry, _):
            state, done, key = carry
            key, ka = jax.random.split(key)
            ps = state.pipeline_state
            action = jax.vmap(lambda s, k: scripted_action(env, cfg, s, k))(ps, jax.random.split(ka, b))
            # obs: the env's NaN-free observation of the same state (what a learned policy sees), so that
            # an RL policy can be graded against the annotator on the very states the trees are.
            out = {"sim": ps, "f": jax.vmap(env.f_vector)(ps), "obs": state.obs,
                   "privileged": state.info["privileged"], "action": action, "alive": ~done}
            nxt = jax.vmap(env.step)(state, action)
            state = where_batch(done, state, nxt)
            return (state, done | nxt.done.astype(bool), key), out
        _, out = jax.lax.scan(body, (state, jnp.zeros(b, bool), key), None, length=cfg.record_decisions)
        return out
    out = jax.tree.map(np.asarray, run(key))
    alive = out["alive"]                                              # [T, B]
    ep, step = np.nonzero(alive.T)                                    # episode-major order

    def take(x):
        return x.transpose((1, 0) + tuple(range(2, x.ndim)))[ep, step]
    return {"sim": jax.tree.map(take, out["sim"]), "f": take(out["f"]), "obs": take(out["obs"]),
            "privileged": take(out["privileged"]), "action": take(out["action"]), "episode": ep.astype(np.int32),
            "step": step.astype(np.int32), "terrain_id": np.asarray(terrain_ids)[ep]}


# ------------------------------------------------------------------------------------ 2. annotator

def branch_outcomes(env: TraverseEnv, sims, horizon: int, chunk: int = 1024) -> dict:
    """Roll every configuration out for ``horizon`` decisions from each state. Returns arrays [n, 4]:
    progress (m), max |pitch|, max |roll| (rad), crash (flip, fall, left map or divergence)."""
    n = int(np.asarray(sims.qpos).shape[0])

    @jax.jit
    def run(sim_chunk, config):
        m = sim_chunk.qpos.shape[0]
        zero = jnp.zeros(m)
        from brax.envs.base import State
        metrics = {k: zero for k in env.metric_names()}
        st = State(pipeline_state=sim_chunk, obs=jnp.zeros((m, env.observation_size)), reward=zero, done=zero,
                   metrics=metrics, info={"privileged": jnp.zeros((m, 2 * env.cfg.sensing.dem_lines * env.cfg.sensing.dem_cols)),
                                          "family": jnp.zeros(m, jnp.int32), "passable": jnp.zeros(m, bool),
                                          "truncation": zero})
        x0 = sim_chunk.qpos[:, 0]

        def body(carry, _):
            st, done, mp, mr, crash = carry
            nxt = jax.vmap(env.step)(st, jnp.full(m, config, jnp.int32))
            alive = ~done
            c = (nxt.metrics["flipped"] + nxt.metrics["fell"] + nxt.metrics["left_map"] + nxt.metrics["diverged"]) > 0
            mp = jnp.where(alive, jnp.maximum(mp, nxt.metrics["abs_pitch"]), mp)
            mr = jnp.where(alive, jnp.maximum(mr, nxt.metrics["abs_roll"]), mr)
            crash = crash | (alive & c)
            st = where_batch(done, st, nxt)
            return (st, done | nxt.done.astype(bool), mp, mr, crash), None
        init = (st, jnp.zeros(m, bool), zero, zero, jnp.zeros(m, bool))
        (st, _, mp, mr, crash), _ = jax.lax.scan(body, init, None, length=horizon)
        return st.pipeline_state.qpos[:, 0] - x0, mp, mr, crash

    out = {k: np.zeros((n, N_CONFIGS)) for k in ("progress", "max_pitch", "max_roll", "crash")}
    for start in range(0, n, chunk):
        idx = np.arange(start, min(start + chunk, n))
        pad = np.concatenate([idx, np.full(chunk - len(idx), idx[-1])]) if len(idx) < chunk else idx
        sub = jax.tree.map(lambda x: jnp.asarray(x[pad]), sims)
        for c in range(N_CONFIGS):
            p, mp, mr, cr = (np.asarray(v)[:len(idx)] for v in run(sub, c))
            out["progress"][idx, c], out["max_pitch"][idx, c] = p, mp
            out["max_roll"][idx, c], out["crash"][idx, c] = mr, cr
    out["crash"] = out["crash"].astype(bool)
    return out


def label_outcomes(out: dict, cfg: TreeBaselineConfig) -> np.ndarray:
    """Thesis labels [n, 4] from branch outcomes.

    score = progress (m) - angle_weight * (max|pitch| + max|roll| beyond comfort_angle, rad).
    -1.0 unacceptable: the configuration flips, falls, leaves the map or diverges within the horizon;
     1.0 optimal: score within optimal_margin of the best acceptable configuration;
     0.5 suboptimal: within suboptimal_margin; 0.0 indifferent: acceptable but worse.
    When nothing is acceptable (a cliff ahead), every configuration is -1.0, as in the thesis.
    """
    excess = np.maximum(0, out["max_pitch"] - cfg.comfort_angle) + np.maximum(0, out["max_roll"] - cfg.comfort_angle)
    score = out["progress"] - cfg.angle_weight * excess
    score = np.where(out["crash"], -np.inf, score)
    best = score.max(1, keepdims=True)
    labels = np.where(score >= best - cfg.optimal_margin, 1.0, np.where(score >= best - cfg.suboptimal_margin, 0.5, 0.0))
    return np.where(out["crash"], -1.0, labels)


def nan_labels(f: np.ndarray, privileged: np.ndarray, cfg: TreeBaselineConfig, sensing) -> np.ndarray:
    """NaN-mode labels [n] in [-0.5, 1.0]: how much the missing DEM information matters.

    m = fraction of unknown cells in DEM lines 11..16 (the lines F_H Model 4 reads ahead); a hidden cell
    *matters* when it hides a hazard or its true height differs from the mean of the known cells of its
    line (or, for an all-unknown line, of the nearest known line behind it) by more than hidden_change.
    label = -0.5 when nothing is missing, else -0.5 + 1.5 * min(1, m + 0.5 * matters): a few harmless
    unknown cells stay below eps = 0.25, a hidden drop or pit is at or above it, an empty DEM ahead is 1.0.
    """
    lines, cols = sensing.dem_lines, sensing.dem_cols
    dem = f[:, : lines * cols].reshape(-1, lines, cols)
    true = privileged[:, : lines * cols].reshape(-1, lines, cols)
    hazard = privileged[:, lines * cols:].reshape(-1, lines, cols) > 0.5
    a, b = sensing.front_first_line - 1, sensing.front_first_line + 5
    win, twin, hwin = dem[:, a:b], true[:, a:b], hazard[:, a:b]
    unknown = np.isnan(win)
    m = unknown.mean((1, 2))
    # reference height per line: mean of its known cells, else the nearest known line behind
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)       # all-NaN lines: handled just below
        ref = np.nanmean(dem[:, :b], axis=2)                          # [n, b]
    for j in range(1, b):
        ref[:, j] = np.where(np.isnan(ref[:, j]), ref[:, j - 1], ref[:, j])
    ref = np.nan_to_num(ref[:, a:b], nan=0.0)
    changed = np.abs(twin - ref[:, :, None]) > cfg.hidden_change
    matters = (unknown & (hwin | changed)).any((1, 2))
    return np.where(m == 0, -0.5, -0.5 + 1.5 * np.minimum(1.0, m + 0.5 * matters))


# ------------------------------------------------------------------------------------ features

_MODEL4 = jax.jit(jax.vmap(features.model4))


def model4(f: np.ndarray) -> np.ndarray:
    """F_H Model 4 [n, 20] from F [n, 210] (numpy in and out)."""
    out = []
    for s in range(0, len(f), 8192):
        out.append(np.asarray(_MODEL4(jnp.asarray(f[s:s + 8192], jnp.float32))))
    return np.concatenate(out) if out else np.zeros((0, features.FH_SIZE), np.float32)


def perturb_dem(f: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """F with N(0, std) added to its 100 DEM heights (NaN stay NaN), as the thesis's test set."""
    f = f.copy()
    f[:, :100] += rng.normal(0, std, (len(f), 100))
    return f


# ------------------------------------------------------------------------------------ the baseline

@dataclasses.dataclass
class TreeBaseline:
    """The fitted baseline: forests per configuration and for the NaN mode, on one feature set, and Q_EX."""
    feature_set: str                # "model4" or "raw"
    q_forests: list                 # 4 Forests (I, V, L, U)
    nan_forest: Forest
    qex: np.ndarray | None          # [7776, 25] or None
    eps: float

    def inputs(self, f: np.ndarray) -> np.ndarray:
        return model4(f) if self.feature_set == "model4" else f

    def q_values(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = self.inputs(f)
        return np.stack([t.predict(x) for t in self.q_forests], 1), self.nan_forest.predict(x)

    def to_arrays(self) -> dict:
        d = {"feature_set": np.array(self.feature_set), "eps": np.float64(self.eps)}
        for c, forest in zip(CONFIG_NAMES, self.q_forests):
            d.update(forest.to_arrays(f"q{c}_"))
        d.update(self.nan_forest.to_arrays("qNaN_"))
        if self.qex is not None:
            d["qex"] = self.qex
        return d

    @staticmethod
    def from_arrays(d) -> "TreeBaseline":
        return TreeBaseline(str(d["feature_set"]), [Forest.from_arrays(d, f"q{c}_") for c in CONFIG_NAMES],
                            Forest.from_arrays(d, "qNaN_"), np.asarray(d["qex"]) if "qex" in d else None,
                            float(d["eps"]))

    def gate_fn(self, f_template: np.ndarray, sensing) -> probe_mc.GateFn:
        """Gate over DEMs [n, lines, cols] that replace the DEM part of the F rows ``f_template`` [n, 210]."""
        k = sensing.dem_lines * sensing.dem_cols

        def gate(dems):
            f = f_template.copy()
            f[:, :k] = dems.reshape(len(dems), -1)
            return self.nan_forest.predict(self.inputs(f))
        return gate


def fit_baseline(f, labels, nan_lab, feature_set: str, fc: ForestConfig, eps: float, seed: int) -> TreeBaseline:
    x = model4(f) if feature_set == "model4" else f
    mf = fc.max_features or None
    q = [fit_forest(x, labels[:, c], fc.n_trees, fc.max_depth, fc.min_leaf, mf, seed + c) for c in range(N_CONFIGS)]
    qn = fit_forest(x, nan_lab, fc.n_trees, fc.max_depth, fc.min_leaf, mf, seed + 10)
    return TreeBaseline(feature_set, q, qn, None, eps)


def probe_problem(data: dict, sensing):
    """Full DEMs (true heights, relative) with the arm lines hidden, and their F rows: the probe MDP's
    training and test DEMs."""
    k = sensing.dem_lines * sensing.dem_cols
    true = data["privileged"][:, :k].reshape(-1, sensing.dem_lines, sensing.dem_cols)
    obs = data["f"][:, :k].reshape(true.shape)
    full = np.where(np.isnan(obs), true, obs)            # known cells as sensed, unknown ones truthfully
    hidden = np.zeros(full.shape, bool)
    hidden[:, sensing.arm_first_line - 1:sensing.arm_last_line] = True
    return full, hidden


def build_dataset(env: TraverseEnv, cfg: TreeBaselineConfig, split_seed: int, log=print) -> dict:
    """Record and annotate one dataset on the train terrain ranges."""
    bank = env.bank
    tids = np.repeat(np.arange(len(bank)), cfg.repeats)
    t0 = time.time()
    data = record(env, cfg, tids, jax.random.PRNGKey(split_seed))
    log(f"recorded {len(data['f'])} decisions from {len(tids)} episodes in {time.time() - t0:.0f} s")
    t0 = time.time()
    out = branch_outcomes(env, data["sim"], cfg.horizon)
    log(f"annotated {len(data['f'])} states x {N_CONFIGS} configurations x {cfg.horizon} decisions "
        f"in {time.time() - t0:.0f} s")
    data["labels"] = label_outcomes(out, cfg)
    data["nan_label"] = nan_labels(data["f"], data["privileged"], cfg, env.cfg.sensing)
    data["outcomes"] = out
    data.pop("sim")
    return data


def recording_bank(cfg: TreeBaselineConfig, dataset: str):
    """The terrains a dataset is recorded on: ``train`` from the train split, ``test`` (the offline test set)
    from the val split (unseen terrains of the train ranges; the test split stays for closed-loop reports)."""
    split = {"train": "train", "test": "val"}[dataset]
    return make_bank(cfg.sim.terrain, split, cfg.per_family, cfg.seed)


def train(cfg: TreeBaselineConfig, out_dir: Path, log=print) -> dict:
    """Run the whole pipeline; save trees, Q_EX, datasets and the resolved config under ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    sim = cfg.sim
    env = TraverseEnv(sim, recording_bank(cfg, "train"))
    train_data = build_dataset(env, cfg, cfg.seed, log)
    test_bank = recording_bank(cfg, "test")
    test_env = TraverseEnv(sim, test_bank)
    test_data = build_dataset(test_env, cfg, cfg.test_seed, log)
    results = {}
    for fs, fc in (("model4", cfg.forest), ("raw", cfg.raw_forest)):
        t0 = time.time()
        model = fit_baseline(train_data["f"], train_data["labels"], train_data["nan_label"], fs, fc, cfg.eps, cfg.seed)
        log(f"fitted forests on {fs} features in {time.time() - t0:.0f} s")
        if fs == "model4" and cfg.qex_episodes > 0:
            full, hidden = probe_problem(train_data, sim.sensing)
            mdp = probe_mc.ProbeMDP(sim.sensing.arm_first_line, sim.sensing.arm_last_line, sim.sensing.dem_cols,
                                    eps=cfg.eps)
            t0 = time.time()
            f_rows = train_data["f"]
            every = max(cfg.qex_episodes // 10, 1)

            def progress(n):
                if n % every < cfg.qex_batch or n == cfg.qex_episodes:
                    log(f"  Q_EX episodes {n}/{cfg.qex_episodes}")
            # Each episode's gate uses its own recorded F row (pitch, speeds), with the DEM replaced.
            model.qex, _ = probe_mc.train_qex(full, hidden, lambda idx: model.gate_fn(f_rows[idx], sim.sensing), mdp,
                                              cfg.qex_episodes, cfg.qex_batch, cfg.qex_explore, cfg.seed, progress)
            log(f"Q_EX: {cfg.qex_episodes} episodes of Monte Carlo control in {time.time() - t0:.0f} s")
        np.savez(out_dir / f"trees_{fs}.npz", **model.to_arrays())
        results[fs] = model
    np.savez(out_dir / "dataset_train.npz", **_flat(train_data))
    np.savez(out_dir / "dataset_test.npz", **_flat(test_data))
    (out_dir / "config.json").write_text(json.dumps(to_dict(cfg), indent=1))
    return {"models": results, "train": train_data, "test": test_data}


def _flat(data: dict) -> dict:
    out = {}
    for k, v in data.items():
        if isinstance(v, dict):
            out.update({f"{k}_{kk}": vv for kk, vv in v.items()})
        else:
            out[k] = v
    return out
