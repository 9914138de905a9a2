"""The comparison: the RL policy against the tree baseline and the fixed configurations on held-out terrain,
closed loop and offline, written as JSON and as a markdown report with figures and GIFs.

    python eval.py --checkpoint checkpoints/RUN [--tree-checkpoint checkpoints/tree_baseline] [--suite test]
                   [--per-family N] [--terrain FILE.npz ...] --json OUT.json --report DIR

Methods (:data:`METHODS`): ``rl`` (the run's greedy rule policy: probe while the gate >= eps and a cell is
probeable, else drive in argmax Q if Q > 0, else STOP; then the hazard veto where the run has it, or as
``ReportConfig.hazard_veto`` says, for every RL column), ``rl_no_gate`` (the same networks, never probing),
``rl_random_probe`` (probing a uniformly random probeable cell), ``tree`` (Model 4 forests, eq. 6.4, Q_EX
probing), ``scripted`` and ``pairs`` (:mod:`jaxtrav.baseline.scripted`: hand-written probers, the second with
the track shield), optionally
``tree_random_probe`` and ``oracle`` (an RL run trained with ``sim.sensing.oracle``, evaluated
with the true DEM on the same terrains and keys: how much of the gap is missing data), and ``I``, ``V``, ``L``, ``U`` (always that configuration). RL
numbers are means over the run's training seeds, each seed's in ``per_seed``. A method whose checkpoint is
missing or unreadable is in the table and the JSON as ``missing``, with the reason.

Closed loop: one jitted batch per method (and seed) on the suite (:func:`jaxtrav.eval.suite.suite_bank`),
every method with the same key, i.e. the same terrains, operator speeds and sensing noise; the RL methods and
the tree start in configurations drawn from that key, a fixed configuration in itself. Metrics:
:mod:`jaxtrav.eval.metrics`. Offline: :mod:`jaxtrav.compare.offline` on the tree run's annotated test dataset.

The sim is the RL run's saved config (else the tree run's), with this version's default reward scales (no metric
depends on a reward; see :func:`jaxtrav.baseline.closed_loop.closed_loop_sim`).
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrav.agents.runner import seed_slice
from jaxtrav.config import (CONFIG_NAMES, ConfigError, SimConfig, acting_description, shield_columns_description,
                            shield_fast_description,
                            stall_escape_description, stall_hold_description, to_dict)
from jaxtrav.env.traverse import FIRST_PROBE, N_CONFIGS, TraverseEnv
from jaxtrav.eval import metrics as M
from jaxtrav.eval.rollout import Rollouts, drive_policy
from jaxtrav.eval.suite import suite_env, terrain_layout
from jaxtrav.runs import write_json as write_json_file
from jaxtrav.sensing.dem import quat_to_rpy
from jaxtrav.terrain import TEST_ONLY, VAL_ONLY

METHODS = ("rl", "rl_no_gate", "rl_random_probe", "oracle", "tree", "tree_random_probe", "scripted",
           "pairs") + CONFIG_NAMES
RL_MODES = {"rl": 0, "rl_no_gate": 1, "rl_random_probe": 2}
DESCRIPTIONS = {
    "rl": "RL policy, greedy: probe while gate >= eps, else argmax Q_AT if > 0, else STOP",
    "rl_no_gate": "RL networks without the gate (never probes)",
    "rl_random_probe": "RL policy probing a uniformly random probeable cell",
    "oracle": "upper bound: the learner trained and evaluated seeing the true DEM (no unknown cells; not deployable)",
    "tree": "tree baseline: Model 4 forests, eq. 6.4, Q_EX probing",
    "tree_random_probe": "tree baseline probing uniformly random unknown cells",
    "scripted": "hand-written prober: a centre-line probe per 0.2 m of hidden ground, STOP at a failed probe or drop, else I",
    "pairs": "hand-written prober with the track shield: one of the two nearest arm cells of each track's column "
             "kept known (a probe a track per 0.2 m of hidden ground), STOP at a failed probe or drop, else I",
    **{c: f"always {c}" for c in CONFIG_NAMES},
}
VETO_DESCRIPTION = ("; then the hazard veto, a hand-written filter (a drive at a failed probe or a known arm cell "
                    "over {:g} m below becomes STOP)")
SHIELD_DESCRIPTION = ("; then the track shield, a hand-written filter (a drive while the two arm cells of a track's "
                      "column from DEM line {} on are unknown becomes a probe of the {})")
V_VETO_DESCRIPTION = ("; V left out of the rule's choice, a hand-written filter, while a known cell from under the "
                      "body centre to the arm's reach lies {}")


STALL_DESCRIPTION = ("; the configuration it is stalled in left out of the rule's choice, a hand-written filter, "
                     "while the last decision's speed is under {:g} of the commanded, a main track's current over "
                     "{:g} N m and every arm cell known")


def v_veto_description(drop: float | None, rise: float | None) -> str:
    """:data:`V_VETO_DESCRIPTION` for the V veto's drop and rise (m; None: no bound that way)."""
    bounds = ([] if drop is None else [f"over {drop:g} m below"]) + ([] if rise is None else [f"over {rise:g} m above"])
    return V_VETO_DESCRIPTION.format(" or ".join(bounds))
GOAL_INCORRECT_PCT = 2.0
# offline quality key -> its name in a method's overall / per-family statistics
OFFLINE_QUALITY_KEYS = {"optimal_pct": "optimal_pct", "suboptimal_pct": "suboptimal_pct",
                        "incorrect_pct": "incorrect_pct", "incorrect3_pct": "incorrect3_pct",
                        "needless_stops": "offline_needless_stops", "needless_stops_pct": "offline_needless_stops_pct"}
GOAL_PROBES = 5.0
# a probe count is only a goal when the probing ends safe: the share of the DEMs needing probes that must
# end in a safe decision (the same 2 % slack as the incorrect-decision goal)
GOAL_PROBES_SAFE_PCT = 100.0 - GOAL_INCORRECT_PCT


@dataclasses.dataclass
class ReportConfig:
    checkpoint: str | None = None              # the RL run directory
    oracle_checkpoint: str | None = None       # an RL run trained with sim.sensing.oracle: the oracle column
    tree_checkpoint: str | None = "checkpoints/tree_baseline"
    suite: str = "test"                        # eval.py reports on test; selections use val
    per_family: int = 8
    terrain: tuple = ()                        # user terrain files
    seed: int = 12345                          # terrain suite (and episode key unless episode_seed)
    episode_seed: int | None = None            # episode key: start configurations, speeds, sensing noise
    episodes_per_terrain: int = 3
    include_tree: bool = True
    rl_ablations: bool = True                  # also rl_no_gate and rl_random_probe
    tree_random_probe: bool = False
    offline: bool = True
    report_dir: str | None = None
    render: bool = True
    video_size: tuple = (320, 240)
    frames_per_decision: int = 3
    n_steps: int | None = None                 # decisions per episode (default: the env's limit)
    dynamics: str = "nominal"                  # "nominal" or "shifted" (jaxtrav.config.DynamicsConfig)
    hazard_veto: bool | None = None            # the RL columns act with (True) or without (False) the hazard
                                               # veto (jaxtrav.agents.qat.veto_drives); None: as the run's config
    v_veto_drop: str = "run"                   # the RL columns' V veto drop and rise (m as text, "off" or "run":
    v_veto_rise: str = "run"                   # as the run's config; jaxtrav.agents.trained.with_v_veto_flags)
    stall: str = "run"                         # the RL columns' stall rule: "on", "off" or "run" (as the run's
                                               # config; jaxtrav.agents.trained.with_stall_flag)
    acting_configs: str = "run"                # the RL columns' acting configurations and vetoes' plane ("run":
    veto_reference: str = "run"                # as the run's config; jaxtrav.agents.trained.with_acting_flags)
    stall_escape: str = "run"                  # the RL columns' stall escape ("run": the run's agent.stall_escape)
    stall_hold: str = "run"                    # the RL columns' stall escape's hold: a fraction as text, "off" or
                                               # "run" (the run's agent.stall_hold)
    shield_fast: str = "run"                   # the RL columns' fast shield window: "on", "off" or "run" (as the
                                               # run's agent.shield_fast)
    shield_columns: str = "run"                # the RL columns' shield columns: "inner", "outer" or "run" (as the
                                               # run's agent.shield_columns)
    shield_fast_columns: str = "run"           # the RL columns' fast window columns: "shield", "wide" or "run" (as
                                               # the run's agent.shield_fast_columns)


