"""Shared fixtures: one small terrain bank and env per backend, compiled once for the whole session."""
import os

import jaxtrav  # noqa: F401  (sets the XLA flag before jax starts)

jaxtrav.enable_compilation_cache(os.environ.get("JAXTRAV_XLA_CACHE"))

import pytest  # noqa: E402

from jaxtrav.config import DemoConfig, SimConfig  # noqa: E402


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
