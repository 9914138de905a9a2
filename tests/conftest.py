"""Shared fixtures: one small terrain bank and env per backend, compiled once per test process.

The suite runs on two pytest-xdist workers (``-n 2 --dist loadgroup`` in pyproject's addopts): each module
is one scheduling unit, so its module and session fixtures are built once, on one worker; modules that read
the same expensive session fixture name one ``xdist_group`` (``tiny_rl``), and run on one worker. Units are
handed out in collection order (``--no-loadscope-reorder``), slowest modules first. ``-n 0`` runs everything
in this process."""
import os

import jaxtrav

# The suite is compile-bound (small batches, short runs): XLA's CPU backend at optimisation level 0 compiles
# its programs about 40 % faster and runs them somewhat slower, the same programs to float rounding. Set here,
# before jax starts, so that the subprocesses the tests launch (train.py, eval.py) inherit it; no test compares
# against bits computed outside the suite. A flag already in XLA_FLAGS is left as given.
TEST_XLA_FLAGS = ("--xla_backend_optimization_level=0", "--xla_llvm_disable_expensive_passes=true")
_given = {t.split("=", 1)[0] for t in os.environ.get("XLA_FLAGS", "").split()}
os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", "")]
                                   + [f for f in TEST_XLA_FLAGS if f.split("=", 1)[0] not in _given]).strip()
jaxtrav.configure_xla()  # the XLA CPU flag against the scheduler hang, before jax starts
jaxtrav.enable_compilation_cache(os.environ.get("JAXTRAV_XLA_CACHE"))

import pytest  # noqa: E402

from jaxtrav.config import DemoConfig, SimConfig  # noqa: E402


# The modules with the longest fixtures, longest first (``--durations`` of a whole run): started first, so
# that no worker is left with one of them at the end while the other idles.
SLOW_FIRST = ("test_repro", "test_training", "test_eval_report", "test_agents", "test_tree_baseline",
              "test_backends", "test_distill", "test_no_hang")


@pytest.hookimpl(tryfirst=True)        # before xdist's own hook reads the groups
def pytest_collection_modifyitems(items):
    """Every test without an explicit ``xdist_group`` joins its module's group; the slow modules go first."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    rank = lambda item: next((i for i, m in enumerate(SLOW_FIRST) if item.module.__name__.endswith(m)), len(SLOW_FIRST))
    items.sort(key=rank)               # stable: within a module, the file's order


@pytest.fixture(scope="session")
def sim_cfg() -> SimConfig:
    return SimConfig()


@pytest.fixture(scope="session")
def matrix_native():
    """The behaviour matrix on the native backend (scenarios + one terrain per family)."""
    from jaxtrav.eval import behaviour
    cfg = DemoConfig(episodes_per_cell=1)
    bank, names = behaviour.build_bank(cfg)
    from jaxtrav.env.traverse import TraverseEnv
    env = TraverseEnv(cfg.sim, bank)
    res = behaviour.run_matrix(cfg, env, bank, names)
    res["foil"] = behaviour.foil_probe_check(env, names.index("foil_flat"))
    res["env"], res["names"] = env, names
    return res


class Compiled:
    """An env with its jitted single-env reset/step, shared by every test of the session."""

    def __init__(self, env):
        import jax
        self.env = env
        self.reset = jax.jit(env.reset)
        self.step = jax.jit(env.step)
        self.vstep = jax.jit(jax.vmap(env.step))
        self.vreset = jax.jit(jax.vmap(env.reset))


@pytest.fixture(scope="session")
def native_env():
    from jaxtrav.env.traverse import TraverseEnv
    from jaxtrav.terrain import make_bank
    cfg = SimConfig()
    return Compiled(TraverseEnv(cfg, make_bank(cfg.terrain, "train", 1, 0)))


@pytest.fixture(scope="session")
def tiny_rl(tmp_path_factory):
    """(config, run dir, summary) of configs/tiny.yaml (flat and pits) trained for two seeds at once
    (vmapped), without the end-of-run eval: the one tiny RL run that the training, report and run-directory
    tests read (tests that write into a run copy it first)."""
    from jaxtrav.agents.runner import RLConfig, train
    from jaxtrav.config import load
    cfg = load(RLConfig, "configs/tiny.yaml")
    out = tmp_path_factory.mktemp("runs") / "tiny"
    summary = train(cfg, out, seeds=(0, 1), progress=False, evaluate=False, log=lambda m: None)
    return cfg, out, summary
