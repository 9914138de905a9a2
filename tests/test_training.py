"""A tiny training run really learns, and what it leaves behind: the run directory, resuming, a diverging
env, the value trace. They read the session's one tiny run (``conftest.tiny_rl``), and so does
``test_eval_report.py``: both modules run in one xdist group, so it is trained once."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrav.config import SimConfig
from jaxtrav.sensing.observation import ObsSpec

N_OBS = ObsSpec.of(SimConfig().sensing).n_obs
pytestmark = pytest.mark.xdist_group("tiny_rl")


def test_training_learns(tiny_rl):
    """The greedy policy after training does measurably better than the initial parameters on a fixed
    set of evaluation episodes (both seeds). Both act by the learned rule alone, over the four configurations
    it learned among: the hazard veto the run acts with would stop before these visible pits whatever the
    networks had learnt, and its acting configurations (I, L, U) leave out the one an untrained rule crashes in."""
    from jaxtrav.agents.runner import seed_keys, seed_slice
    from jaxtrav.agents.trained import load_rl
    from jaxtrav.env.traverse import TraverseEnv
    from jaxtrav.eval.rollout import Rollouts
    from jaxtrav.eval.suite import evaluate_policy, suite_bank
    cfg, out, _ = tiny_rl
    rl = load_rl(out)
    assert rl.cfg == cfg and rl.seeds == (0, 1) and rl.step == cfg.agent.iterations and not rl.fallback
    assert rl.agent.veto_drop is not None                                    # the run acts with the veto ...
    assert rl.agent.acting_configs is not None and not rl.agent.learn_acting    # acting-only, like the veto
    agent, params = dataclasses.replace(rl.agent, veto_drop=None, acting_configs=None), rl.params  # left out here
    # The run's own initial parameters (dqn.make_train's init draws them from the first split of the seed key).
    init_params = jax.vmap(lambda k: agent.init(jax.random.split(k, 3)[0], N_OBS))(seed_keys((0, 1)))
    env = TraverseEnv(cfg.sim, suite_bank(cfg.sim, "val", 4, seed=777))     # not the training terrains
    pol, rollouts = agent.policy(), Rollouts(env)                           # one compilation for all four
    res = {}
    for name, p in (("init", init_params), ("trained", params)):
        res[name] = [evaluate_policy(env, pol, jax.random.PRNGKey(0), 2, params=seed_slice(p, i),
                                     rollouts=rollouts)["overall"] for i in range(2)]
    # Untrained, the rule drives into most pits; trained, it stops before them.
    for before, after in zip(res["init"], res["trained"]):
        keys = ("success_rate", "falls", "flipovers", "unsafe_moves")
        msg = {k: (before[k], after[k]) for k in keys}
        assert after["success_rate"] >= before["success_rate"] + 0.25, msg
        assert after["falls"] + after["flipovers"] < before["falls"] + before["flipovers"], msg


def test_run_dir_is_complete_and_not_overwritten(tiny_rl):
    import json

    from jaxtrav.agents.runner import RLConfig, train
    from jaxtrav.runs import RunError
    cfg, out, _summary = tiny_rl
    for f in ("config.json", "metrics.jsonl", "learning_curve.png"):
        assert (out / f).exists(), f
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == list(range(cfg.chunk_iters, cfg.agent.iterations + 1, cfg.chunk_iters))
    assert len(rows) == 5
    assert len(rows[-1]["return_per_seed"]) == 2
    with pytest.raises(RunError, match="already holds a run"):
        train(cfg, out, seeds=(0, 1), progress=False, evaluate=False)
    with pytest.raises(RunError, match="config differs"):
        train(dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, lr=1e-2)), out, seeds=(0, 1),
              resume=True, progress=False, evaluate=False)
    assert isinstance(cfg, RLConfig)


def test_resume_warns_when_versions_differ(tiny_rl, tmp_path):
    import json
    import shutil

    from jaxtrav import runs
    from jaxtrav.agents.runner import run_record
    from jaxtrav.agents.trained import load_rl
    cfg, out, _ = tiny_rl
    run = tmp_path / "run"
    shutil.copytree(out, run)
    rec = json.loads((run / "config.json").read_text())
    rec["versions"]["jax"] = "0.0.1"
    (run / "config.json").write_text(json.dumps(rec))
    logged = []
    runs.prepare(run, run_record(cfg, (0, 1)), resume=True, log=logged.append)
    assert any("jax" in m and "0.0.1" in m for m in logged), logged
    with pytest.warns(RuntimeWarning, match="0.0.1"):          # evaluation loads through load_rl
        load_rl(run)


def test_json_files_are_gzipped_by_their_name_and_replaced_whole(tmp_path):
    """Every ``--json`` and run file goes through ``runs.write_json``: ``.gz`` gzips (the same object, the same
    bytes), anything else is plain JSON, and a value JSON lacks fails before the old file is touched."""
    import gzip
    import json

    from jaxtrav import runs
    obj = {"a": [1, 2.5], "b": {"c": "d"}}
    runs.write_json(tmp_path / "x.json.gz", obj)
    first = (tmp_path / "x.json.gz").read_bytes()
    assert json.loads(gzip.decompress(first)) == obj
    runs.write_json(tmp_path / "x.json.gz", obj)
    assert (tmp_path / "x.json.gz").read_bytes() == first
    runs.write_json(tmp_path / "x.json", obj)
    assert json.loads((tmp_path / "x.json").read_text()) == obj
    with pytest.raises(TypeError):
        runs.write_json(tmp_path / "x.json", {"bad": object()})
    assert json.loads((tmp_path / "x.json").read_text()) == obj
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json", "x.json.gz"]


def test_keep_best_keeps_each_seeds_best_iterate_and_the_later_of_equals():
    """eval.select: best's rule, per seed: a better score replaces the kept iterate, a worse one does not, an
    equal one does (the later iterate); the params follow the seed's choice."""
    from jaxtrav.agents.runner import initial_kept, keep_best
    p = lambda v: {"w": jnp.full((3, 2, 2), v, jnp.float32)}        # 3 seeds
    kept = initial_kept(p(0.0))
    kept = keep_best(kept, p(1.0), [0.5, 0.9, 0.0], 10)
    kept = keep_best(kept, p(2.0), [0.7, 0.8, 0.0], 20)
    kept = keep_best(kept, p(3.0), [0.6, 0.9, 0.0], 30)
    assert np.asarray(kept["iteration"]).tolist() == [20, 30, 30]
    assert np.allclose(np.asarray(kept["score"]), [0.7, 0.9, 0.0])
    assert np.asarray(kept["params"]["w"])[:, 0, 0].tolist() == [2.0, 3.0, 3.0]


