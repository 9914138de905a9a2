"""Console noise that says nothing a user can act on, kept off the console; everything else passes through.

Used by :func:`jaxtrav.configure_xla` (the mjx import) and :func:`jaxtrav.enable_compilation_cache` (cache loads).
"""
import contextlib as _contextlib
import functools as _functools
import importlib.abc as _importlib_abc
import importlib.machinery as _importlib_machinery
import io as _io
import os as _os
import re as _re
import sys as _sys
import threading as _threading

# Console lines that say nothing a user can act on, and the only ones jaxtrav keeps off the console:
#  - XLA:CPU, on every load from the persistent compilation cache on a host with AVX-512: the loader checks
#    LLVM's tuning-only features +prefer-no-gather / +prefer-no-scatter (which XLA itself adds on AVX-512
#    hosts) against the host's ISA features, logs ~1 KB at ERROR level per feature and loads the entry anyway
#    (openxla/xla#44565, jax-ml/jax#38445);
#  - PjRt, at WARNING level on each such load: "Assume version compatibility. ...";
#  - mujoco.mjx, print()ed (stdout) on import when the optional NVIDIA warp package is not installed
#    (jaxtrav does not use it). Any other text, a broken warp install's message included, passes through.
_BENIGN_CACHE_LOAD_LOG = (
    _re.compile(rb"cpu_aot_loader\.cc:\d+\] Loading XLA:CPU AOT result\. Target machine feature "
                rb"\+prefer-no-(gather|scatter) is not +supported on the host machine"),
    _re.compile(rb"pjrt_executable\.cc:\d+\] Assume version compatibility\. PjRt-IFRT does not track XLA "
                rb"executable versions\."),
)
_BENIGN_WARP_IMPORT = _re.compile(r"Failed to import (warp|mujoco_warp): No module named 'warp'")
_WARP_MODULE = "mujoco.mjx.warp"


class _QuietWarpFinder(_importlib_abc.MetaPathFinder):
    """Finds ``mujoco.mjx.warp`` once and runs its import with stdout filtered (see _BENIGN_WARP_IMPORT)."""

    def find_spec(self, fullname, path, target=None):
        if fullname != _WARP_MODULE:
            return None
        with _contextlib.suppress(ValueError):
            _sys.meta_path.remove(self)
        spec = _importlib_machinery.PathFinder.find_spec(fullname, path)
        if spec is not None and spec.loader is not None and hasattr(spec.loader, "exec_module"):
            spec.loader = _QuietLoader(spec.loader)
        return spec


class _QuietLoader(_importlib_abc.Loader):
    def __init__(self, loader):
        self._loader = loader

    def __getattr__(self, attr):
        return getattr(self._loader, attr)

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        buf = _io.StringIO()
        try:
            with _contextlib.redirect_stdout(buf):
                self._loader.exec_module(module)
        finally:
            kept = [ln for ln in buf.getvalue().splitlines(keepends=True)
                    if not _BENIGN_WARP_IMPORT.fullmatch(ln.rstrip("\n"))]
            if kept:
                _sys.stdout.write("".join(kept))


def quiet_warp_import() -> None:
    if _WARP_MODULE in _sys.modules or any(isinstance(f, _QuietWarpFinder) for f in _sys.meta_path):
        return
    _sys.meta_path.insert(0, _QuietWarpFinder())


_fd2_lock = _threading.RLock()


@_contextlib.contextmanager
def _drop_benign_fd2_lines(patterns=_BENIGN_CACHE_LOAD_LOG):
    """Routes file descriptor 2 (where XLA's C++ logging writes) to a temporary file for the block, then
    writes back every line that matches none of ``patterns``, in order. Python's own stderr is flushed first."""
    import tempfile
    with _fd2_lock:
        with _contextlib.suppress(Exception):
            _sys.stderr.flush()
        try:
            tmp = tempfile.TemporaryFile()
        except OSError:  # no usable temp dir: leave the output alone
            tmp = None
        try:
            saved = _os.dup(2) if tmp is not None else None
        except OSError:  # no fd 2 (a daemon): likewise
            tmp.close()
            saved = None
        if saved is None:
            yield
            return
        try:
            _os.dup2(tmp.fileno(), 2)
            yield
        finally:
            with _contextlib.suppress(Exception):
                _sys.stderr.flush()
            _os.dup2(saved, 2)
            _os.close(saved)
            tmp.seek(0)
            kept = b"".join(ln for ln in tmp.read().splitlines(keepends=True)
                            if not any(p.search(ln) for p in patterns))
            tmp.close()
            while kept:
                kept = kept[_os.write(2, kept):]


def quiet_cache_loads() -> None:
    """Wraps jax's persistent-cache read (a private function of the pinned jax) in _drop_benign_fd2_lines; a
    no-op if that function is not where jax 0.9.2 has it (then the lines simply show)."""
    try:
        from jax._src import compilation_cache as cc
        orig = cc.get_executable_and_time
    except (ImportError, AttributeError):
        return
    if getattr(orig, "_jaxtrav_quiet", False):
        return

    @_functools.wraps(orig)
    def get_executable_and_time(*args, **kwargs):
        with _drop_benign_fd2_lines():
            return orig(*args, **kwargs)

    get_executable_and_time._jaxtrav_quiet = True
    cc.get_executable_and_time = get_executable_and_time
