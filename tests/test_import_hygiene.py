"""What importing jaxtrav does and does not do, and the explicit XLA configuration; each in a fresh process.

``import jaxtrav`` registers the gymnasium id and nothing else: no jax, no XLA_FLAGS. ``jaxtrav.configure_xla``
sets the hang flag. Known harmless console lines (mjx's missing-warp print, XLA's cache-load lines) are
kept off the console and nothing else is.
"""
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"


def run(code: str, xla_flags: str | None = None, timeout: int = 120) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter that imports this checkout's jaxtrav, with XLA_FLAGS unset or given."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                         timeout=timeout, cwd=ROOT, env=env, check=False)
    assert out.returncode == 0, out.stdout + out.stderr
    return out


def last_json(out: subprocess.CompletedProcess):
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("xla_flags", [None, "--xla_force_host_platform_device_count=2"])
def test_import_registers_the_env_without_jax_or_xla_flags(xla_flags):
    res = last_json(run(f"""
        import json, os, sys
        import jaxtrav, gymnasium
        assert jaxtrav.__file__.startswith({str(ROOT)!r}), jaxtrav.__file__
        spec = gymnasium.spec("jaxtrav/Traverse-v0")
        print(json.dumps({{"jax": sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib")),
                          "flags": os.environ.get("XLA_FLAGS"), "entry_point": spec.entry_point}}))
    """, xla_flags))
    assert res == {"jax": [], "flags": xla_flags, "entry_point": "jaxtrav.env.gym:TraverseGymEnv"}


def test_deploy_runtime_imports_no_jax_and_sets_no_flag():
    res = last_json(run("""
        import json, os, sys
        import jaxtrav.deploy
        print(json.dumps({"jax": sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "flax")),
                          "flags": os.environ.get("XLA_FLAGS")}))
    """))
    assert res == {"jax": [], "flags": None}


def test_env_module_after_jaxtrav_registers_once_quietly():
    out = run("""
        import warnings
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            import jaxtrav
            import jaxtrav.env.gym
            jaxtrav.register_envs()
            jaxtrav.env.gym.register()
        import gymnasium
        assert "jaxtrav/Traverse-v0" in gymnasium.registry
        bad = [str(x.message) for x in w if "Overriding" in str(x.message) or "registry" in str(x.message)]
        assert not bad, bad
        print("ok")
    """)
    assert out.stdout.strip().splitlines()[-1] == "ok"
    assert "Overriding" not in out.stderr
    assert "Failed to import warp" not in out.stdout + out.stderr   # jaxtrav.env.gym imports mjx quietly


def test_configure_xla_sets_the_flag_once_and_keeps_other_flags():
    res = last_json(run("""
        import json, os, warnings
        import jaxtrav
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            a = jaxtrav.configure_xla()
            b = jaxtrav.configure_xla()
        print(json.dumps([a, b, os.environ["XLA_FLAGS"]]))
    """, "--xla_force_host_platform_device_count=2"))
    want = "--xla_force_host_platform_device_count=2 " + FLAG
    assert res == [want, want, want]


@pytest.mark.parametrize("value", ["true", ""])
def test_configure_xla_warns_when_xla_flags_sets_another_value(value):
    given = "--xla_cpu_enable_concurrency_optimized_scheduler" + (f"={value}" if value else "")
    res = last_json(run("""
        import json, os, warnings
        import jaxtrav
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            jaxtrav.configure_xla()
        print(json.dumps([[str(x.message) for x in w if x.category is RuntimeWarning], os.environ["XLA_FLAGS"]]))
    """, given))
    assert len(res[0]) == 1 and "something other than" in res[0][0]
    assert res[1] == given                                   # left alone


def test_configure_xla_warns_after_jax_started():
    res = last_json(run("""
        import json, warnings
        import jax, jax.numpy as jnp
        import jaxtrav
        jnp.zeros(1).block_until_ready()
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            jaxtrav.configure_xla()
        print(json.dumps([str(x.message) for x in w if x.category is RuntimeWarning]))
    """))
    assert len(res) == 1 and "after jax started its backend" in res[0]


