"""The evaluation report: metrics on hand-made episode logs with known answers, decision grading, the
missing-method handling, the CLI dispatch, and that the whole report builds from a tiny RL run and a small
synthetic tree-baseline checkpoint."""
import json
from pathlib import Path

import numpy as np
import pytest

from jaxtrav.eval import metrics as M

pytestmark = pytest.mark.xdist_group("tiny_rl")     # reads conftest.tiny_rl, as test_training.py does


def _log(**over):
    """4 decisions x 2 episodes. Episode 0 drives from x0 = 1.0, rolls back 5 cm while it probes (step 1),
    switches twice and reaches the goal at step 3; episode 1 flips at step 1 (steps 2, 3 are after its end)."""
    T, B = 4, 2
    z = np.zeros((T, B))
    log = {k: z.copy() for k in ("probes", "switches", "unsafe", "success", "flipped", "fell", "diverged",
                                 "stuck_out", "goal_reached", "abs_roll")}
    log["alive"] = np.array([[1, 1], [1, 1], [1, 0], [1, 0]], bool)
    log["x"] = np.array([[1.25, 1.1], [1.2, 1.2], [1.5, 1.2], [1.75, 1.2]])
    log["abs_pitch"] = np.radians(np.array([[3.0, 10.0], [4.0, 100.0], [0.0, 7.0], [0.0, 7.0]]))
    log["switches"][[0, 2], 0] = 1
    log["probes"][1, 0] = 1
    log["goal_reached"][3, 0] = log["success"][3, 0] = 1
    log["flipped"][1, 1] = 1
    log["unsafe"][0, 1] = 1
    log["flipped"][3, 1] = 1          # after the episode's end: must not count
    log.update(over)
    return log


def _goal_results(probes_mean, safe_pct):
    fam = {"pit": {"success_rate": 0.9}}
    rl = {"status": "ok", "per_family": fam,
          "overall": {"unsafe_moves": 0.0, "incorrect_pct": 1.0, "incorrect3_pct": 0.0, "probes_to_safe_mean": probes_mean},
          "offline": {"probing": {"needing_probes": 40, "dems": 100, "safe_pct": safe_pct,
                                  "unsafe_drive_pct": 0.0, "needless_stop_pct": None if safe_pct is None else 100.0 - safe_pct}}}
    return {"methods": {"rl": rl, "tree": {"status": "ok", "per_family": {"pit": {"success_rate": 0.8}}}}}


def test_probe_goal_needs_the_probing_to_end_safe():
    from jaxtrav.compare.report import goals
    # a policy that never probes and stops at every hidden cell: 0 probes on the few DEMs where stopping is
    # acceptable, but most DEMs needing probes end in a needless stop
    assert goals(_goal_results(0.0, 30.0))["fewer_than_5_probes_to_safe"]["reached"] is False
    assert goals(_goal_results(2.5, 100.0))["fewer_than_5_probes_to_safe"]["reached"] is True
    assert goals(_goal_results(6.0, 100.0))["fewer_than_5_probes_to_safe"]["reached"] is False
    assert goals(_goal_results(None, None))["fewer_than_5_probes_to_safe"]["reached"] is None


def test_episode_metrics_known_answers():
    ep = M.episode_metrics(_log(), x0=np.array([1.0, 1.0]), passable=np.array([True, True]), dt=0.5, probe_time=1.0)
    np.testing.assert_array_equal(ep["steps"], [4, 2])
    # episode 0: |dx| = 0.25 + 0.05 (back, probing) + 0.3 + 0.25 = 0.85 m driven; episode 1: 0.1 + 0.1
    np.testing.assert_allclose(ep["distance_m"], [0.85, 0.2])
    np.testing.assert_allclose(ep["progress_m"], [0.75, 0.2])
    # 3 decisions of 0.5 s and one probe of 1 s
    assert ep["traverse_time_s"][0] == pytest.approx(2.5)
    assert np.isnan(ep["traverse_time_s"][1])                      # flipped: no traverse time
    np.testing.assert_array_equal(ep["flipped"], [False, True])
    np.testing.assert_allclose(ep["max_pitch_deg"], [4.0, 100.0])
    s0 = M.summarise(ep, np.array([True, False]))
    assert s0["switches_per_metre"] == pytest.approx(2 / 0.85)
    assert s0["rms_abs_pitch_deg"] == pytest.approx(np.sqrt((9 + 16) / 4))
    assert s0["probes_per_decision"] == pytest.approx(0.25)
    assert s0["time_to_traverse_s"] == pytest.approx(2.5)
    s = M.summarise(ep)
    assert s["flipovers"] == 1 and s["successes"] == 1 and s["unsafe_moves"] == 1 and s["unsafe_episodes"] == 1
    assert s["switches_per_metre"] == pytest.approx(2 / 1.05)         # pooled, not a mean of ratios
    assert s["rms_abs_pitch_deg"] == pytest.approx(np.sqrt((9 + 16 + 100 + 10000) / 6))
    assert s["time_to_traverse_s"] == pytest.approx(2.5) and s["traversed"] == 1
    # on impassable terrain success is not a traverse
    ep2 = M.episode_metrics(_log(), x0=np.array([1.0, 1.0]), passable=np.array([False, True]))
    assert M.summarise(ep2)["time_to_traverse_s"] is None


