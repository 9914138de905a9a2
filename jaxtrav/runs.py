"""The run directory, written and read one way: its record (config, seeds, versions), checkpoints with the
fallback to the previous one, JSON and JSONL files, and version warnings.

Every job's run directory holds ``config.json``, the run's record: ``{"config": ..., "seeds": ...,
"versions": ...}`` (plus what the job adds). Jobs with a training state (RL) keep orbax checkpoints under
``state/<step>/``, each holding ``state`` (the pytree) and ``rows`` (the metric rows so far, JSON).

Imports neither jax nor orbax at module level (the checkpoint functions do), so a job that only reads
records stays light. The typed loader of an RL run is :func:`jaxtrav.agents.trained.load_rl`: it needs the
RL job's config class, which lives above this module.
"""
from __future__ import annotations

import dataclasses
import gzip
import json
from pathlib import Path

RECORD = "config.json"

# Versions this release was tested with; results can change with any of them (docs/reproducibility.md).
PINNED = {"jax": "0.9.2", "jaxlib": "0.9.2", "mujoco": "3.5.0", "mujoco-mjx": "3.5.0", "brax": "0.14.2",
          "flax": "0.12.6", "optax": "0.2.9", "gymnasium": "1.4.0", "numpy": "2.4.6",
          "orbax-checkpoint": "0.11.36"}


class RunError(RuntimeError):
    """A run directory cannot be used as asked (exists, mismatches on resume, unreadable); nothing was
    changed."""


# ------------------------------------------------------------------------------------------ files

def write_json(path: str | Path, obj, default=None) -> None:
    """``obj`` as indented JSON at ``path``, gzipped when its name ends in ``.gz``, replacing it at once (a
    crash mid-write leaves the previous file; ``default``: json.dump's, for values JSON lacks)."""
    path = Path(path)
    text = json.dumps(obj, indent=1, default=default)
    tmp = path.with_name(path.name + ".tmp")
    # mtime 0: the same object gives the same bytes
    tmp.write_bytes(gzip.compress(text.encode(), mtime=0) if path.suffix == ".gz" else text.encode())
    tmp.replace(path)


def write_jsonl(path: str | Path, rows: list) -> None:
    """The rows as JSON lines, replacing ``path`` at once (a crash mid-write leaves the previous file)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
    tmp.replace(path)


def read_jsonl(path: str | Path, drop: tuple = ()) -> list:
    """The rows of a JSONL file (blank lines skipped), without the keys in ``drop`` (e.g. wall-clock times,
    which no two runs share)."""
    rows = [json.loads(x) for x in Path(path).read_text().splitlines() if x.strip()]
    return [{k: v for k, v in r.items() if k not in drop} for r in rows]


# ------------------------------------------------------------------------------------------ versions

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


def version_warnings(recorded: dict | None, installed: dict | None = None) -> list:
    """One message per pinned package whose ``installed`` version (default: this machine's) differs from
    the one a run ``recorded``; packages the record lacks are not compared."""
    now = installed_versions() if installed is None else installed
    return [f"{k}: run recorded {v}, installed {now.get(k)}" for k, v in (recorded or {}).items()
            if k in now and now.get(k) != v]


# ------------------------------------------------------------------------------------------ the record

def record(config: dict, seeds, **extra) -> dict:
    """A run's record: its resolved config (as a dict), seeds, this machine's versions and ``extra``."""
    return {"config": config, "seeds": list(seeds), "versions": installed_versions(), **extra}


def config_differences(a, b, prefix: str = "") -> list:
    """Dotted keys in which two nested config dicts differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += config_differences(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else k)
        return out
    return [] if a == b else [prefix]


def read_record(run_dir: str | Path, what: str = "run") -> dict:
    """The record of ``run_dir``; RunError if it is missing or unreadable."""
    path = Path(run_dir) / RECORD
    if not path.exists():
        raise RunError(f"{run_dir}: no {RECORD}; not a{'n' if what[0] in 'aeiou' else ''} {what} directory")
    try:
        rec = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise RunError(f"{path} is corrupt ({e})") from None
    if not isinstance(rec, dict):
        raise RunError(f"{path}: unreadable run record (not a JSON object)")
    return rec


def prepare(out: str | Path, rec: dict, resume: bool, log=print) -> dict:
    """Create or check a run directory for the record ``rec`` (from :func:`record`); returns the record in
    force. A fresh run refuses a non-empty directory (nothing is overwritten) and writes ``config.json``
    atomically (a kill never leaves half of one). ``resume`` requires the same config and seeds, and logs a
    warning per package whose version differs from the run's."""
    out = Path(out)
    path = out / RECORD
    if resume:
        if not path.exists():
            raise RunError(f"--resume: {path} not found; nothing to resume")
        try:
            saved = read_record(out)
        except RunError as e:
            raise RunError(f"--resume: {e}") from None
        diff = config_differences(saved.get("config"), rec["config"])
        if diff:
            raise RunError(f"--resume: the config differs from the run's in: {', '.join(diff)}")
        if saved.get("seeds") != rec["seeds"]:
            raise RunError(f"--resume: seeds {rec['seeds']} differ from the run's {saved.get('seeds')}")
        for w in version_warnings(saved.get("versions")):
            log(f"warning: version differs from the run's (results may not match bit for bit): {w}")
        return saved
    if out.exists() and any(out.iterdir()):
        raise RunError(f"{out} already holds a run; use --resume to continue it, or another run name "
                       f"(--set run=NAME)")
    out.mkdir(parents=True, exist_ok=True)
    write_json(path, rec)
    return rec


# ------------------------------------------------------------------------------------------ checkpoints

@dataclasses.dataclass(frozen=True)
class Restored:
    """What :func:`restore` found: the step, the state (shaped like the template), the metric rows, one
    message per newer checkpoint that could not be read (the fallback, said out loud), and the pytrees saved
    beside the state that were asked for."""
    step: int
    state: object
    rows: list
    errors: list
    extra: dict = dataclasses.field(default_factory=dict)   # the ``extra`` pytrees asked for, by name


def checkpoint_manager(run_dir: str | Path, keep: int):
    """An orbax CheckpointManager over ``run_dir/state`` keeping the newest ``keep`` steps. Orbax writes
    each step to a temporary directory and renames it when complete, so a kill during a save leaves the
    previous step intact."""
    import orbax.checkpoint as ocp
    return ocp.CheckpointManager((Path(run_dir) / "state").absolute(), options=ocp.CheckpointManagerOptions(
        max_to_keep=keep, create=True, enable_async_checkpointing=False))


def save(mngr, step: int, state, rows: list, extra: dict | None = None) -> None:
    """Checkpoint ``state`` (a pytree) and the metric ``rows`` as ``step``, synchronously; ``extra``: more
    pytrees saved beside the state in the same step, by name (read back with :func:`restore`'s ``extra``)."""
    import orbax.checkpoint as ocp
    items = {name: ocp.args.StandardSave(tree) for name, tree in (extra or {}).items()}
    mngr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state), rows=ocp.args.JsonSave(rows),
                                            **items))
    mngr.wait_until_finished()