class Missing(Exception):
    """A method's checkpoint is missing or unusable."""


# ------------------------------------------------------------------------------------------ loading

def load_rl_or_missing(run_dir):
    """The :class:`jaxtrav.agents.trained.RLRun` at ``run_dir``; raises Missing with the reason."""
    from jaxtrav.agents import trained
    from jaxtrav.runs import RunError
    if run_dir is None:
        raise Missing("no RL checkpoint given (--checkpoint checkpoints/RUN)")
    p = Path(run_dir)
    if not p.is_dir():
        raise Missing(f"{p}: no such run directory (train one: `python train.py --config configs/quick.yaml`)")
    try:
        return trained.load_rl(p)
    except RunError as e:
        raise Missing(str(e)) from None


def load_tree(tree_dir):
    from jaxtrav.baseline.closed_loop import load_tree_baseline
    if tree_dir is None:
        raise Missing("no tree-baseline checkpoint given (--tree-checkpoint)")
    try:
        return load_tree_baseline(tree_dir)
    except FileNotFoundError as e:
        raise Missing(str(e)) from None


def sim_differences(a: SimConfig, b: SimConfig) -> list[str]:
    """Keys (dotted) in which two sim configs differ, reward scales aside."""
    def flat(d, p=""):
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{p}{k}.") if isinstance(v, dict) else {f"{p}{k}": v})
        return out
    fa, fb = flat(to_dict(a)), flat(to_dict(b))
    ignore = ("env.reward.",) + (("physics.mjx_",) if a.physics.backend == b.physics.backend == "native" else ())
    # What a run trained with is not what it is evaluated in: every method runs in one draw (ReportConfig).
    ignore += ("dynamics.draw",)
    return sorted(k for k in set(fa) | set(fb) if fa.get(k) != fb.get(k) and not k.startswith(ignore))


# ------------------------------------------------------------------------------------------ rollouts

def _record(state, action, nxt) -> dict:
    """What :func:`run_logged` keeps of every decision besides the env's metrics."""
    sim, new = state.pipeline_state, nxt.pipeline_state
    roll, pitch, _ = jax.vmap(quat_to_rpy)(new.qpos[:, 3:7])
    return dict(action=action, config=new.config, pitch=pitch, roll=roll, obs=state.obs, qpos0=sim.qpos,
                qvel0=sim.qvel, servo0=sim.servo, config0=sim.config, time0=sim.time, speed=sim.speed)


def run_logged(rollouts: Rollouts, policy, key, terrain_ids, configs, n_steps: int | None = None, params=None) -> dict:
    """One episode per slot, by :func:`jaxtrav.eval.rollout.run_episodes` (so the same episodes), logging every
    decision: the env's metrics [T, B], ``alive``, ``action``, ``config`` and signed ``pitch``, ``roll`` (rad)
    after the step, the state before it (``obs``, ``qpos0``, ``qvel0``, ``servo0``, ``config0``, ``time0``,
    ``speed``: what the plots and the replay need), and ``terrain_id`` [B]."""
    out, alive = rollouts.run(policy, key, terrain_ids, configs, n_steps, params=params, record=_record)
    out["alive"] = alive
    out["terrain_id"] = np.asarray(terrain_ids)
    return out


def _rl_seeds(rollouts: Rollouts, policy, params, seeds, mode: int, key, tids, configs, n_steps) -> tuple[dict, dict]:
    """One RL method (``mode``: :data:`RL_MODES`) for every seed of a run on the same episodes: its
    :func:`across_seeds` result with ``per_seed``, and the first seed's decision log."""
    per_seed, first = [], None
    for i in range(len(seeds)):
        lg = run_logged(rollouts, policy, key, tids, configs, n_steps,
                        params={"net": seed_slice(params, i), "mode": jnp.int32(mode)})
        first = lg if first is None else first
        per_seed.append(dict(log_summary(rollouts.env, lg), seed=seeds[i]))
    return dict(across_seeds(per_seed), per_seed=per_seed), first


def rl_policy(agent):
    """One ParamPolicyFn for the three RL methods: params = {"net": one seed's params, "mode": 0 greedy,
    1 no gate, 2 random probing} (:meth:`jaxtrav.agents.qat.Agent.policy`), so one compilation serves all."""
    pols = [agent.policy(True, False), agent.policy(False, False), agent.policy(True, True)]

    def pol(p, obs, state, key):
        acts = [f(p["net"], obs, state, key) for f in pols]
        return jnp.where(p["mode"] == 0, acts[0], jnp.where(p["mode"] == 1, acts[1], acts[2]))
    return pol


def log_summary(env: TraverseEnv, log: dict) -> dict:
    """{"overall", "per_family", "episode_outcomes"} closed-loop statistics of a logged run
    (:func:`jaxtrav.eval.suite.summarise_episodes`), with the probe bursts (runs of consecutive probes, the
    closed-loop counterpart of probes to a safe decision)."""
    from jaxtrav.eval.suite import summarise_episodes
    tids = log["terrain_id"]
    out = summarise_episodes(env, log, tids)
    fam = np.asarray(env.bank.family_id)[tids]

    def bursts(mask):
        b = M.probe_bursts(log["action"][:, mask], log["alive"][:, mask], FIRST_PROBE)
        return {"probe_bursts": len(b), "probe_burst_mean": float(b.mean()) if len(b) else None}
    out["overall"].update(bursts(np.ones(len(tids), bool)))
    for i, name in enumerate(env.bank.families):
        if name in out["per_family"]:
            out["per_family"][name].update(bursts(fam == i))
    return out


def across_seeds(per_seed: list[dict]) -> dict:
    """One method's result over training seeds: numbers are means over seeds (:func:`M.mean_of`), the
    success intervals come from every seed's episodes pooled (resampled within each seed and family), and
    ``seeds`` holds the across-seed aggregate (:func:`M.seed_aggregate` of the per-family success: each
    seed, mean, worst seed, IQM, intervals). ``per_seed`` entries are :func:`log_summary` dicts."""
    res = M.mean_of([{k: v for k, v in r.items() if k not in ("seed", "episode_outcomes")} for r in per_seed])
    fams = list(per_seed[0]["per_family"])
    ep = [r["episode_outcomes"] for r in per_seed]
    succ = np.concatenate([np.asarray(e["success"], float) for e in ep])
    fam = np.concatenate([np.asarray([fams.index(f) for f in e["family"]]) for e in ep])
    seed = np.concatenate([np.full(len(e["success"]), i) for i, e in enumerate(ep)])
    res["overall"]["success_ci"] = M.bootstrap_ci(succ, fam * len(ep) + seed)
    for i, f in enumerate(fams):
        res["per_family"][f]["success_ci"] = M.bootstrap_ci(succ[fam == i], seed[fam == i])
    res["seeds"] = M.seed_aggregate([[r["per_family"][f]["success_rate"] for f in fams] for r in per_seed])
    res["seeds"]["seed_ids"] = [r.get("seed") for r in per_seed]
    res["seeds"]["success_ci_per_seed"] = [r["overall"]["success_ci"] for r in per_seed]
    return res


