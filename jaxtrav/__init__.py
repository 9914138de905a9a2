"""jaxtrav: learned flipper control of tracked robots on terrain with missing data.

Importing jaxtrav imports neither jax nor the env, and changes no environment variable. Where gymnasium is
installed it registers the env id ``jaxtrav/Traverse-v0``; the entry point is the string
``"jaxtrav.env.gym:TraverseGymEnv"``, so jax loads only when ``gymnasium.make`` builds an env.

Programs that run jax computations call :func:`configure_xla` first, before jax starts its backend::

    import jaxtrav
    jaxtrav.configure_xla()          # the XLA CPU flag against the scheduler hang; a quiet mjx import
    import jax

The repository's entry points (train.py, eval.py, ``python -m jaxtrav.bench``, ``python -m jaxtrav.distill``,
tests/conftest.py) and every ``python -m jaxtrav.<module>`` call it at their top.
:func:`enable_compilation_cache` turns jax's persistent compilation cache on.
"""
import os as _os
import sys as _sys
import warnings as _warnings

__version__ = "0.1.0"

ENV_ID = "jaxtrav/Traverse-v0"
_ENTRY_POINT = "jaxtrav.env.gym:TraverseGymEnv"

# jax 0.10.x hung forever in jax.vmap(mjx.step) at batch >= 128 with every worker thread idle; XLA reads its
# flags once, when jax creates its CPU backend.
_HANG_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"



def _backend_started() -> bool:
    """True if jax already created its CPU backend (then XLA_FLAGS set now are ignored)."""
    if "jax" not in _sys.modules:
        return False
    try:
        from jax._src import xla_bridge
        return bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # noqa: BLE001 - private API: assume the worst only when it says so
        return False


def configure_xla(quiet: bool = True) -> str:
    """Configure XLA for jaxtrav. Call it once, first thing, before jax starts (before any jax computation;
    importing jax before it is fine). Idempotent; imports nothing heavy. Returns ``XLA_FLAGS``.

    - Adds ``--xla_cpu_enable_concurrency_optimized_scheduler=false`` to ``XLA_FLAGS``: jax 0.10.x hung
      forever in ``jax.vmap(mjx.step)`` at batch >= 128 with that scheduler on. Warns (RuntimeWarning) when
      jax already started its backend (the flag then takes effect only in child processes) and when
      ``XLA_FLAGS`` already sets the flag to another value (which it leaves alone).
    - ``quiet``: keeps mujoco.mjx's "Failed to import warp: No module named 'warp'" lines (the optional
      warp package, unused here) off stdout when mjx is imported later; any other import message passes.
    """
    flags = _os.environ.get("XLA_FLAGS", "")
    name, value = _HANG_FLAG.split("=")
    given = [t.split("=", 1) for t in flags.split() if t.split("=", 1)[0] == name]
    if not given:
        if _backend_started():
            _warnings.warn("jaxtrav.configure_xla() was called after jax started its backend, so the XLA flag "
                           "that prevents the known CPU scheduler hang does not take effect in this process; "
                           "call it before any jax computation or set XLA_FLAGS=" + _HANG_FLAG,
                           RuntimeWarning, stacklevel=2)
        _os.environ["XLA_FLAGS"] = (flags + " " + _HANG_FLAG).strip()
    elif any(len(g) == 1 or g[1].lower() not in (value, "0") for g in given):
        _warnings.warn(f"XLA_FLAGS sets the scheduler flag to something other than {_HANG_FLAG!r}; batched MJX "
                       "steps may hang (DEVELOPERS.md)", RuntimeWarning, stacklevel=2)
    if quiet:
        from jaxtrav import console
        console.quiet_warp_import()
    return _os.environ["XLA_FLAGS"]


# ---------------------------------------------------------------------------------------- registration
def register_envs() -> None:
    """Register ``jaxtrav/Traverse-v0`` with gymnasium (done on ``import jaxtrav``; idempotent). The entry
    point is a string, so neither jax nor the env module is imported until ``gymnasium.make``."""
    import gymnasium
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=_ENTRY_POINT)


try:
    register_envs()
except ImportError:  # gymnasium not installed (the numpy-only on-robot runtime jaxtrav.deploy needs none)
    pass


def enable_compilation_cache(path: str | None = None) -> str:
    """Turn on jax's persistent compilation cache (default ``~/.cache/jaxtrav/xla``, or ``JAXTRAV_XLA_CACHE``).

    Also keeps two known, harmless XLA log lines of each cache load off the console (see
    ``jaxtrav.console``: the AVX-512 "+prefer-no-gather ... SIGILL" ERROR line and PjRt's "Assume
    version compatibility" warning); everything else XLA logs during a load still shows."""
    import jax
    path = path or _os.environ.get("JAXTRAV_XLA_CACHE", _os.path.expanduser("~/.cache/jaxtrav/xla"))
    _os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    from jaxtrav import console
    console.quiet_cache_loads()
    return path