def _newest_readable(mngr, read) -> Restored:
    errors = []
    for step in sorted(mngr.all_steps(), reverse=True):
        try:
            state, rows, extra = read(step)
            return Restored(step, state, rows, errors, extra)
        except Exception as e:  # noqa: BLE001 - any unreadable checkpoint: try the one before
            errors.append(f"checkpoint {step} unreadable ({type(e).__name__}: {str(e)[:200]})")
    raise RunError(f"no readable checkpoint under {mngr.directory}" + (": " + "; ".join(errors) if errors else ""))


def _abstract(template):
    import jax
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), template)


def restore(mngr, template, extra: dict | None = None) -> Restored:
    """The whole state of the newest readable checkpoint, shaped like ``template`` (a pytree of arrays),
    and the pytrees ``extra`` names (:func:`save`), each shaped like its template; a damaged newest one
    falls back to the previous (``errors`` says which, and why)."""
    import orbax.checkpoint as ocp
    extra = extra or {}
    args = ocp.args.Composite(state=ocp.args.StandardRestore(_abstract(template)), rows=ocp.args.JsonRestore(),
                              **{k: ocp.args.StandardRestore(_abstract(t)) for k, t in extra.items()})

    def read(step):
        got = mngr.restore(step, args=args)
        return got["state"], list(got["rows"]), {k: got[k] for k in extra}
    return _newest_readable(mngr, read)


def restore_fields(mngr, templates: dict, item: str = "state") -> Restored:
    """Only the fields ``templates`` names (e.g. ``{"params": ...}``) of the saved pytree ``item`` (the
    state, or one saved beside it: :func:`save`'s ``extra``), each shaped like its template, all from the
    newest checkpoint where every one is readable (same fallback as :func:`restore`); ``state`` is the dict
    of fields, ``rows`` is empty."""
    import orbax.checkpoint as ocp
    args = ocp.args.Composite(**{item: ocp.args.PyTreeRestore(item=_abstract(dict(templates)), partial_restore=True)})

    def read(step):
        got = mngr.restore(step, args=args)[item]
        return {k: got[k] for k in templates}, [], {}
    return _newest_readable(mngr, read)


def restore_part(mngr, name: str, template, item: str = "state") -> Restored:
    """Only the field ``name`` of ``item`` (:func:`restore_fields`); ``state`` is that field."""
    got = restore_fields(mngr, {name: template}, item)
    return dataclasses.replace(got, state=got.state[name])