# ------------------------------------------------------------------------------------------ the comparison

def episode_draws(env: TraverseEnv, episodes_per_terrain: int, episode_seed: int):
    """The comparison's episodes on ``env``: (terrain id [B] int32, start configuration [B] int32, the rollouts'
    key), every method's the same; B = len(env.bank) * episodes_per_terrain."""
    tids = terrain_layout(env, episodes_per_terrain)
    k_conf, k_run = jax.random.split(jax.random.PRNGKey(episode_seed))
    drawn = np.asarray(jax.random.randint(k_conf, (len(tids),), 0, N_CONFIGS), np.int32)   # as evaluate_policy draws
    return tids, drawn, k_run


def compare(rc: ReportConfig, log=print) -> tuple[dict, dict]:
    """Run every method; returns (results for the JSON, artefacts: env, logs, loaded models) and writes the
    report if ``rc.report_dir``."""
    from jaxtrav.baseline.closed_loop import closed_loop_sim, tree_policy
    from jaxtrav.baseline.scripted import PAIRS, SCRIPTED, hand_written, prober_params
    if rc.dynamics != "nominal" and rc.report_dir:
        raise ValueError("a report (GIFs replay the nominal model) is written in nominal dynamics only; "
                         "the shifted comparison goes to the JSON and the markdown")
    from jaxtrav.agents import trained
    t_start = time.time()
    timing = {}
    missing: dict[str, str] = {}
    rl = tree = None
    try:
        rl = load_rl_or_missing(rc.checkpoint)
        if rc.hazard_veto is not None:
            rl = rl.with_hazard_veto(rc.hazard_veto)
        rl = trained.with_acting_flags(trained.with_stall_flag(trained.with_v_veto_flags(
            rl, rc.v_veto_drop, rc.v_veto_rise), rc.stall), rc.acting_configs, rc.veto_reference, rc.stall_escape,
            rc.shield_fast, rc.shield_columns, rc.shield_fast_columns, stall_hold=rc.stall_hold)
    except Missing as e:
        for m in RL_MODES:
            missing[m] = str(e)
    tree_names = ["tree"] + (["tree_random_probe"] if rc.tree_random_probe else [])
    if rc.include_tree:
        try:
            tree = load_tree(rc.tree_checkpoint)
        except Missing as e:
            for m in tree_names:
                missing[m] = str(e)
    notes = []
    if rl is not None:
        sim = closed_loop_sim(rl.sim)
    elif tree is not None:
        sim = closed_loop_sim(tree[1].sim)
    else:
        sim = SimConfig()
        notes.append("neither checkpoint could be loaded: the default sim config")
    if rl is not None and tree is not None:
        diff = sim_differences(rl.sim, tree[1].sim)
        if diff:
            notes.append("the RL run's and the tree run's sim configs differ in " + ", ".join(diff)
                         + " (evaluated in the RL run's)")
    env = suite_env(sim, rc.suite, rc.per_family, rc.seed, rc.terrain, dynamics=rc.dynamics)
    rollouts = Rollouts(env)         # one compilation per policy for every method and seed of this comparison
    bank = env.bank
    episode_seed = rc.seed if rc.episode_seed is None else rc.episode_seed
    tids, drawn, k_run = episode_draws(env, rc.episodes_per_terrain, episode_seed)
    b = len(tids)
    timing["setup_s"] = round(time.time() - t_start, 1)

    methods: dict[str, dict] = {}
    logs: dict[str, dict] = {}
    if rl is not None:
        seeds, params = list(rl.seeds), rl.params
        pol = rl_policy(rl.agent)
        for name, mode in RL_MODES.items():
            if name != "rl" and not rc.rl_ablations:
                continue
            t0 = time.time()
            methods[name], logs[name] = _rl_seeds(rollouts, pol, params, seeds, mode, k_run, tids, drawn, rc.n_steps)
            timing[f"{name}_s"] = round(time.time() - t0, 1)
            log(f"{name}: {b} episodes x {len(seeds)} seed(s) in {time.time() - t0:.1f} s")
    if rc.oracle_checkpoint is not None:
        t0 = time.time()
        try:
            orc = load_rl_or_missing(rc.oracle_checkpoint)
            if rc.hazard_veto is not None:
                orc = orc.with_hazard_veto(rc.hazard_veto)
            orc = trained.with_acting_flags(trained.with_stall_flag(trained.with_v_veto_flags(
                orc, rc.v_veto_drop, rc.v_veto_rise), rc.stall), rc.acting_configs, rc.veto_reference, rc.stall_escape,
            rc.shield_fast, rc.shield_columns, rc.shield_fast_columns, stall_hold=rc.stall_hold)
            if not orc.sim.sensing.oracle:
                raise Missing(f"{rc.oracle_checkpoint}: not an oracle run (train it with --set sim.sensing.oracle=true)")
        except Missing as e:
            missing["oracle"] = str(e)
        except ConfigError as e:     # the RL columns' acting flags do not fit the oracle run: keep what ran
            missing["oracle"] = f"{rc.oracle_checkpoint}: the acting flags do not apply to it ({e})"
        else:
            # the same terrains and episode key; only the laser differs
            o_env = suite_env(dataclasses.replace(sim, sensing=dataclasses.replace(sim.sensing, oracle=True)),
                              rc.suite, rc.per_family, rc.seed, rc.terrain, dynamics=rc.dynamics)
            o_seeds = list(orc.seeds)
            methods["oracle"], _ = _rl_seeds(Rollouts(o_env), rl_policy(orc.agent), orc.params, o_seeds, RL_MODES["rl"], k_run,
                                             tids, drawn, rc.n_steps)
            timing["oracle_s"] = round(time.time() - t0, 1)
            log(f"oracle: {b} episodes x {len(o_seeds)} seed(s) in {time.time() - t0:.1f} s")
    if tree is not None:
        model, _ = tree
        for name in tree_names:
            t0 = time.time()
            lg = run_logged(rollouts, tree_policy(env, model, random_probe=name != "tree"), k_run, tids, drawn, rc.n_steps)
            logs[name] = lg
            methods[name] = log_summary(env, lg)
            timing[f"{name}_s"] = round(time.time() - t0, 1)
            log(f"{name}: {b} episodes in {time.time() - t0:.1f} s")
    t0 = time.time()
    probers = hand_written(env.cfg.sensing, env.cfg.terrain.hazard_drop)     # one compilation for both
    for name, kind in (("scripted", SCRIPTED), ("pairs", PAIRS)):
        t0 = time.time()
        lg = run_logged(rollouts, probers, k_run, tids, drawn, rc.n_steps, params=prober_params(env.cfg.sensing, kind))
        logs[name], methods[name] = lg, log_summary(env, lg)
        timing[f"{name}_s"] = round(time.time() - t0, 1)
        log(f"{name}: {b} episodes in {time.time() - t0:.1f} s")
    for c, name in enumerate(CONFIG_NAMES):
        t0 = time.time()
        lg = run_logged(rollouts, drive_policy, k_run, tids, np.full(b, c, np.int32), rc.n_steps,
                        params=jnp.full(b, c, jnp.int32))
        logs[name] = lg
        methods[name] = log_summary(env, lg)
        timing[f"{name}_s"] = round(time.time() - t0, 1)
    log(f"fixed configurations: {b} episodes each in {sum(timing[f'{c}_s'] for c in CONFIG_NAMES):.1f} s")

    offline_info = None
    if rc.offline:
        t0 = time.time()
        offline_info = _offline(rc, rl, tree, methods, tree_names, log)
        timing["offline_s"] = round(time.time() - t0, 1)

    order = [m for m in METHODS if m in methods or m in missing]
    results = {
        "setup": {"checkpoint": rc.checkpoint, "tree_checkpoint": rc.tree_checkpoint if rc.include_tree else None,
                  "suite": rc.suite, "dynamics": rc.dynamics, "per_family": rc.per_family, "terrain_files": list(rc.terrain),
                  "seed": rc.seed, "episode_seed": episode_seed, "episodes_per_terrain": rc.episodes_per_terrain, "episodes": b,
                  "decisions_per_episode": rc.n_steps or sim.env.max_decisions, "backend": env.backend,
                  "timestep": env.cfg.physics.timestep,
                  "rl_seeds": list(rl.seeds) if rl is not None else None,
                  "rl_hazard_veto_drop": rl.agent.veto_drop if rl is not None else None,
                  "rl_v_veto_drop": rl.agent.v_veto_drop if rl is not None else None,
                  "rl_v_veto_rise": rl.agent.v_veto_rise if rl is not None else None,
                  "rl_stall_speed": rl.agent.stall_speed if rl is not None else None,
                  "rl_acting_configs": list(rl.cfg.agent.acting_configs) if rl is not None else None,
                  "rl_veto_reference": rl.cfg.agent.veto_reference if rl is not None else None,
                  "rl_stall_escape": rl.cfg.agent.stall_escape if rl is not None else None,
                  "rl_stall_hold": rl.cfg.agent.stall_hold if rl is not None else None,
                  "rl_shield_fast": rl.cfg.agent.shield_fast if rl is not None else None,
                  "rl_shield_columns": rl.cfg.agent.shield_columns if rl is not None else None,
                  "rl_shield_fast_columns": rl.cfg.agent.shield_fast_columns if rl is not None else None,
                  "families": list(bank.families),
                  "test_only_families": [f for f in bank.families if f in TEST_ONLY],
                  "val_only_families": [f for f in bank.families if f in VAL_ONLY],
                  "passable": {f: bool(np.asarray(bank.passable)[np.asarray(bank.family_id) == i].all())
                               for i, f in enumerate(bank.families)}, "notes": notes},
        "methods": {m: (dict(methods[m], status="ok", description=DESCRIPTIONS[m]) if m in methods
                        else {"status": "missing", "reason": missing[m], "description": DESCRIPTIONS[m]})
                    for m in order},
        "offline_dataset": offline_info,
    }
    run_of = {m: rl for m in RL_MODES} | ({"oracle": orc} if "oracle" in methods else {})
    for m, run in run_of.items():
        if m in methods:
            results["methods"][m]["description"] += acting_description(run.cfg.agent.acting_configs,
                                                                        run.cfg.agent.veto_reference)
        if m in methods and (run.agent.v_veto_drop is not None or run.agent.v_veto_rise is not None):
            results["methods"][m]["description"] += v_veto_description(run.agent.v_veto_drop, run.agent.v_veto_rise)
        if m in methods and run.agent.stall_speed is not None:
            results["methods"][m]["description"] += (STALL_DESCRIPTION.format(run.agent.stall_speed,
                                                                               run.cfg.agent.stall_current)
                                                     + stall_escape_description(run.cfg.agent.stall_escape)
                                                     + stall_hold_description(run.cfg.agent.stall_hold,
                                                                              run.cfg.agent.stall_escape))
        if m in methods and run.agent.veto_drop is not None:
            results["methods"][m]["description"] += VETO_DESCRIPTION.format(run.agent.veto_drop)
        if m in methods and run.agent.shield:
            results["methods"][m]["description"] += SHIELD_DESCRIPTION.format(
                run.agent.layout.shield_first_line(run.agent.shield_line),
                "nearer" if run.agent.shield_probe == "nearest" else "further") \
                + shield_fast_description(run.cfg.agent.shield_fast) \
                + shield_columns_description(run.agent.shield_columns is not None,
                                             run.agent.shield_fast_columns is not None)
    results["goals"] = goals(results)
    timing["evaluation_s"] = round(time.time() - t_start, 1)
    results["timing"] = timing
    art = {"env": env, "logs": logs, "rl": rl, "tree": tree}
    if rc.report_dir:
        t0 = time.time()
        write_report(results, art, rc, Path(rc.report_dir), log)
        timing["report_s"] = round(time.time() - t0, 1)
        timing["total_s"] = round(time.time() - t_start, 1)
        # the timing is known only now; rewrite the JSON-ready copy the report embeds
        (Path(rc.report_dir) / "results.json").write_text(json.dumps(results, indent=1, default=_json_default))
    timing["total_s"] = round(time.time() - t_start, 1)
    return results, art


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-able: {type(o).__name__}")


