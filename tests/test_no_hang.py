"""A hang is a failure: vmap(mjx.step) at batch 128 (where jax 0.10.2 hung on CPU) under a timeout."""
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import jaxtrav
    jaxtrav.configure_xla()
    import jax, jax.numpy as jnp
    from jaxtrav.config import SimConfig
    from jaxtrav.env.traverse import AutoReset, TraverseEnv
    from jaxtrav.terrain import make_bank
    import dataclasses
    jaxtrav.enable_compilation_cache()
    cfg = SimConfig()
    cfg = dataclasses.replace(cfg, physics=dataclasses.replace(cfg.physics, backend="mjx"))
    env = AutoReset(TraverseEnv(cfg, make_bank(cfg.terrain, "train", 1, 0, families=("flat",))), 128)
    st = jax.jit(env.reset)(jax.random.PRNGKey(0))
    st = jax.jit(env.step)(st, jnp.zeros(128, jnp.int32))
    jax.block_until_ready(st.obs)
    print("ok", float(st.pipeline_state.qpos[:, 0].mean()))
""")


def test_batched_mjx_step_does_not_hang():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=420)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "ok" in out.stdout