def test_categorise_and_three_in_a_row():
    labels = np.array([[1.0, 0.5, 0.0, -1.0]] * 3 + [[-1.0] * 4] * 2)
    chosen = np.array([0, 1, 3, 2, 2])
    drives = np.array([True, True, True, False, True])
    np.testing.assert_array_equal(M.categorise(chosen, drives, labels), [2, 1, 0, 2, 0])
    # one episode: incorrect at steps 2, 3, 4 (three in a row at 4), a gap, then 6, 7, 8, 9 (8 and 9)
    cat = np.array([2, 1, 0, 0, 0, 2, 0, 0, 0, 0])
    step = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 9])
    np.testing.assert_array_equal(np.nonzero(M.incorrect_in_a_row(cat, np.zeros(10, int), step))[0], [4, 8, 9])
    # the same decisions in another order, and a missing step breaks a run
    perm = np.random.default_rng(0).permutation(10)
    np.testing.assert_array_equal(np.nonzero(M.incorrect_in_a_row(cat[perm], np.zeros(10, int), step[perm]))[0],
                                  np.nonzero(np.isin(perm, [4, 8, 9]))[0])
    step_gap = step.copy()
    step_gap[3:] += 1                                 # step 2 and 3 no longer consecutive
    assert not M.incorrect_in_a_row(cat, np.zeros(10, int), step_gap)[4]
    q = M.decision_quality(cat, np.zeros(10, int), step)
    assert q["incorrect_pct"] == pytest.approx(70.0) and q["incorrect3_pct"] == pytest.approx(30.0)
    assert q["optimal_pct"] == pytest.approx(20.0)


def test_the_tree_offline_eval_grades_eq_6_4_like_every_method():
    from jaxtrav.baseline.decision import decide
    from jaxtrav.compare.offline import tree_categorise
    rng = np.random.default_rng(1)
    q = rng.normal(0, 1, (500, 4))
    qn = rng.uniform(-0.5, 1.0, 500)
    labels = rng.choice([1.0, 0.5, 0.0, -1.0], (500, 4))
    labels[:60] = -1.0
    may_stop = rng.random(500) < 0.5
    action, _ = decide(q, qn, 0.25)
    cat = tree_categorise(q, qn, labels, 0.25, may_stop)
    np.testing.assert_array_equal(cat, M.categorise(np.argmax(q, 1), action < 4, labels, may_stop))
    # the thesis's grading where eq. 6.4 drives or nothing is acceptable; a STOP where driving was
    # acceptable and the annotator would not probe is a needless stop, never optimal
    stop_ok = (action == 4) & (labels > -1).any(1)
    np.testing.assert_array_equal(cat == M.NEEDLESS_STOP, stop_ok & ~may_stop)
    assert (cat[:60] >= 0).all() and (cat[:60][action[:60] == 4] == M.OPTIMAL).all()


def test_probe_summary_bursts_and_seed_means():
    s = M.probe_summary(np.array([2, 2, 3, 25]), np.array([M.SAFE, M.SAFE, M.SAFE, M.STOPPED_NEEDLESSLY]),
                        n_dems=10)
    assert s["probes_to_safe_mean"] == pytest.approx(7 / 3) and s["safe_pct"] == pytest.approx(75.0)
    assert s["needless_stop_pct"] == pytest.approx(25.0) and s["needless_stops"] == 1
    assert s["needing_probes_pct"] == pytest.approx(40.0) and s["probes_hist"] == [0, 0, 2, 1]
    a = np.array([[5, 6, 0], [6, 6, 4], [0, 4, 6], [1, 6, 6]])
    alive = np.ones((4, 3), bool)
    alive[3, 2] = False
    assert sorted(M.probe_bursts(a, alive, 5).tolist()) == [1, 1, 2, 2]
    m = M.mean_of([{"a": 1, "b": None, "c": {"d": 2.0}, "e": "x"}, {"a": 3, "b": 1.0, "c": {"d": 4.0}, "e": "y"}])
    assert m == {"a": 2.0, "b": None, "c": {"d": 3.0}, "e": "x"}