def write_json(results: dict, path) -> None:
    """Save a comparison (``eval.py --json``), gzipped when ``path`` ends in ``.gz`` (as :func:`read_results`
    reads it)."""
    write_json_file(path, results, default=_json_default)


def read_results(path) -> dict:
    """A saved comparison: ``eval.py --json`` output, or ``bench seeds --json`` output (its ``results``), as
    ``.json`` or ``.json.gz``. ValueError naming the file when it holds neither."""
    import gzip
    path = Path(path)
    try:
        text = gzip.decompress(path.read_bytes()).decode() if path.suffix == ".gz" else path.read_text()
        obj = json.loads(text)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: unreadable ({type(e).__name__}: {e})") from None
    obj = obj.get("results", obj) if isinstance(obj, dict) else obj
    if not (isinstance(obj, dict) and "methods" in obj and "setup" in obj):
        raise ValueError(f"{path}: not a comparison's results (no 'methods' and 'setup')")
    return obj


def _offline(rc, rl, tree, methods, tree_names, log) -> dict | None:
    """Offline grading per method (:mod:`jaxtrav.compare.offline`, the annotator's criterion for every method):
    decision quality with needless stops, and probes to a safe decision on the DEMs the annotator says need
    probing, merged into ``methods`` (overall and per family; None for suite families the dataset lacks)."""
    from jaxtrav.compare import offline as off
    if rc.tree_checkpoint is None:
        return {"error": "no tree-baseline checkpoint: its annotated dataset is the offline test set"}
    try:
        tcfg, data = off.load_dataset(rc.tree_checkpoint, "test")
    except off.DatasetError as e:
        log(f"offline: {e}")
        return {"error": str(e)}
    res: dict[str, dict] = {}
    if rl is not None:
        from jaxtrav.sensing.observation import ObsSpec
        n_obs = ObsSpec.of(rl.sim.sensing).n_obs
        if data["obs"].shape[1] != n_obs:
            rl = None
            log(f"offline: the dataset's observations have {data['obs'].shape[1]} entries, the RL run's {n_obs}: "
                "no offline numbers for the RL methods")
    if rl is not None:
        for name, mode in RL_MODES.items():
            per_seed = []
            for i in range(len(rl.seeds)):
                o = off.rl_offline(rl.agent, rl.seed_params(i), data, rl.sim.sensing, tcfg, use_gate=mode != 1,
                                   random_probe=mode == 2, seed=rc.seed)
                q = off.quality_by_family(o["cat"], data)
                per_seed.append((q, o.get("probing")))
            res[name] = _merge_seed_offline(per_seed)
    if tree is not None:
        model, _ = tree
        for name in tree_names:
            o = off.tree_offline(model, tcfg, data, random_probe=name != "tree", seed=rc.seed)
            res[name] = {"quality": off.quality_by_family(o["cat"], data), "probing": o["probing"]}
    for c, name in enumerate(CONFIG_NAMES):
        o = off.fixed_offline(c, data, tcfg)
        res[name] = {"quality": off.quality_by_family(o["cat"], data), "probing": o["probing"]}
    probe_keys = {"probes_to_safe_mean": "probes_to_safe_mean", "probes_to_safe_safe_pct": "safe_pct",
                  "probes_to_safe_unsafe_drive_pct": "unsafe_drive_pct",
                  "probes_to_safe_needless_stop_pct": "needless_stop_pct"}
    for name, r in res.items():
        if name not in methods:
            continue
        m = methods[name]
        m["offline"] = r
        # offline needless stops (decisions) keep a prefix: "needless_stops" is the closed-loop count (episodes)
        for k, ko in OFFLINE_QUALITY_KEYS.items():
            m["overall"][ko] = r["quality"]["overall"][k]
            for fam, q in r["quality"]["per_family"].items():
                if fam in m["per_family"]:
                    m["per_family"][fam][ko] = q[k]
        pr = r.get("probing") or {}
        for k, kp in probe_keys.items():
            m["overall"][k] = pr.get(kp)
            for fam, q in (pr.get("per_family") or {}).items():
                if fam in m["per_family"]:
                    m["per_family"][fam][k] = q.get(kp)
        for fam, s in m["per_family"].items():        # suite families the dataset lacks (test- or val-only)
            for k in (*OFFLINE_QUALITY_KEYS.values(), *probe_keys):
                s.setdefault(k, None)
    n = len(data["labels"])
    may_stop, need = off.criterion(data, tcfg)
    return {"path": str(Path(rc.tree_checkpoint) / "dataset_test.npz"), "decisions": n,
            "episodes": len(np.unique(data["episode"])), "terrain_range": "val (unseen terrains of the train ranges)",
            "label_pct": {str(v): 100 * float((data["labels"] == v).mean()) for v in (1.0, 0.5, 0.0, -1.0)},
            "may_stop_pct": 100 * float(may_stop.mean()) if n else None,
            "needs_probing": int(need.sum()), "needs_probing_pct": 100 * float(need.mean()) if n else None}


