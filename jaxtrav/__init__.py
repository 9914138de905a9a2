"""jaxtrav: learned flipper control of tracked robots on terrain with missing data.

Importing jaxtrav sets the XLA CPU flag that prevents a known scheduler hang (jax 0.10.x hung forever in
``jax.vmap(mjx.step)`` at batch >= 128 with every worker thread idle); it must be set before jax starts
its backend, so import jaxtrav before running any jax computation.
"""
import os as _os
import sys as _sys
import warnings as _warnings

__version__ = "0.1.0"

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


_flags = _os.environ.get("XLA_FLAGS", "")
if _HANG_FLAG.split("=")[0] not in _flags:
    if _backend_started():
        _warnings.warn("jaxtrav was imported after jax started its backend, so the XLA flag that prevents the "
                       "known CPU scheduler hang could not be set; import jaxtrav first or set XLA_FLAGS="
                       + _HANG_FLAG, RuntimeWarning, stacklevel=2)
    _os.environ["XLA_FLAGS"] = (_flags + " " + _HANG_FLAG).strip()
elif _HANG_FLAG not in _flags:
    _warnings.warn(f"XLA_FLAGS sets the scheduler flag to something other than {_HANG_FLAG!r}; batched MJX "
                   "steps may hang (DEVELOPERS.md)", RuntimeWarning, stacklevel=2)

# Versions this release was tested with; results can change with any of them (README, "Reproducibility").
PINNED = {"jax": "0.9.2", "jaxlib": "0.9.2", "mujoco": "3.5.0", "mujoco-mjx": "3.5.0", "brax": "0.14.2",
          "flax": "0.12.6", "optax": "0.2.9", "gymnasium": "1.4.0", "numpy": "2.4.6",
          "orbax-checkpoint": "0.11.36"}


def installed_versions() -> dict:
    """The installed versions of the pinned packages (None where missing)."""
    from importlib import metadata
    out = {}
    for name in PINNED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def enable_compilation_cache(path: str | None = None) -> str:
    """Turn on jax's persistent compilation cache (default ``~/.cache/jaxtrav/xla``)."""
    import jax
    path = path or _os.environ.get("JAXTRAV_XLA_CACHE", _os.path.expanduser("~/.cache/jaxtrav/xla"))
    _os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
