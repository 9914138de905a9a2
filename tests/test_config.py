import pytest

from jaxtrav.config import ConfigError, DemoConfig, SimConfig, apply_overrides, from_dict, load, to_dict


def test_defaults_validate():
    DemoConfig().validate()


def test_unknown_key_is_named():
    with pytest.raises(ConfigError, match=r"sim\.physics\.bakend.*unknown key"):
        load(DemoConfig, None, ["sim.physics.bakend=mjx"])


def test_wrong_type_is_named():
    with pytest.raises(ConfigError, match=r"sim\.env\.max_decisions.*expected an int"):
        load(DemoConfig, None, ["sim.env.max_decisions=ten"])


def test_impossible_value_is_named():
    with pytest.raises(ConfigError, match=r"sim\.physics\.backend"):
        load(DemoConfig, None, ["sim.physics.backend=gpu"])
    with pytest.raises(ConfigError, match=r"sim\.physics\.timestep"):
        load(DemoConfig, None, ["sim.physics.timestep=0.03"])
    with pytest.raises(ConfigError, match=r"sim\.physics\.native_jacobian"):
        load(DemoConfig, None, ["sim.physics.native_jacobian=csr"])
    with pytest.raises(ConfigError, match=r"sim\.robot\.configs\.Q"):
        load(DemoConfig, None, ["sim.robot.configs={Q: {front_angle: 0}}"])


def test_a_crash_must_cost_more_than_the_progress_before_a_pit():
    with pytest.raises(ConfigError, match=r"sim\.env\.reward\.terminal"):
        load(DemoConfig, None, ["sim.env.reward.terminal=5"])


def test_overrides_merge_into_defaults_and_round_trip():
    cfg = load(DemoConfig, None, ["sim.robot.configs.L.front_angle=-0.9", "sim.env.reward.probe=0.2"])
    assert cfg.sim.robot.configs["L"].front_angle == -0.9
    assert cfg.sim.robot.configs["L"].rear_angle == 0.0      # untouched fields keep their defaults
    assert cfg.sim.env.reward.probe == 0.2
    assert cfg.sim.env.reward.progress == SimConfig().env.reward.progress
    again = from_dict(DemoConfig, to_dict(cfg))
    assert again == cfg


def test_every_config_file_in_the_repo_loads_for_its_job():
    import pathlib

    import yaml

    from jaxtrav.baseline.pipeline import TreeBaselineConfig
    from jaxtrav.agents.runner import RLConfig
    from jaxtrav.agents.sweep import SweepConfig
    from jaxtrav.distill.dagger import DistillConfig
    jobs = {"demo": DemoConfig, "tree_baseline": TreeBaselineConfig, "rl": RLConfig, "sweep": SweepConfig,
            "distill": DistillConfig}
    paths = sorted(pathlib.Path(__file__).parent.parent.joinpath("configs").glob("*.yaml"))
    assert paths
    for path in paths:
        job = (yaml.safe_load(path.read_text()) or {}).get("job", "rl")
        assert job in jobs, path
        load(jobs[job], path)


# What sets a run's size, not what it learns: the configs may differ in these; full.yaml's longer run also
# explores over a shorter share of its iterations, and tiny.yaml's 300 iterations learn something measurable
# at its pits only with a safety cost (configs/tiny.yaml).
BUDGET = ("num_envs", "iterations", "updates_per_iter", "batch_size", "buffer_size", "learning_starts")
SCHEDULE = {"configs/full.yaml": ("explore_fraction",), "configs/tiny.yaml": ("unsafe_lagrangian",)}


def test_tiny_and_full_train_the_quick_configs_learner():
    """The tests that train read configs/tiny.yaml, and full.yaml is quick's long run: both train the
    default learner, every agent key but the budget equal to quick.yaml's, with its env (rewards, time
    limit), sensing, dynamics draws and hazard depth (the veto's); tiny prices unsafe drives as a multiplier."""
    import dataclasses

    from jaxtrav.agents.dqn import AgentConfig
    from jaxtrav.agents.runner import RLConfig
    quick = load(RLConfig, "configs/quick.yaml")
    assert quick.agent != AgentConfig(), "quick.yaml trains the dataclass defaults: nothing to hold tiny to"
    for path in ("configs/tiny.yaml", "configs/full.yaml"):
        cfg = load(RLConfig, path)
        free = BUDGET + SCHEDULE.get(path, ())
        differ = [f.name for f in dataclasses.fields(AgentConfig)
                  if f.name not in free and getattr(cfg.agent, f.name) != getattr(quick.agent, f.name)]
        assert not differ, f"{path}: agent keys not as in quick.yaml: {differ}"
        assert cfg.sim.env == quick.sim.env, path
        assert cfg.sim.sensing == quick.sim.sensing and cfg.sim.dynamics == quick.sim.dynamics, path
        assert cfg.sim.terrain.hazard_drop == quick.sim.terrain.hazard_drop, path


def test_override_syntax_error():
    with pytest.raises(ConfigError, match="key=value"):
        apply_overrides({}, ["novalue"])