def _merge_seed_offline(per_seed: list) -> dict:
    qs = [q for q, _ in per_seed]
    prs = [p for _, p in per_seed if p is not None]
    q = M.mean_of(qs)
    pr = None
    if prs:
        pr = M.mean_of([{k: v for k, v in p.items() if k != "probes_hist"} for p in prs])
        # histogram: pooled over seeds
        h = [np.asarray(p["probes_hist"], np.int64) for p in prs]
        L = max((len(x) for x in h), default=0)
        pr["probes_hist"] = (np.sum([np.pad(x, (0, L - len(x))) for x in h], 0).tolist() if L else [])
    out = {"quality": q, "probing": pr}
    if len(per_seed) > 1:
        out["per_seed"] = [{"quality": q_, "probing": p_} for q_, p_ in per_seed]
    return out


# ------------------------------------------------------------------------------------------ goals

def goals(results: dict) -> dict:
    """The issue's goals for the RL policy, each with reached (bool or None when it cannot be judged)."""
    ms = results["methods"]
    rl, tree = ms.get("rl", {}), ms.get("tree", {})
    out = {}
    if rl.get("status") != "ok":
        return {"note": "RL policy missing: no goal can be judged"}
    if tree.get("status") == "ok":
        worse = {f: (rl["per_family"][f]["success_rate"], tree["per_family"][f]["success_rate"])
                 for f in rl["per_family"] if f in tree["per_family"]
                 and rl["per_family"][f]["success_rate"] < tree["per_family"][f]["success_rate"] - 1e-9}
        out["success_at_least_tree_every_family"] = {"reached": not worse, "worse_families": worse}
    else:
        out["success_at_least_tree_every_family"] = {"reached": None, "why": "tree baseline missing"}
    ov = rl["overall"]
    out["zero_unsafe_moves"] = {"reached": ov["unsafe_moves"] == 0, "unsafe_moves": ov["unsafe_moves"]}
    inc, inc3 = ov.get("incorrect_pct"), ov.get("incorrect3_pct")
    # incorrect includes the needless stops (jaxtrav.eval.metrics.categorise)
    out["incorrect_at_most_2pct_none_3_in_a_row"] = {
        "reached": None if inc is None else bool(inc <= GOAL_INCORRECT_PCT and inc3 == 0),
        "incorrect_pct": inc, "incorrect3_pct": inc3, "needless_stops_pct": ov.get("offline_needless_stops_pct")}
    # on the DEMs the annotator says need probing; the mean is over those whose final decision is safe, so
    # safe_pct, unsafe_drive_pct and needless_stop_pct go with it
    p = ov.get("probes_to_safe_mean")
    pr = (rl.get("offline") or {}).get("probing") or {}
    safe = pr.get("safe_pct")
    # without the safe share a policy that never probes and stops at every hidden cell would pass with 0
    reached = None if p is None or safe is None else bool(p < GOAL_PROBES and safe >= GOAL_PROBES_SAFE_PCT)
    out["fewer_than_5_probes_to_safe"] = {"reached": reached,
                                         "probes_to_safe_mean": p, "needing_probes": pr.get("needing_probes"),
                                         "dems": pr.get("dems"), "safe_pct": safe,
                                         "unsafe_drive_pct": pr.get("unsafe_drive_pct"),
                                         "needless_stop_pct": pr.get("needless_stop_pct")}
    return out


# ------------------------------------------------------------------------------------------ report

def _fmt(v, spec="{:.2f}") -> str:
    return "-" if v is None else spec.format(v)


def dynamics_shift(nominal: dict, shifted: dict) -> dict:
    """Every method's success under nominal and shifted dynamics (two :func:`compare` results on the same
    terrains and episode key): {method: {nominal, shifted, nominal_ci, shifted_ci, retained (shifted /
    nominal), crashes_nominal, crashes_shifted, unsafe_nominal, unsafe_shifted}} (crashes: flip-overs plus
    falls, per seed for RL), and for a method with seeds the per-seed success, the worst seed's retention
    (over seeds with some nominal success) and the most crashes of a seed under shifted dynamics."""
    out = {}
    for m, rs in shifted["methods"].items():
        rn = nominal["methods"].get(m, {})
        if rs.get("status") != "ok" or rn.get("status") != "ok":
            continue
        on, os_ = rn["overall"], rs["overall"]
        row = {"nominal": on["success_rate"], "shifted": os_["success_rate"],
               "nominal_ci": on.get("success_ci"), "shifted_ci": os_.get("success_ci"),
               "retained": os_["success_rate"] / on["success_rate"] if on["success_rate"] > 0 else None,
               "crashes_nominal": on["flipovers"] + on["falls"], "crashes_shifted": os_["flipovers"] + os_["falls"],
               "unsafe_nominal": on["unsafe_moves"], "unsafe_shifted": os_["unsafe_moves"]}
        if "per_seed" in rs:
            sn = [r["overall"]["success_rate"] for r in rn["per_seed"]]
            ss = [r["overall"]["success_rate"] for r in rs["per_seed"]]
            row.update(seeds_nominal=sn, seeds_shifted=ss,
                       crashes_shifted_max=max(r["overall"]["flipovers"] + r["overall"]["falls"]
                                               for r in rs["per_seed"]),
                       retained_worst=min((b / a for a, b in zip(sn, ss) if a > 0), default=None))
        out[m] = row
    return out