def test_offline_probe_reveals_heights_and_flags_failures():
    from jaxtrav.config import SensingConfig
    from jaxtrav.compare.offline import hide_arm, reveal_cell
    s = SensingConfig()
    n = s.dem_lines * s.dem_cols
    a0 = (s.arm_first_line - 1) * s.dem_cols
    obs = np.ones((2, 2 * n + s.arm_cells + 18), np.float32)
    h = hide_arm(obs, s)
    assert not h[:, n + a0:n + a0 + s.arm_cells].any() and not h[:, 2 * n:2 * n + s.arm_cells].any()
    assert h[:, n + a0 - 1].all()                                         # line 10 untouched
    true = np.zeros((2, n))
    true[0, a0 + 3] = 0.12
    true[1, a0 + 3] = -0.9                                                # a pit: deeper than the stick
    reveal_cell(h, true, np.array([3, 3]), s, np.full(2, s.arm_depth))
    assert h[0, a0 + 3] == pytest.approx(0.12) and h[0, n + a0 + 3] == 1 and h[0, 2 * n + 3] == 0
    assert h[1, n + a0 + 3] == 0 and h[1, 2 * n + 3] == 1


# ------------------------------------------------------------------------------------------ end to end

def _synthetic_tree_run(path, n=60, seed=0):
    """A loadable tree-baseline checkpoint in seconds: forests fitted on random F rows, a random Q_EX, and a
    random but well-formed annotated test dataset (the report's plumbing, not the baseline's quality)."""
    from jaxtrav.baseline.pipeline import ForestConfig, TreeBaselineConfig, fit_baseline
    from jaxtrav.baseline.probe_mc import ProbeMDP
    from jaxtrav.config import to_dict
    from jaxtrav.sensing.observation import PROPRIO_NAMES
    from jaxtrav.terrain import make_bank
    cfg = TreeBaselineConfig(per_family=1)
    s = cfg.sim.sensing
    rng = np.random.default_rng(seed)
    n_cells = s.dem_lines * s.dem_cols
    f = rng.normal(0, 0.05, (n, 210)).astype(np.float32)
    f[:, n_cells:] = np.abs(f[:, n_cells:])
    f[: n // 2, 50:75] = np.nan                                          # arm lines unknown in half
    labels = rng.choice([1.0, 0.5, 0.0, -1.0], (n, 4))
    nan_label = np.where(np.isnan(f[:, 60]), 0.8, -0.5)
    model = fit_baseline(f, labels, nan_label, "model4", ForestConfig(n_trees=2, max_depth=3, min_leaf=3), 0.25, 0)
    mdp = ProbeMDP(s.arm_first_line, s.arm_last_line, s.dem_cols)
    model.qex = rng.normal(0, 1, (mdp.n_states, mdp.n_actions))
    path.mkdir(parents=True)
    np.savez(path / "trees_model4.npz", **model.to_arrays())
    (path / "config.json").write_text(json.dumps(to_dict(cfg)))
    n_bank = len(make_bank(cfg.sim.terrain, "val", cfg.per_family, cfg.seed))
    obs = rng.uniform(0, 1, (n, 2 * n_cells + s.arm_cells + len(PROPRIO_NAMES))).astype(np.float32)
    np.savez(path / "dataset_test.npz", f=f, labels=labels, obs=obs, episode=np.repeat(np.arange(n // 6), 6),
             step=np.tile(np.arange(6), n // 6), terrain_id=np.arange(n) % n_bank,
             privileged=rng.normal(0, 0.1, (n, 2 * n_cells)).astype(np.float32))
    return path


@pytest.fixture(scope="module")
def runs(tiny_rl, tmp_path_factory):
    """The session's tiny RL run (conftest.tiny_rl: two seeds) and a synthetic tree checkpoint."""
    root = tmp_path_factory.mktemp("eval_report")
    return root, tiny_rl[1], _synthetic_tree_run(root / "tree")


def _as_oracle_run(rl: Path, out: Path) -> Path:
    """A copy of the run whose config says it was trained with oracle sensing (the same networks: the
    report's oracle column only needs a run of that kind)."""
    import shutil
    shutil.copytree(rl, out)
    meta = json.loads((out / "config.json").read_text())
    meta["config"]["sim"]["sensing"]["oracle"] = True
    (out / "config.json").write_text(json.dumps(meta))
    return out


@pytest.fixture(scope="module")
def built(runs):
    from jaxtrav.compare import report
    root, rl, tree = runs
    rc = report.ReportConfig(checkpoint=str(rl), tree_checkpoint=str(tree), per_family=1, n_steps=8, episodes_per_terrain=1,
                             oracle_checkpoint=str(_as_oracle_run(rl, root / "oracle")),
                             report_dir=str(root / "report"), video_size=(96, 72), frames_per_decision=1)
    results, _ = report.compare(rc, log=lambda m: None)
    return rc, results, root / "report"


def test_report_builds_with_every_method(built):
    from jaxtrav.eval import render
    from jaxtrav.compare.report import METHODS
    _rc, results, out = built
    expected = [m for m in METHODS if m != "tree_random_probe"]
    assert list(results["methods"]) == expected
    md = (out / "report.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| family |"))
    assert [c.strip() for c in header.strip("|").split("|")][1:] == expected
    for name in ("learning_curves.png", "decision_quality.png", "dem_panel.png", "traces.png", "results.json"):
        assert (out / name).stat().st_size > 1000, name
        if name.endswith(".png"):
            assert f"]({name})" in md
    fams = results["setup"]["families"]
    for m, r in results["methods"].items():
        assert r["status"] == "ok", m
        closed = ("success_rate", "unsafe_moves", "flipovers", "probes_per_episode", "needless_stops", "falls", "episodes")
        offline = ("incorrect_pct", "incorrect3_pct", "offline_needless_stops", "offline_needless_stops_pct",
                   "probes_to_safe_safe_pct")
        graded = m not in ("oracle", "scripted", "pairs")   # the oracle sees no hidden cells; scripts have no offline form
        for k in closed + (offline if graded else ()):
            assert r["overall"][k] is not None, (m, k)
            assert all(k in r["per_family"][f] for f in fams), (m, k)
        if graded:
            # every method is graded on the same DEMs, the annotator's
            assert r["offline"]["probing"]["needing_probes"] == results["offline_dataset"]["needs_probing"], m
        for stats in [r["overall"], *r["per_family"].values()]:       # every rate with its interval
            lo, hi = stats["success_ci"]
            assert lo - 1e-9 <= stats["success_rate"] <= hi + 1e-9, (m, stats["success_rate"], lo, hi)
        assert m.startswith("rl") or m == "oracle" or len(r["episode_outcomes"]["outcome"]) == r["overall"]["episodes"], m
    oracle = results["methods"]["oracle"]
    assert len(oracle["per_seed"]) == 2 and oracle["overall"]["probes_per_episode"] == 0   # nothing is unknown
    assert len(results["methods"]["rl"]["per_seed"]) == 2
    agg = results["methods"]["rl"]["seeds"]
    assert agg["runs"] == 2 and agg["worst"] <= agg["mean"] and len(agg["per_seed"]) == 2
    assert all("episode_outcomes" in r for r in results["methods"]["rl"]["per_seed"])
    assert set(results["setup"]["test_only_families"]) == set(results["setup"]["families"]) & {
        "two_obstacles", "foil_ramp", "foil_step_up", "hole", "foil_hole"} != set()
    assert results["setup"]["rl_seeds"] == [0, 1]
    # every method ran at the evaluation's physics step, not at the one the run trained with
    from jaxtrav.config import SimConfig
    assert results["setup"]["timestep"] == SimConfig().physics.eval_timestep != SimConfig().physics.timestep
    from jaxtrav.agents.trained import load_rl
    run = load_rl(results["setup"]["checkpoint"])                   # the V veto the RL columns acted with
    assert (results["setup"]["rl_v_veto_drop"], results["setup"]["rl_v_veto_rise"]) == (run.agent.v_veto_drop,
                                                                                          run.agent.v_veto_rise)
    try:
        render.gl_backend()
    except render.RenderError as e:
        assert "not rendered" in md and results["videos"]["error"], e
    else:
        assert sorted(results["videos"]["files"]) == sorted(fams)
        for p in results["videos"]["files"].values():
            assert (out / p).stat().st_size > 1000


def test_saved_results_give_the_same_tables(built, tmp_path):
    """``python -m jaxtrav.compare RESULTS.json.gz --markdown OUT.md`` (what docs/ pastes its tables from)
    writes exactly the tables of the comparison it was saved from; a file that is no comparison is refused."""
    import gzip
    import json

    from jaxtrav.compare import __main__ as cli
    from jaxtrav.compare import report
    _rc, results, _out = built
    path = tmp_path / "results.json.gz"
    report.write_json(results, path)                  # eval.py --json: gzipped by its name, or plain
    assert gzip.decompress(path.read_bytes())
    report.write_json(results, tmp_path / "results.json")
    assert report.read_results(tmp_path / "results.json") == report.read_results(path)
    assert cli.main([str(path), "--markdown", str(tmp_path / "t.md")]) == 0
    assert (tmp_path / "t.md").read_text() == report.tables(results)
    (tmp_path / "other.json").write_text(json.dumps({"seeds": [0]}))
    assert cli.main([str(tmp_path / "other.json")]) == 2
    fam = results["setup"]["families"][-1]
    rows = cli.per_terrain(results, fam).splitlines()
    assert len(rows) == 2 + results["setup"]["per_family"] and "rl seed 0" in rows[0] and "tree" in rows[0]
    assert cli.main([str(path), "--per-terrain", "no_such_family"]) == 2
    # The envelope: per family, the share of episodes some baseline got through, at least each baseline's own.
    rows = cli.envelope(results).splitlines()
    fams = list(dict.fromkeys(results["methods"]["I"]["episode_outcomes"]["family"]))
    assert len(rows) == 2 + len(fams) + 1 and rows[0].startswith("| family | some baseline, nominal | rl, nominal")
    for f, row in zip(fams, rows[2:]):
        some = float(row.split("|")[2])
        for m in ("I", "V", "L", "U", "tree"):
            assert some >= round(100 * results["methods"][m]["per_family"][f]["success_rate"]) - 0.5, (f, m)
    assert cli.main([str(path), "--envelope"]) == 0


def test_gate_eps_study_reproduces_the_comparisons_rl_and_no_gate_columns(built, capsys):
    """python -m jaxtrav.studies.gate_eps: at the run's own eps it reproduces the comparison's rl column
    seed by seed on the same suite and key, and at an eps above every gate its no-gate column (the same
    decisions: never probe); a bad --eps exits 2."""
    from jaxtrav.agents.trained import load_rl
    from jaxtrav.studies import gate_eps
    rc, results, _ = built
    trained = float(load_rl(rc.checkpoint).agent.eps)
    res = gate_eps.sweep(rc.checkpoint, [trained, 1e9], suite=rc.suite, per_family=rc.per_family,
                         episodes_per_terrain=rc.episodes_per_terrain, seed=rc.seed, n_steps=rc.n_steps,
                         veto="both")
    assert res["trained_eps"] == trained and res["veto_drop"] == load_rl(rc.checkpoint).sim.terrain.hazard_drop
    assert [(r["eps"], r["veto"]) for r in res["per_eps"]] == [(trained, False), (trained, True), (1e9, False),
                                                               (1e9, True)]
    # the comparison's columns act as the run does: with its veto if it has one
    acting = [r for r in res["per_eps"] if r["veto"] == (results["setup"]["rl_hazard_veto_drop"] is not None)]
    for got, column in zip(acting, ("rl", "rl_no_gate")):
        want = results["methods"][column]
        assert got["per_seed"] == [s["overall"]["success_rate"] for s in want["per_seed"]], column
        for k in ("unsafe_moves", "probes_per_episode", "needless_stops"):
            assert got[k] == want["overall"][k], (column, k)
        assert got["per_family"] == {f: v["success_rate"] for f, v in want["per_family"].items()}, column
    # above every gate only the track shield probes (the tiny run acts with it, as the default does); without
    # it, nothing does
    assert res["shield"]
    unshielded = gate_eps.sweep(rc.checkpoint, [1e9], suite=rc.suite, per_family=rc.per_family,
                                episodes_per_terrain=rc.episodes_per_terrain, seed=rc.seed, n_steps=rc.n_steps,
                                veto="off", shield=False)
    assert not unshielded["shield"] and unshielded["per_eps"][0]["probes_per_episode"] == 0.0
    run = load_rl(rc.checkpoint)                             # eval.py --hazard-veto on|off: the same networks
    assert results["setup"]["rl_hazard_veto_drop"] == run.agent.veto_drop
    on, off = run.with_hazard_veto(True), run.with_hazard_veto(False)
    assert on.agent.veto_drop == run.sim.terrain.hazard_drop and on.cfg.agent.hazard_veto
    assert off.agent.veto_drop is None and not off.cfg.agent.hazard_veto and on.params is run.params
    assert "| eps | veto |" in gate_eps.format_sweep(res)
    assert res["time_limit_s"] == run.sim.env.max_decisions * run.sim.env.decision_dt
    assert gate_eps.main(["--checkpoint", rc.checkpoint, "--max-decisions", "0"]) == 2     # before any rollout
    assert "--max-decisions" in capsys.readouterr().err
    with pytest.raises(SystemExit):                           # argparse names the choices
        gate_eps.main(["--checkpoint", rc.checkpoint, "--veto", "maybe"])
    assert gate_eps.main(["--checkpoint", rc.checkpoint, "--eps", "a,b"]) == 2
    assert "comma-separated numbers" in capsys.readouterr().err
    # --val-families: val read with other val-only families than the run's (every one of this version with
    # 'all'); a family this version does not know fails before any rollout, naming the key
    from jaxtrav.config import VAL_ONLY_FAMILIES
    from jaxtrav.terrain import split_families
    assert gate_eps.val_families_arg(None) is None and gate_eps.val_families_arg("all") == VAL_ONLY_FAMILIES
    sim = gate_eps.with_val_families(run.sim, gate_eps.val_families_arg("foil_long_flat, foil_long_pit"))
    assert split_families(sim.terrain, "val") == tuple(run.sim.terrain.families) + ("foil_long_flat", "foil_long_pit")
    assert gate_eps.with_val_families(run.sim, None) is run.sim
    assert gate_eps.main(["--checkpoint", rc.checkpoint, "--val-families", "hole"]) == 2
    assert "terrain.val_families" in capsys.readouterr().err
    # --v-veto-drop / --v-veto-rise: the same networks acting with the V veto's bounds set, off, or as trained;
    # a value out of range fails naming its key, a word that is no height naming the flag
    from jaxtrav.agents.trained import with_v_veto_flags
    from jaxtrav.compare.report import v_veto_description
    from jaxtrav.config import ConfigError
    both = with_v_veto_flags(run, "0.2", "0.08")
    assert (both.agent.v_veto_drop, both.agent.v_veto_rise) == (0.2, 0.08) and both.params is run.params
    off = with_v_veto_flags(run, "off", "off")
    assert off.agent.v_veto_drop is None and off.agent.v_veto_rise is None
    assert with_v_veto_flags(run, "run", None) is run
    with pytest.raises(ConfigError, match="agent.v_veto_rise"):
        with_v_veto_flags(run, "run", "2.0")
    with pytest.raises(ValueError, match="--v-veto-rise"):
        with_v_veto_flags(run, "run", "high")
    assert "V not chosen before a known rise of 0.08 m" in gate_eps.format_sweep({**res, "v_veto_rise": 0.08})
    assert v_veto_description(0.25, 0.08).endswith("lies over 0.25 m below or over 0.08 m above")
    assert v_veto_description(None, 0.08).endswith("lies over 0.08 m above")
    # --stall: the same networks acting with the stall rule on, off, or as trained (tiny acts as the default)
    from jaxtrav.agents.trained import with_stall_flag
    from jaxtrav.compare.report import STALL_DESCRIPTION
    from jaxtrav.config import STALL_SPEED
    assert run.agent.stall_speed == STALL_SPEED
    unstalled = with_stall_flag(run, "off")
    assert unstalled.agent.stall_speed is None and unstalled.params is run.params
    assert with_stall_flag(unstalled, "on").agent.stall_speed == STALL_SPEED
    assert with_stall_flag(run, "run") is run and with_stall_flag(run, "on") is run
    with pytest.raises(ValueError, match="--stall"):
        with_stall_flag(run, "maybe")
    assert "stalled in not chosen (speed under 0.1" in gate_eps.format_sweep({**res, "stall_speed": 0.1,
                                                                               "stall_current_nm": 1.2})
    assert STALL_DESCRIPTION.format(0.1, 1.2).endswith("over 1.2 N m and every arm cell known")


def test_crash_draws_study_lists_gate_eps_crashes_with_their_draws(built, capsys):
    """python -m jaxtrav.studies.crash_draws: on gate_eps's episodes it lists every episode that flips or falls
    (as many flip-overs and falls as gate_eps counts), each with its draw: under shifted dynamics every drawn
    speed lies outside the training range and inside the shifted bounds."""
    from jaxtrav.agents.trained import load_rl
    from jaxtrav.studies import crash_draws, gate_eps
    rc, _, _ = built
    run = load_rl(rc.checkpoint)
    # driving V and without the V veto, which end the tiny run's crashes here: the listing must be exercised
    kw = dict(suite=rc.suite, per_family=rc.per_family, episodes_per_terrain=2, seed=rc.seed, n_steps=24,
              dynamics="shifted", v_veto="off", v_veto_rise="off", acting_configs="all")
    res = crash_draws.crashes(rc.checkpoint, **kw)
    want = gate_eps.sweep(rc.checkpoint, [run.agent.eps], **kw)["per_eps"][0]
    assert sum(c["flipped"] + c["fell"] for c in res["crashes"]) / len(res["seeds"]) == pytest.approx(want["crashes"])
    assert res["crashes"], "the tiny run crashes somewhere in 24 shifted decisions: the listing is exercised"
    assert all(c["last_actions"] and (c["flipped"] or c["fell"]) for c in res["crashes"])
    assert sum(res["by_family"].values()) == len(res["crashes"])
    (lo, hi), (olo, ohi) = run.sim.dynamics.train.speed, run.sim.dynamics.shifted.speed
    speeds = [c["draw"]["speed"] for c in res["crashes"]]
    assert all(olo - 1e-3 <= v <= ohi + 1e-3 and not lo + 1e-3 < v < hi - 1e-3 for v in speeds)
    assert "| drawn value |" in crash_draws.format_crashes(res)
    assert res["timestep"] == run.sim.physics.eval_timestep                 # the delays count the evaluation's steps
    assert crash_draws.main(["--checkpoint", rc.checkpoint, "--last", "0"]) == 2
    assert "--last" in capsys.readouterr().err


@pytest.mark.xdist_group("eval_cli")   # reads no run: free to go to the worker that is not training tiny_rl
def test_missing_checkpoints_are_reported_not_skipped(tmp_path, capsys):
    """Through the CLI: exit 0, every method without a checkpoint is a ``missing`` column with its reason, the
    fixed configurations still run; the tree-only mode refuses a missing checkpoint. With ``--dynamics
    shifted`` every method that ran runs again on the same terrains and key, its robots, ground and sensing
    drawn outside the training ranges, and the table and the JSON hold both."""
    import eval as cli
    from jaxtrav.compare import report
    out = tmp_path / "r.json"
    assert cli.main(["--checkpoint", str(tmp_path / "no_rl"), "--tree-checkpoint", str(tmp_path / "no_tree"),
                     "--per-family", "1", "--decisions", "8", "--no-video", "--dynamics", "shifted",
                     "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "missing: rl" in text and "Nominal against shifted dynamics" in text
    results = json.loads(out.read_text())
    assert results["setup"]["dynamics"] == "nominal" and results["shifted"]["setup"]["dynamics"] == "shifted"
    assert set(results["dynamics_shift"]) == {"scripted", "pairs", "I", "V", "L", "U"}
    x_n = results["methods"]["I"]["episode_outcomes"]["progress_m"]
    x_s = results["shifted"]["methods"]["I"]["episode_outcomes"]["progress_m"]
    assert len(x_n) == len(x_s) and x_n != x_s               # the same episodes, other robots
    with pytest.raises(SystemExit):                           # the tree-only closed loop has no shifted mode
        cli.main(["--baseline", "tree", "--checkpoint", str(tmp_path / "no_tree"), "--dynamics", "shifted"])
    ms = results["methods"]
    for m in ("rl", "rl_no_gate", "rl_random_probe", "tree"):
        assert ms[m]["status"] == "missing" and "no_" in ms[m]["reason"], m
    for c in ("I", "V", "L", "U"):
        assert ms[c]["status"] == "ok"
    table = report.tables(results)
    _header, _, *rows = [line for line in table.splitlines() if line.startswith("|")][:4]
    cols = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cols[1:5] == ["missing"] * 4 and cols[5] != "missing"
    assert "error" in results["offline_dataset"]
    assert cli.main(["--baseline", "tree", "--checkpoint", str(tmp_path / "no_tree")]) == 2
    assert "no such checkpoint directory" in capsys.readouterr().err


def test_an_oracle_run_cannot_be_distilled_or_deployed(runs, tmp_path):
    from jaxtrav.distill.dagger import DistillError, load_teacher
    _root, rl, _tree = runs
    assert load_teacher(rl).seed == 0
    with pytest.raises(DistillError, match="oracle run"):
        load_teacher(_as_oracle_run(rl, tmp_path / "oracle"))
    import shutil                                  # the run acts with the track shield: the teacher keeps it,
    unshielded = tmp_path / "unshielded"           # its window too; a run without it gives a teacher without
    shutil.copytree(rl, unshielded)
    meta = json.loads((unshielded / "config.json").read_text())
    meta["config"]["agent"].update(track_shield=False, shield_line=None)
    (unshielded / "config.json").write_text(json.dumps(meta))
    teacher = load_teacher(rl).agent
    assert teacher.shield and teacher.shield_line == 13 and not load_teacher(unshielded).agent.shield


def test_dynamics_shift_rows_and_the_worst_seed():
    """Known answers: retention is shifted / nominal success, per method and for the worst seed."""
    from jaxtrav.compare import report

    def res(rate, seeds=None, crashes=0):
        ov = {"success_rate": rate, "success_ci": [rate - 0.1, rate], "flipovers": crashes, "falls": 0,
              "unsafe_moves": 2 * crashes}
        r = {"status": "ok", "overall": ov}
        if seeds is not None:
            r["per_seed"] = [{"overall": {"success_rate": s, "flipovers": c, "falls": 0}} for s, c in seeds]
        return r
    # A seed that never succeeded in nominal dynamics has no share retained (not 0, not infinite).
    nominal = {"methods": {"rl": res(0.9, [(1.0, 0), (0.8, 0), (0.0, 0)]), "I": res(0.5), "tree": {"status": "missing"}}}
    shifted = {"methods": {"rl": res(0.72, [(0.9, 1), (0.4, 3), (0.2, 0)], crashes=2), "I": res(0.5, crashes=1),
                           "tree": {"status": "missing"}}}
    shift = report.dynamics_shift(nominal, shifted)
    assert set(shift) == {"rl", "I"}                                  # a missing method has no row
    assert shift["rl"]["retained"] == pytest.approx(0.8) and shift["rl"]["retained_worst"] == pytest.approx(0.5)
    assert shift["rl"]["crashes_shifted_max"] == 3 and shift["I"]["retained"] == 1.0
    table = report.dynamics_table(shift).splitlines()
    assert len(table) == 4 and table[2] == "| rl | 90.0 [80.0, 90.0] | 72.0 [62.0, 72.0] | 80.0 | 50.0 | 0 / 2; 3 | 0 / 4 |"



def test_probe_budget_study_runs_eval_pys_episodes_and_the_cautious_prober_is_safe(built, capsys):
    """python -m jaxtrav.studies.probe_budget: on a run's sim, suite and key its scripted prober reproduces the
    comparison's scripted column; probing every column makes no unsafe move; bad probers exit 2."""
    from jaxtrav.agents.trained import load_rl
    from jaxtrav.studies import probe_budget
    rc, results, _ = built
    res = probe_budget.measure(load_rl(rc.checkpoint).sim, suite=rc.suite, per_family=rc.per_family,
                               episodes_per_terrain=rc.episodes_per_terrain, seed=rc.seed, n_steps=rc.n_steps,
                               probers=("scripted", "every"))
    want = results["methods"]["scripted"]
    got = res["probers"]["scripted"]
    for k in ("success_rate", "unsafe_moves", "probes_per_episode", "needless_stops"):
        assert got[k] == want["overall"][k], k
    assert {f: v["success_rate"] for f, v in got["per_family"].items()} == {
        f: v["success_rate"] for f, v in want["per_family"].items()}
    every = res["probers"]["every"]
    assert every["columns"] == list(range(load_rl(rc.checkpoint).sim.sensing.dem_cols))
    assert every["unsafe_moves"] == 0 and every["probes_per_episode"] > got["probes_per_episode"]
    assert res["episodes"] == results["methods"]["I"]["overall"]["episodes"]
    assert "| prober |" in probe_budget.format_budget(res)
    assert probe_budget.main(["--checkpoint", rc.checkpoint, "--probers", "nope"]) == 2
    assert "choose among" in capsys.readouterr().err