def test_divergence_in_one_env_does_not_poison_training():
    """One env of the batch is pushed into physics divergence: that episode ends and is counted, the
    parameters stay finite and the other envs carry on. The tiny config's learner (the default's track
    shield, randomised dynamics, share of probe rows in each minibatch and bounded learned STOP; tiny's unsafe
    cost as a Lagrange multiplier, which stays within its bounds), with n-step drive targets as well."""
    from jaxtrav.agents.runner import RLConfig, build
    from jaxtrav.config import load
    cfg = load(RLConfig, "configs/tiny.yaml", ["agent.num_envs=8", "agent.learning_starts=8", "agent.drive_steps=3"])
    assert cfg.agent.track_shield and cfg.sim.dynamics.draw == "train"
    assert cfg.agent.unsafe_lagrangian and cfg.agent.probe_share > 0 and cfg.agent.stop_bound
    _, _, init, run = build(cfg)
    ts = jax.jit(init)(jax.random.PRNGKey(0))
    ps = ts.env_state.pipeline_state
    ps = ps.replace(qvel=ps.qvel.at[3].set(1e6)) if hasattr(ps, "replace") else dataclasses.replace(
        ps, qvel=ps.qvel.at[3].set(1e6))
    ts = ts.replace(env_state=ts.env_state.replace(pipeline_state=ps))
    ts2, m = jax.jit(lambda t: run(t, 3))(ts)
    assert float(np.sum(m["diverged"])) >= 1
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(ts2.params))
    assert bool(jnp.all(jnp.isfinite(ts2.env_state.obs)))
    assert float(np.sum(m["updates"])) > 0          # it learned on that batch too
    lam = np.asarray(m["lagrange"])
    assert np.all(np.isfinite(lam)) and np.all(lam >= cfg.agent.lagrange_init) and np.all(lam <= cfg.agent.lagrange_max)
    assert float(ts2.lagrange) == float(lam[-1])