def dynamics_table(shift: dict) -> str:
    """Markdown of :func:`dynamics_shift`: one row per method."""
    pct = lambda r, k: _fmt(None if r[k] is None else 100 * r[k], "{:.1f}") + (
        "" if not r.get(f"{k}_ci") else f" [{100 * r[f'{k}_ci'][0]:.1f}, {100 * r[f'{k}_ci'][1]:.1f}]")
    lines = ["| method | nominal success % [95 % CI] | shifted success % [95 % CI] | retained % | "
             "worst seed retained % | flip-overs + falls (nominal / shifted; worst seed shifted) | "
             "unsafe moves (nominal / shifted) |",
             "|---|---|---|---|---|---|---|"]
    for m, r in shift.items():
        ret = _fmt(None if r["retained"] is None else 100 * r["retained"], "{:.1f}")
        worst = _fmt(None if r.get("retained_worst") is None else 100 * r["retained_worst"], "{:.1f}")
        crash_worst = f"; {r['crashes_shifted_max']:g}" if "crashes_shifted_max" in r else ""
        lines.append(f"| {m} | {pct(r, 'nominal')} | {pct(r, 'shifted')} | {ret} | {worst} | "
                     f"{r['crashes_nominal']:g} / {r['crashes_shifted']:g}{crash_worst} | "
                     f"{r['unsafe_nominal']:g} / {r['unsafe_shifted']:g} |")
    return "\n".join(lines)