def test_training_never_evaluates_on_the_test_suite():
    """Training runs evaluate (and sweeps rank) on val; test is reached only through eval.py."""
    from jaxtrav.agents.runner import RLConfig
    assert load(RLConfig, "configs/quick.yaml").eval.suite == "val"
    with pytest.raises(ConfigError, match="'eval.suite'.*eval.py"):
        load(RLConfig, "configs/quick.yaml", ["eval.suite=test"])
    with pytest.raises(ConfigError, match="test-only"):
        load(RLConfig, "configs/quick.yaml", ["sim.terrain.families=[flat, hole]"])
    with pytest.raises(ConfigError, match="obstacle_jitter"):
        load(RLConfig, "configs/quick.yaml", ["sim.terrain.obstacle_jitter=2.0"])


def test_iterate_selection_errors_name_the_key():
    """eval.select picks among the greedy checks, on terrains the training bank does not hold."""
    from jaxtrav.agents.runner import RLConfig
    with pytest.raises(ConfigError, match="'eval.select'.*'last' or 'best'"):
        load(RLConfig, "configs/quick.yaml", ["eval.select=val"])
    with pytest.raises(ConfigError, match="'eval.select'.*greedy_every"):
        load(RLConfig, "configs/quick.yaml", ["eval.select=best", "eval.greedy_every=0"])
    with pytest.raises(ConfigError, match="'eval.select_terrain_seed'.*training bank"):
        load(RLConfig, "configs/quick.yaml", ["eval.select=best", "eval.select_terrain_seed=0"])
    with pytest.raises(ConfigError, match="'eval.select_per_family'"):
        load(RLConfig, "configs/quick.yaml", ["eval.select=best", "eval.select_per_family=0"])


def test_an_evaluation_steps_at_eval_timestep_and_training_at_timestep():
    """SimConfig.under: every evaluation (step "eval", the default) runs at physics.eval_timestep, training's own
    checks (step "train") at physics.timestep; the rest of the config is the same either way."""
    import dataclasses
    sim = SimConfig()
    assert (sim.physics.timestep, sim.physics.eval_timestep) == (0.02, 0.01)
    ev, tr = sim.under("shifted"), sim.under("shifted", "train")
    assert ev.physics.timestep == 0.01 and ev.substeps == 50 and ev.dynamics.draw == "shifted"
    assert tr.physics == sim.physics and tr.substeps == 25 and tr.dynamics.draw == "shifted"
    assert dataclasses.replace(ev, physics=sim.physics) == tr
    with pytest.raises(ConfigError, match=r"'step'"):
        sim.under("nominal", "fine")


def test_a_bad_eval_timestep_is_named():
    with pytest.raises(ConfigError, match=r"sim\.physics\.eval_timestep.*\(0, 0\.02\]"):
        load(DemoConfig, None, ["sim.physics.eval_timestep=0.04"])
    with pytest.raises(ConfigError, match=r"sim\.physics\.eval_timestep.*whole number"):
        load(DemoConfig, None, ["sim.physics.eval_timestep=0.003"])     # 0.5 s is no whole number of them
    # the delays must be whole steps at both: 0.03 s is at 0.01 s, not at 0.02 s
    with pytest.raises(ConfigError, match=r"delay.*\(at sim\.physics\.timestep\)"):
        load(DemoConfig, None, ["sim.dynamics.train.delay=[0.0, 0.03]", "sim.physics.eval_timestep=0.01"])
    with pytest.raises(ConfigError, match=r"delay.*\(at sim\.physics\.eval_timestep\)"):
        load(DemoConfig, None, ["sim.physics.eval_timestep=0.0125",       # a 0.02 s delay is 1.6 of its steps
                                "sim.dynamics.train.delay=[0.0, 0.02]"])
    with pytest.raises(ConfigError, match=r"sim\.physics\.eval_timestep.*at most timestep"):
        load(DemoConfig, None, ["sim.physics.timestep=0.005"])


def test_the_stall_hold_is_shipped_at_three_quarters_and_a_bad_one_is_named():
    """agent.stall_hold: 0.75 in every shipped RL config (null, off, in AgentConfig); a fraction in (0, 1] where the
    stall rule has an escape; anything else, or a hold with nothing to hold, fails at load naming the key."""
    from jaxtrav.agents.runner import AgentConfig, RLConfig
    assert AgentConfig().stall_hold is None
    for path in ("configs/quick.yaml", "configs/full.yaml", "configs/tiny.yaml"):
        assert load(RLConfig, path).agent.stall_hold == 0.75, path
    assert load(RLConfig, "configs/quick.yaml", ["agent.stall_hold=1"]).agent.stall_hold == 1
    for bad in (["agent.stall_hold=-0.5"], ["agent.stall_hold=2"], ["agent.stall_hold=[0.5]"],
                ["agent.stall_hold=0.5", "agent.stall_escape=best"]):
        with pytest.raises(ConfigError, match=r"'agent\.stall_hold'"):
            load(RLConfig, "configs/quick.yaml", bad)