def test_value_trace_shows_the_values_behind_each_greedy_decision(tiny_rl, capsys):
    """python -m jaxtrav.studies.value_trace: greedy episodes a terrain, each decision's values as the
    rule read them (its action is the rule's on them, or the veto's STOP), what each probe found, the
    unknown arm cells, the episode's end named and counted; bad arguments exit 2."""
    from jaxtrav.agents.qat import decide, only_configs, stall_escape_to, stall_hold_to, without_stalled, without_v
    from jaxtrav.config import CONFIG_NAMES
    from jaxtrav.env.traverse import STOP
    from jaxtrav.studies import value_trace as vt
    cfg, out, _ = tiny_rl
    res = vt.trace(str(out), "pit", seed_index=1, terrains=1, episodes=2)
    assert res["seed"] == 1 and [ep["episode"] for ep in res["episodes"]] == [0, 1]
    assert sum(res["outcomes"].values()) == 2
    n_arm = cfg.sim.sensing.arm_cells
    no_cells = jnp.zeros((1, n_arm))
    stop, stand, checked, held_any = vt.action_name(STOP), cfg.sim.env.reward.stand, [], []
    acting = tuple(CONFIG_NAMES.index(c) for c in cfg.agent.acting_configs)
    assert cfg.agent.stop == "learned" and cfg.agent.stop_bound and cfg.agent.hazard_veto
    for ep in res["episodes"]:
        steps = ep["steps"]
        assert steps and steps[-1]["outcome"] and not any(s["outcome"] for s in steps[:-1])
        for s in steps:
            # Where it does not probe, the rule is drive-or-stop on q, V left out where the V veto took it away
            # and the configuration being driven where the stall rule's test read true; the veto may only turn
            # its drive into STOP.
            if not s["action"].startswith("probe"):
                q = only_configs(jnp.array([s["q"]]), acting)       # the rule chooses among the acting configs
                pick = lambda q: vt.action_name(int(decide(q, jnp.array([-1.0]), no_cells,
                                                           jnp.zeros((1, n_arm), bool))[0]))
                q_v = without_v(q, jnp.array([s["v_vetoed"]]))
                free, v_rule = pick(q), pick(q_v)
                assert not s["v_vetoed"] or (free == vt.action_name(1) and v_rule != free), s   # only V is taken
                driven = jnp.array([[vt.action_name(c) == s["config"] for c in range(4)]], jnp.float32)
                stalled = jnp.array([s["stalled"]])
                q_rule = without_stalled(q_v, stalled, driven)
                if cfg.agent.stall_escape != "best":                   # a stall drives the escape
                    escape = CONFIG_NAMES.index(cfg.agent.stall_escape)
                    q_rule = stall_escape_to(q_rule, stalled, driven, escape)
                    if cfg.agent.stall_hold is not None:               # held: a drive goes in the escape
                        q_rule = stall_hold_to(q_rule, q_v, jnp.array([s["held"]]), escape)
                held_any.append(s["held"])
                rule = pick(q_rule)
                assert s["action"] == (stop if s["vetoed"] else rule) and (rule != stop or not s["vetoed"]), s
                checked.append(s["action"])
            # q_stop is the head, or the bound below it: stand once, then drive or stand for good
            # (q are relative to q_stop)
            bound = -stand + cfg.agent.gamma * max(max(s["q"]) + s["q_stop"], -stand / (1 - cfg.agent.gamma))
            assert s["q_stop"] <= s["q_stop_head"] and (s["q_stop"] == s["q_stop_head"] or abs(s["q_stop"] - bound) < 0.01), s
            assert 0 <= s["unknown_arm"] <= n_arm and isinstance(s["unsafe"], bool)
            assert (s["probe"] is None) == (not s["action"].startswith("probe"))
    assert any(a != stop for a in checked) and stop in checked, checked   # drives and STOPs were both checked
    assert any(held_any) == (cfg.agent.stall_hold is not None)   # the hold was checked where the config has one
    text = vt.format_trace(res)
    assert "episode 1" in text and text.splitlines()[-1].startswith("outcomes: ")
    assert vt.main(["--checkpoint", str(out), "--family", "stairs"]) == 2
    assert "not in the val suite" in capsys.readouterr().err
    assert vt.main(["--checkpoint", str(out), "--episodes", "0"]) == 2


def test_training_checks_step_as_training_and_the_final_val_read_as_an_evaluation():
    """The selection suite and the greedy checks are part of training: they step at ``sim.physics.timestep``; the
    run's final val read is an evaluation and steps at ``sim.physics.eval_timestep``, as eval.py does."""
    from jaxtrav.agents.runner import RLConfig, greedy_check_env, selection_env
    from jaxtrav.config import load
    from jaxtrav.eval.suite import suite_env
    cfg = load(RLConfig, "configs/tiny.yaml", ["eval.greedy_per_family=1", "eval.select_per_family=1"])
    assert cfg.sim.physics.timestep != cfg.sim.physics.eval_timestep
    for env in (selection_env(cfg), greedy_check_env(cfg)):
        assert env.cfg.physics.timestep == cfg.sim.physics.timestep
        assert env.physics.substeps == round(cfg.sim.env.decision_dt / cfg.sim.physics.timestep)
    ev = suite_env(cfg.sim, "val", 1, cfg.eval.terrain_seed)
    assert ev.cfg.physics.timestep == cfg.sim.physics.eval_timestep
    assert ev.physics.substeps == round(cfg.sim.env.decision_dt / cfg.sim.physics.eval_timestep)
    # the final read reuses the greedy checks' env only where it is the same suite at the same step
    from jaxtrav.agents.runner import final_read_is_greedy_check
    same_suite = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, suite="val", per_family=1))
    assert not final_read_is_greedy_check(same_suite)
    same_step = dataclasses.replace(same_suite, sim=dataclasses.replace(cfg.sim, physics=dataclasses.replace(
        cfg.sim.physics, eval_timestep=cfg.sim.physics.timestep)))
    assert final_read_is_greedy_check(same_step)