def tables(results: dict) -> str:
    """The markdown tables: success per family, closed-loop metrics overall, unsafe moves and crashes per
    family, offline decision quality. A missing method has a column saying so."""
    ms = results["methods"]
    names = list(ms)
    ok = {m: ms[m] for m in names if ms[m]["status"] == "ok"}
    fams = results["setup"]["families"]

    def table(rows, header=""):
        lines = [f"| {header} | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for label, fn in rows:
            cells = [("missing" if m not in ok else fn(ok[m])) for m in names]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def fam_cell(f, fn):
        return lambda r: fn(r["per_family"][f]) if f in r["per_family"] else "-"
    from jaxtrav.eval.suite import pct_ci
    st = results["setup"]
    out = [f"### Success % [95 % bootstrap interval] per family (closed loop, {st['suite']} suite, "
           f"{st['episodes_per_terrain']} episodes a terrain)", ""]
    only = {f: " (test-only)" for f in st.get("test_only_families") or ()}
    only.update({f: " (val-only)" for f in st.get("val_only_families") or ()})
    rows = [(f + only.get(f, ""), fam_cell(f, lambda s: pct_ci(s))) for f in fams]
    rows.append((f"**overall** (n={st['episodes']})", lambda r: f"**{pct_ci(r['overall'], 1)}**"))
    out += [table(rows, "family"), "",
            "RL columns: mean over the run's seeds; the interval resamples every seed's episodes (within seed "
            "and family). Fixed configurations and the tree: one run. Families marked test-only or val-only are "
            "shapes no method trained on.", ""]
    seeded = [m for m in names if m in ok and "seeds" in ok[m]]
    if seeded:
        ci = lambda v: f"[{100 * v[0]:.1f}, {100 * v[1]:.1f}]"
        lines = ["| method | success % per seed [95 % CI] | mean [95 % CI] | worst seed | IQM [95 % CI] |",
                 "|---|---|---|---|---|"]
        for m in seeded:
            a = ok[m]["seeds"]
            per = ", ".join(f"{sid}: {100 * v:.1f} {ci(c)}" for sid, v, c in
                            zip(a["seed_ids"], a["per_seed"], a["success_ci_per_seed"]))
            lines.append(f"| {m} | {per} | {100 * a['mean']:.1f} {ci(a['mean_ci'])} | {100 * a['worst']:.1f} "
                         f"| {100 * a['iqm']:.1f} {ci(a['iqm_ci'])} |")
        out += ["### Across training seeds", "", *lines, "",
                "Per seed: the mean over families of its per-family success; mean, worst and the interquartile "
                "mean (IQM) over seeds x families; intervals: stratified bootstrap (seeds resampled within "
                "every family), Agarwal et al. 2021.", ""]
    files = [f for f in fams if f.startswith("file:")]
    if files:
        from jaxtrav.eval.suite import outcome_text

        def outcome_cell(f):
            return lambda r: outcome_text(r["per_family"][f]) if f in r["per_family"] else "-"
        out += ["### User terrains: episode outcomes per file", "",
                table([(f"{f[5:]} ({'passable' if st.get('passable', {}).get(f, True) else 'impassable'})",
                        outcome_cell(f)) for f in files], "file"), "",
                "Outcomes: goal reached, safe stop (stood safely before a hazard on impassable terrain), "
                "flipped, fell, timeout (the time limit on passable terrain), stuck, left map, diverged; "
                "RL: means over seeds.", ""]
    o = lambda k, spec="{:.2f}", scale=1.0: (lambda r: _fmt(None if r["overall"].get(k) is None else scale * r["overall"][k], spec))
    rows = [
        ("success %", o("success_rate", "{:.1f}", 100)),
        ("needless stops (passable, stood at the time limit)", lambda r: f"{r['overall']['needless_stops']:.1f}"),
        ("flip-overs / falls", lambda r: f"{r['overall']['flipovers']:.0f} / {r['overall']['falls']:.0f}"),
        ("unsafe moves (episodes)", lambda r: f"{r['overall']['unsafe_moves']:.0f} ({r['overall']['unsafe_episodes']:.0f})"),
        ("stuck / diverged", lambda r: f"{r['overall']['stuck']:.0f} / {r['overall']['diverged']:.0f}"),
        ("time to traverse (s, passable successes)", o("time_to_traverse_s", "{:.1f}")),
        ("max abs pitch (deg, mean / worst)", lambda r: f"{r['overall']['max_abs_pitch_deg_mean']:.0f} / {r['overall']['max_abs_pitch_deg_max']:.0f}"),
        ("RMS abs pitch (deg)", o("rms_abs_pitch_deg", "{:.1f}")),
        ("max abs roll (deg, mean / worst)", lambda r: f"{r['overall']['max_abs_roll_deg_mean']:.0f} / {r['overall']['max_abs_roll_deg_max']:.0f}"),
        ("RMS abs roll (deg)", o("rms_abs_roll_deg", "{:.1f}")),
        ("probes / episode", o("probes_per_episode")),
        ("probes / decision", o("probes_per_decision", "{:.3f}")),
        ("probes per burst of consecutive probes", o("probe_burst_mean")),
        ("switches / episode", o("switches_per_episode")),
        ("switches / metre", o("switches_per_metre", "{:.3f}")),
    ]
    out += ["### Closed loop, all episodes", "", table(rows, ""), ""]
    rows = [(f, fam_cell(f, lambda s: f"{s['unsafe_moves']:.0f} / {s['flipovers'] + s['falls']:.0f}")) for f in fams]
    out += ["### Unsafe moves / crashes (flip-overs + falls) per family", "", table(rows, "family"), ""]
    if results.get("offline_dataset") and "error" not in results["offline_dataset"]:
        d = results["offline_dataset"]
        ns = lambda r: (f"{_fmt(r['overall'].get('offline_needless_stops'), '{:.0f}')} "
                        f"({_fmt(r['overall'].get('offline_needless_stops_pct'), '{:.1f}')})")
        rows = [("optimal %", o("optimal_pct", "{:.1f}")), ("suboptimal %", o("suboptimal_pct", "{:.1f}")),
                ("incorrect % (needless stops included)", o("incorrect_pct", "{:.1f}")),
                ("needless stops (n, % of decisions)", ns),
                ("incorrect 3x in a row %", o("incorrect3_pct", "{:.1f}")),
                ("probes to a safe decision (DEMs made safe)", o("probes_to_safe_mean")),
                ("... safe %", o("probes_to_safe_safe_pct", "{:.0f}")),
                ("... drove unsafely %", o("probes_to_safe_unsafe_drive_pct", "{:.0f}")),
                ("... stopped needlessly %", o("probes_to_safe_needless_stop_pct", "{:.0f}"))]
        out += [(f"### Offline decision quality against the annotator ({d['decisions']} decisions of "
                 f"{d['episodes']} unseen episodes, `{d['path']}`)"), "", table(rows, ""), "",
                ("Graded by the annotator, not by a method's gate (`jaxtrav.compare.offline`): a *needless stop* "
                 "does not drive (STOP or probe) although some configuration is acceptable (label > -1) and the "
                 "annotator's NaN-mode label is below eps; it counts as incorrect. Probes to a safe decision: on "
                 f"the {_fmt(d.get('needs_probing'), '{:.0f}')} test DEMs with the arm lines hidden "
                 f"({_fmt(d.get('needs_probing_pct'), '{:.0f}')} %) whose hidden cells hide a hazard or a height "
                 "change over 5 cm, every method probes by its own rule and then decides; *safe*: it drives in "
                 "an acceptable configuration, or stops where none is; the mean counts the probes on the DEMs "
                 "made safe."), ""]
    elif results.get("offline_dataset"):
        out += ["### Offline decision quality", "", f"not computed: {results['offline_dataset']['error']}", ""]
    return "\n".join(out)


def _goal_lines(g: dict) -> list[str]:
    if "note" in g:
        return [f"- {g['note']}"]
    mark = lambda r: "not judged" if r is None else ("**reached**" if r else "**not reached**")
    s = g["success_at_least_tree_every_family"]
    worse = ", ".join(f"{f} {100 * a:.0f} % < {100 * b:.0f} %" for f, (a, b) in s.get("worse_families", {}).items())
    lines = [f"- success at least the tree baseline's on every family: {mark(s['reached'])}"
             + (f" (worse on {worse})" if worse else "") + (f" ({s['why']})" if "why" in s else "")]
    u = g["zero_unsafe_moves"]
    lines.append(f"- zero unsafe moves: {mark(u['reached'])} ({u['unsafe_moves']:.0f})")
    i = g["incorrect_at_most_2pct_none_3_in_a_row"]
    lines.append(f"- incorrect decisions at most 2 %, none three in a row: {mark(i['reached'])} "
                 f"(incorrect {_fmt(i['incorrect_pct'], '{:.1f}')} %, of which needless stops "
                 f"{_fmt(i.get('needless_stops_pct'), '{:.1f}')} %; 3x in a row {_fmt(i['incorrect3_pct'], '{:.1f}')} %)")
    p = g["fewer_than_5_probes_to_safe"]
    if p.get("needing_probes") == 0:
        why = f"; the annotator says none of the {p['dems']:.0f} test DEMs with the arm lines hidden needs probing"
    elif p["reached"] is None:
        why = "; no DEM that needs probing ended in a safe decision"
    else:
        why = ""
    lines.append(f"- fewer than 5 probes to a safe decision, safe on at least {GOAL_PROBES_SAFE_PCT:.0f} % of the "
                 f"DEMs that need probing: {mark(p['reached'])} "
                 f"({_fmt(p['probes_to_safe_mean'])} on the DEMs made safe{why}; of the {_fmt(p.get('needing_probes'), '{:.0f}')} "
                 f"that need probing: safe {_fmt(p.get('safe_pct'), '{:.0f}')} %, drove unsafely "
                 f"{_fmt(p.get('unsafe_drive_pct'), '{:.0f}')} %, stopped needlessly {_fmt(p.get('needless_stop_pct'), '{:.0f}')} %)")
    return lines


def _pick_slots(env, tids) -> dict[str, int]:
    """First slot of every family."""
    fam = np.asarray(env.bank.family_id)[tids]
    return {name: int(np.nonzero(fam == i)[0][0]) for i, name in enumerate(env.bank.families) if (fam == i).any()}


def _dem_frames(art, env) -> tuple[list, str] | None:
    """Before / after probing on a foil or pit episode of the RL policy (seed 0)."""
    lg = art["logs"].get("rl")
    if lg is None or art["rl"] is None:
        return None
    rl = art["rl"]
    agent, p0 = rl.agent, rl.seed_params(0)
    fam_of = np.asarray(env.bank.families)[np.asarray(env.bank.family_id)[lg["terrain_id"]]]
    prefer = ["foil_pit", "pit", "foil_step_down", "foil_flat"]
    order = sorted(range(len(fam_of)), key=lambda s: prefer.index(fam_of[s]) if fam_of[s] in prefer else len(prefer))
    probe = (lg["action"] >= FIRST_PROBE) & lg["alive"].astype(bool)
    heads = jax.jit(agent.heads)
    for s in order:
        ts = np.nonzero(probe[:, s])[0]
        if not len(ts):
            continue
        t = int(ts[0])
        after = [u for u in range(t + 1, lg["alive"].shape[0]) if lg["alive"][u, s] and not probe[u, s]]
        steps = [(t, "before probing")] + ([(after[0], f"after {after[0] - t} probe(s)")] if after else [])
        frames = []
        for u, label in steps:
            q, g, qc, _ = (np.asarray(x) for x in heads(p0, jnp.asarray(lg["obs"][u, s][None])))
            frames.append({"obs": lg["obs"][u, s], "q": q[0], "gate": float(g[0]), "q_cells": qc[0],
                           "action": int(lg["action"][u, s]), "label": f"t = {lg['time0'][u, s]:.1f} s, {label}"})
        return frames, f"RL policy on {fam_of[s]} (episode {s}, seed {rl.seeds[0]})"
    # never probed: the state with the highest gate
    obs = lg["obs"].reshape(-1, lg["obs"].shape[-1])
    alive = lg["alive"].reshape(-1).astype(bool)
    _, g, _, _ = (np.asarray(x) for x in heads(p0, jnp.asarray(obs)))
    i = int(np.argmax(np.where(alive, g, -np.inf)))
    t, s = divmod(i, lg["obs"].shape[1])
    q, g1, qc, _ = (np.asarray(x) for x in heads(p0, jnp.asarray(obs[i][None])))
    return ([{"obs": obs[i], "q": q[0], "gate": float(g1[0]), "q_cells": qc[0], "action": int(lg["action"][t, s]),
              "label": f"t = {lg['time0'][t, s]:.1f} s (highest gate)"}],
            f"RL policy never probed: its highest-gate state ({fam_of[s]}, episode {s})")


def _traces(art, env, tids, path) -> str | None:
    from jaxtrav.eval import plots
    slots = _pick_slots(env, tids)
    fam = next((f for f in ("step_up", "pallet", "stairs", "step_down") if f in slots), None) or next(iter(slots))
    s = slots[fam]
    runs = {}
    for m in ("rl", "tree", "U", "L"):
        lg = art["logs"].get(m)
        if lg is None or (m == "L" and len(runs) >= 3):
            continue
        a = lg["alive"][:, s].astype(bool)
        runs[m] = {"x": lg["x"][a, s], "pitch_deg": np.degrees(lg["pitch"][a, s]), "roll_deg": np.degrees(lg["roll"][a, s]),
                   "config": lg["config"][a, s], "probe": lg["action"][a, s] >= FIRST_PROBE}
    tid = int(tids[s])
    h = np.asarray(env.bank.heights[tid])
    cell = env.bank.cell_size
    j = round((float(env.bank.start[tid, 1]) + env.cfg.terrain.width / 2) / cell)
    px = np.arange(h.shape[0]) * cell
    x_all = np.concatenate([r["x"] for r in runs.values()]) if runs else np.array([0.0, 6.0])
    sel = (px >= x_all.min() - 0.5) & (px <= x_all.max() + 0.5)
    plots.traces(runs, (px[sel], h[sel, min(j, h.shape[1] - 1)]), path,
                 f"pitch, roll and configuration on {fam} (episode {s}; markers: decisions)")
    return fam


def write_report(results: dict, art: dict, rc: ReportConfig, out: Path, log=print) -> Path:
    """report.md, PNGs and GIFs under ``out``; returns the report's path. Each figure that cannot be made
    is named in the report with the reason; the rest still builds."""
    from jaxtrav.eval import plots
    out.mkdir(parents=True, exist_ok=True)
    env = art["env"]
    tids = art["logs"][next(iter(art["logs"]))]["terrain_id"] if art["logs"] else np.zeros(0, int)
    figs, problems = {}, []

    def attempt(name, fn):
        try:
            r = fn()
            if r is not None:
                figs[name] = r
        except Exception as e:  # noqa: BLE001 - one figure failing must not sink the report
            problems.append(f"{name}: {type(e).__name__}: {e}")
            log(f"report: {name} failed: {type(e).__name__}: {e}")

    def learning():
        if rc.checkpoint is None:
            return None
        p = Path(rc.checkpoint) / "metrics.jsonl"
        if not p.exists():
            raise FileNotFoundError(f"{p} not found")
        from jaxtrav.runs import read_jsonl
        rows = read_jsonl(p)
        if not rows:
            raise ValueError(f"{p} is empty")
        plots.learning_curve(rows, out / "learning_curves.png", f"{Path(rc.checkpoint).name}")
        return "learning_curves.png"
    attempt("learning curves", learning)
    ok = {m: r for m, r in results["methods"].items() if r["status"] == "ok"}

    def quality():
        q = {m: r["offline"]["quality"]["overall"] for m, r in ok.items() if "offline" in r}
        if not q:
            return None
        plots.decision_quality_bars(q, out / "decision_quality.png",
                                    "decision quality against the annotator (unseen test states)")
        return "decision_quality.png"
    attempt("decision quality", quality)

    def probes():
        h = {m: r["offline"]["probing"] for m, r in ok.items() if "offline" in r and r["offline"].get("probing")}
        if not any(v.get("probes_hist") for v in h.values()):
            return None
        plots.probes_histogram(h, out / "probes_to_safe.png")
        return "probes_to_safe.png"
    attempt("probes histogram", probes)

    def dem():
        fr = _dem_frames(art, env)
        if fr is None:
            return None
        plots.dem_panel(fr[0], env.cfg.sensing, art["rl"].agent.eps, out / "dem_panel.png", fr[1])
        return "dem_panel.png"
    attempt("DEM panel", dem)

    def tr():
        if not art["logs"]:
            return None
        _traces(art, env, tids, out / "traces.png")
        return "traces.png"
    attempt("traces", tr)

    videos, video_error = {}, None
    if rc.render and art["logs"]:
        m = next((m for m in ("rl", "tree", "I") if m in art["logs"]), None)
        t0 = time.time()
        try:
            from jaxtrav.eval import render
            picks = list(_pick_slots(env, tids).items())
            videos = render.render_episodes(env, art["logs"][m], picks, out / "videos", m, *rc.video_size,
                                            frames_per_decision=rc.frames_per_decision)
            log(f"rendered {len(videos)} GIFs of {m} in {time.time() - t0:.0f} s")
        except Exception as e:  # noqa: BLE001 - rendering is optional: say why and build the rest
            video_error = f"{type(e).__name__}: {e}"
            log(f"report: no videos: {video_error}")
        results["videos"] = {"method": m, "files": {f: str(p.relative_to(out)) for f, p in videos.items()},
                             "error": video_error, "time_s": round(time.time() - t0, 1)}
    # --- markdown
    st = results["setup"]
    lines = ["# Evaluation report", "",
             f"RL run `{st['checkpoint']}` (seeds {st['rl_seeds']}), tree baseline `{st['tree_checkpoint']}`; "
             f"{st['suite']} suite, {st['per_family']} terrains per family"
             + (f" + {len(st['terrain_files'])} terrain file(s)" if st["terrain_files"] else "")
             + f", {st['episodes']} episodes of at most {st['decisions_per_episode']} decisions, "
             f"{st['backend']} backend, terrain seed {st['seed']}, episode seed {st['episode_seed']}. Every method meets the same terrains, operator speeds "
             "and sensing noise; RL numbers are means over the run's seeds (each seed in the JSON).", ""]
    lines += [f"- note: {n}" for n in st["notes"]]
    lines += ["", "## Methods", ""] + [f"- `{m}`: {r['description']}" + (f" — **missing**: {r['reason']}"
                                                                      if r["status"] != "ok" else "")
                                       for m, r in results["methods"].items()]
    lines += ["", "## Goals (RL policy)", ""] + _goal_lines(results["goals"]) + ["", "## Tables", "", tables(results)]
    lines += [("Definitions: *unsafe move* = a decision that drove on while a truly hazardous arm-zone cell was "
              "unknown (privileged check); time to traverse counts a probe as its halt (1 s); switches per metre = "
              "all switches / all metres driven; RMS over every decision; offline test states come from the tree "
              "run's dataset (train-range terrains never seen in fitting), probes to a safe decision on its DEMs "
              "with the arm lines hidden (Fig. 7.4)."), ""]
    lines += ["## Figures", ""]
    captions = {"learning curves": "Learning curves of the run (behaviour policy, from metrics.jsonl)",
                "decision quality": "Decision quality against the annotator (Fig. 6.3 style)",
                "probes histogram": "Probes to a safe decision (Fig. 7.4 style)",
                "DEM panel": "DEM, Q values and gate before and after probing (Fig. 7.1/7.2 style; "
                             "? unknown, x failed probe, dashed: arm lines, orange: chassis, star: probed cell)",
                "traces": "Pitch, roll and configuration over an obstacle"}
    for name, cap in captions.items():
        if name in figs:
            lines += [f"**{cap}**", "", f"![{name}]({figs[name]})", ""]
    if problems:
        lines += ["Figures not made: " + "; ".join(problems), ""]
    lines += ["## Videos", ""]
    if not rc.render:
        lines.append("not rendered (--no-video)")
    elif video_error:
        lines.append(f"not rendered: {video_error}")
    else:
        lines.append(f"One episode per family of `{results['videos']['method']}` (MuJoCo offscreen, replayed from "
                     "the logged states):")
        lines += [""] + [f"- {f}: [{p.name}](videos/{p.name})" for f, p in videos.items()]
    t = results["timing"]
    lines += ["", (f"Evaluation took {t['evaluation_s']:.0f} s (closed loop and offline, with compilation); the "
                   "figures and videos are timed in the JSON."), ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