def test_entry_points_call_configure_xla_before_jax_starts():
    """The scripts and the studies call it before importing jax; every other ``python -m jaxtrav.<module>``
    calls it first thing in its ``__main__`` block (after its imports, which load jax without starting its
    backend)."""
    scripts = [ROOT / p for p in ("train.py", "eval.py", "tests/conftest.py", "jaxtrav/bench/__main__.py",
                                  "jaxtrav/distill/__main__.py", "jaxtrav/studies/backend_agreement.py",
                                  "jaxtrav/studies/policy_transfer.py", "jaxtrav/studies/value_trace.py",
                                  "jaxtrav/studies/gate_eps.py", "jaxtrav/studies/probe_budget.py",
                                  "jaxtrav/studies/crash_draws.py", "jaxtrav/studies/physics_switching.py",
                                  "jaxtrav/compare/__main__.py")]
    for path in scripts:
        src = path.read_text()
        assert "jaxtrav.configure_xla()" in src, path
        before = src[:src.index("jaxtrav.configure_xla()")]
        assert not re.search(r"^\s*(import|from)\s+(jax|jaxlib)\b", before, re.M), path
    mains = [p for p in (ROOT / "jaxtrav").rglob("*.py")
             if '__name__ == "__main__"' in p.read_text() and p not in scripts]
    assert len(mains) >= 5, mains
    for path in mains:
        block = path.read_text().split('if __name__ == "__main__":', 1)[1]
        assert block.lstrip().startswith("import jaxtrav\n    jaxtrav.configure_xla()"), path


OTHER_XLA_ERROR = ("E0616 12:00:00.000000  123 cpu_aot_loader.cc:220] Loading XLA:CPU AOT result. Target machine "
                   "feature +avx512f is not  supported on the host machine.")


def test_benign_console_lines_are_dropped_and_others_kept():
    """XLA's C++ log lines of a cache load (as jaxlib 0.9.2 words them) are dropped, anything else is kept."""
    out = run(rf"""
        import os, sys
        from jaxtrav import console
        aot = (b"E0616 12:00:00.000000  123 cpu_aot_loader.cc:220] Loading XLA:CPU AOT result. Target machine "
               b"feature +prefer-no-gather is not  supported on the host machine. Machine type used for XLA:CPU "
               b"compilation doesn't match the machine type for execution. Compile machine features: [+avx512f,"
               b"+prefer-no-gather] vs host machine features: [avx512f]. This could lead to execution errors "
               b"such as SIGILL.\n")
        pjrt = (b"W0616 12:00:00.000000  123 pjrt_executable.cc:642] Assume version compatibility. PjRt-IFRT "
                b"does not track XLA executable versions.\n")
        with console._drop_benign_fd2_lines():
            os.write(2, b"before\n" + aot + pjrt + aot.replace(b"gather", b"scatter") + {OTHER_XLA_ERROR!r}.encode()
                     + b"\n")
            print("python stderr", file=sys.stderr)
        os.write(2, b"after\n")
        assert not console._BENIGN_WARP_IMPORT.fullmatch("Failed to import warp: libcuda.so not found")
        assert console._BENIGN_WARP_IMPORT.fullmatch("Failed to import mujoco_warp: No module named 'warp'")
    """)
    assert out.stderr.splitlines() == ["before", OTHER_XLA_ERROR, "python stderr", "after"]


def test_mjx_import_is_quiet_after_configure_xla():
    out = run("""
        import jaxtrav
        jaxtrav.configure_xla()
        from mujoco import mjx
        import mujoco.mjx.warp as w
        print("warp installed:", w.WARP_INSTALLED)
    """)
    assert "Failed to import" not in out.stdout + out.stderr
    assert out.stdout.strip().splitlines()[-1].startswith("warp installed:")


CACHE_SCRIPT = """
    import json, sys
    import jaxtrav
    jaxtrav.configure_xla()
    jaxtrav.enable_compilation_cache(sys.argv[1])
    import jax, jax.numpy as jnp
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    hits = []
    jax.monitoring.register_event_listener(lambda event, **kw: hits.append(event) if "cache_hits" in event else None)
    f = jax.jit(lambda x, i: (jnp.sin(x)[i] @ jnp.cos(x).T).sum())
    print(json.dumps([float(f(jnp.ones((32, 32)), jnp.arange(32) % 5)), len(hits)]))
"""


def test_compilation_cache_loads_are_quiet_and_hit(tmp_path):
    outs = []
    for _ in range(2):
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
        env["PYTHONPATH"] = str(ROOT)
        out = subprocess.run([sys.executable, "-c", textwrap.dedent(CACHE_SCRIPT), str(tmp_path)],
                             capture_output=True, text=True, timeout=120, cwd=ROOT, env=env, check=False)
        assert out.returncode == 0, out.stderr
        outs.append(out)
    (v1, hits1), (v2, hits2) = (last_json(o) for o in outs)
    assert v1 == v2 and hits1 == 0 and hits2 >= 1                # the second process loaded from the cache
    for o in outs:
        assert "Assume version compatibility" not in o.stderr and "prefer-no-gather" not in o.stderr, o.stderr
        assert "Failed to import warp" not in o.stdout
