"""A finished (or checkpointed) RL run, loaded as one typed object: what evaluation, distillation, the
report and the studies read (``load_rl``)."""
from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp

from jaxtrav import runs
from jaxtrav.agents.qat import Agent
from jaxtrav.agents.runner import (RLConfig, check_acting_configs, check_shield_columns, check_shield_fast_columns,
                                   check_stall, check_stall_escape, check_stall_hold, check_v_veto,
                                   check_veto_reference, escape_under, hold_under, make_agent, seed_keys,
                                   seed_slice)
from jaxtrav.config import (CONFIG_NAMES, SHIELD_COLUMNS, SHIELD_FAST_CHOICES, SHIELD_FAST_COLUMNS, STALL_CHOICES,
                            STALL_ESCAPES, STALL_SPEED, VETO_REFERENCES, ConfigError, SimConfig, check_key, from_dict)
from jaxtrav.sensing.observation import ObsSpec


@dataclasses.dataclass(frozen=True)
class RLRun:
    """An RL run directory's config, seeds and greedy-policy parameters.

    ``params`` has a leading seed axis [len(seeds), ...], from the newest readable checkpoint (``step`` is
    its iteration, ``fallback`` one message per newer checkpoint that could not be read): each seed's last
    iterate, or with ``eval.select: best`` the iterate it kept; ``kept_iteration`` says which, per seed."""
    path: Path
    cfg: RLConfig
    seeds: tuple
    params: dict
    agent: Agent
    versions: dict
    step: int
    fallback: tuple = ()
    kept_iteration: tuple = ()

    @property
    def sim(self) -> SimConfig:
        return self.cfg.sim

    def with_hazard_veto(self, on: bool) -> RLRun:
        """The same run acting with the hazard veto (at its ``terrain.hazard_drop``) or without it, whatever
        its ``agent.hazard_veto``: the networks are unchanged, only the acting rule differs."""
        cfg = dataclasses.replace(self.cfg, agent=dataclasses.replace(self.cfg.agent, hazard_veto=bool(on)))
        return dataclasses.replace(self, cfg=cfg, agent=make_agent(cfg))

    def with_v_veto(self, drop: float | None, rise: float | None) -> RLRun:
        """The same run acting with the V veto at ``drop`` m below and ``rise`` m above the tracks (None:
        none that way), whatever its ``agent.v_veto_drop`` and ``agent.v_veto_rise``: the networks are
        unchanged, only the acting rule differs. A height out of range fails naming its key."""
        drop = None if drop is None else float(drop)
        rise = None if rise is None else float(rise)
        check_v_veto(drop, "agent.v_veto_drop")   # these keys only: an older run's config is not checked again
        check_v_veto(rise, "agent.v_veto_rise")
        agent = dataclasses.replace(self.cfg.agent, v_veto_drop=drop, v_veto_rise=rise)
        cfg = dataclasses.replace(self.cfg, agent=agent)
        return dataclasses.replace(self, cfg=cfg, agent=make_agent(cfg))

    def with_stall(self, speed: float | None) -> RLRun:
        """The same run acting with the stall rule at the speed fraction ``speed`` (None: without it) and its
        ``agent.stall_current``, whatever its ``agent.stall_speed``: the networks are unchanged, only the acting
        rule differs. A fraction out of range fails naming its key. Without the stall rule a stall drives nowhere:
        its escape becomes ``best`` and its hold none."""
        speed = None if speed is None else float(speed)
        check_stall(speed, self.cfg.agent.stall_current)
        escape = escape_under(self.cfg.agent.stall_escape, speed)
        hold = hold_under(self.cfg.agent.stall_hold, escape, speed)
        cfg = dataclasses.replace(self.cfg, agent=dataclasses.replace(self.cfg.agent, stall_speed=speed,
                                                                      stall_escape=escape, stall_hold=hold))
        return dataclasses.replace(self, cfg=cfg, agent=make_agent(cfg))

    def with_acting(self, configs: tuple, reference: str, escape: str | None = None) -> RLRun:
        """The same run acting with only ``configs`` (names of CONFIG_NAMES), the vetoes' heights measured
        from ``reference`` (VETO_REFERENCES) and a stall driving ``escape`` (STALL_ESCAPES; None: the run's
        ``agent.stall_escape``), whatever its ``agent.acting_configs``, ``agent.veto_reference`` and
        ``agent.stall_escape``: the networks are unchanged, only the acting rule differs (the run's
        ``agent.stall_hold`` holds the new escape, and is none with ``best``). A bad value fails naming its key."""
        configs = tuple(configs)
        escape = self.cfg.agent.stall_escape if escape is None else escape
        check_acting_configs(configs)
        check_veto_reference(reference)
        check_stall_escape(escape, configs, self.cfg.agent.stall_speed is not None,
                           hint="act with the stall rule (--stall on), or --stall-escape best")
        agent = dataclasses.replace(self.cfg.agent, acting_configs=configs, veto_reference=reference,
                                    stall_escape=escape,
                                    stall_hold=hold_under(self.cfg.agent.stall_hold, escape,
                                                          self.cfg.agent.stall_speed))
        cfg = dataclasses.replace(self.cfg, agent=agent)
        return dataclasses.replace(self, cfg=cfg, agent=make_agent(cfg))

    def with_stall_hold(self, hold: float | None) -> RLRun:
        """The same run acting with its stall escape held under the speed fraction ``hold`` (None: no hold),
        whatever its ``agent.stall_hold``: the networks are unchanged, only the acting rule differs. A fraction out
        of range, or a hold without a stall escape, fails naming the key."""
        hold = None if hold is None else float(hold)
        a = self.cfg.agent
        check_stall_hold(hold, a.stall_escape, a.stall_speed is not None,
                         hint="act with the stall rule and an escape (--stall on, --stall-escape U), or --stall-hold off")
        cfg = dataclasses.replace(self.cfg, agent=dataclasses.replace(a, stall_hold=hold))
        return dataclasses.replace(self, cfg=cfg, agent=make_agent(cfg))

    def with_shield_fast(self, on: bool) -> RLRun:
        """The same run acting (and, were it trained again, exploring) with the fast shield on or off
        (``agent.shield_fast``), whatever its config: the networks are unchanged, only the shield differs. Off
        the shield, on fails naming the key."""
        check_key(not on or self.cfg.agent.track_shield, "agent.shield_fast",
                  "is the track shield's window at speed: the run has no shield (agent.track_shield)")
        columns = self.cfg.agent.shield_fast_columns if on else "shield"    # off: no window to place
        cfg = dataclasses.replace(self.cfg, agent=dataclasses.replace(self.cfg.agent, shield_fast=bool(on),
                                                                      shield_fast_columns=columns))
        return dataclasses.replace(self, cfg=cfg, agent=make_agent(cfg))

    def with_shield_fast_columns(self, columns: str) -> RLRun:
        """The same run's fast window on the DEM columns ``columns`` names (SHIELD_FAST_COLUMNS), whatever its
        ``agent.shield_fast_columns``: the networks are unchanged. A bad name, or wide without the fast window,
        fails naming the key."""
        check_shield_fast_columns(columns, self.cfg.agent.shield_fast)
        cfg = dataclasses.replace(self.cfg, agent=dataclasses.replace(self.cfg.agent, shield_fast_columns=columns))
        return dataclasses.replace(self, cfg=cfg, agent=make_agent(cfg))

    def with_shield_columns(self, columns: str) -> RLRun:
        """The same run acting with the shield on the DEM columns ``columns`` names (SHIELD_COLUMNS), whatever
        its ``agent.shield_columns``: the networks are unchanged, only the shield differs. A bad name, or outer
        without the shield, fails naming the key."""
        check_shield_columns(columns, self.cfg.agent.track_shield)
        cfg = dataclasses.replace(self.cfg, agent=dataclasses.replace(self.cfg.agent, shield_columns=columns))
        return dataclasses.replace(self, cfg=cfg, agent=make_agent(cfg))

    def seed_params(self, i: int) -> dict:
        """Seed index i's parameters (no seed axis)."""
        return seed_slice(self.params, i)


def with_v_veto_flags(rl: RLRun, drop: str | None, rise: str | None = None) -> RLRun:
    """The flags ``--v-veto-drop`` and ``--v-veto-rise`` (eval.py, the studies): the run ``rl`` acting with the V veto's drop and rise each at
    a height in m (a number as text), off, or as it was trained (None or ``run``: its ``agent.v_veto_drop``,
    ``agent.v_veto_rise``). A value out of range fails naming its key."""
    def value(text, flag, trained):
        if text is None or text == "run":
            return trained
        if text == "off":
            return None
        try:
            return float(text)
        except ValueError:
            raise ValueError(f"{flag}: {text!r}; expected run, off or a height in m") from None
    a = rl.cfg.agent
    drop, rise = value(drop, "--v-veto-drop", a.v_veto_drop), value(rise, "--v-veto-rise", a.v_veto_rise)
    if (drop, rise) == (a.v_veto_drop, a.v_veto_rise):
        return rl
    return rl.with_v_veto(drop, rise)


def with_stall_flag(rl: RLRun, flag: str | None) -> RLRun:
    """The flag ``--stall`` (eval.py, the studies): the run ``rl`` acting with the stall rule (``on``: at its
    ``agent.stall_speed``, or :data:`jaxtrav.config.STALL_SPEED` if it has none), without it (``off``), or as it
    was trained (None or ``run``)."""
    if flag is None or flag == "run":
        return rl
    if flag not in STALL_CHOICES:
        raise ValueError(f"--stall: {flag!r}; expected one of {STALL_CHOICES}")
    trained = rl.cfg.agent.stall_speed
    speed = None if flag == "off" else (STALL_SPEED if trained is None else trained)
    return rl if speed == trained else rl.with_stall(speed)


def acting_flag_values(configs: str | None, reference: str | None, own_configs, own_reference) -> tuple:
    """(configuration names, veto reference) the flags ``--acting-configs`` and ``--veto-reference`` say: the
    names given comma-separated (``I,L,U``), ``all`` the four, None or ``run`` ``own_configs``; ``tracks`` or
    ``contact``, None or ``run`` ``own_reference``. A bad value: ValueError naming its flag."""
    if configs is None or configs == "run":
        names = tuple(own_configs)
    elif configs == "all":
        names = CONFIG_NAMES
    else:
        names = tuple(c.strip() for c in configs.split(","))
        if not names or any(c not in CONFIG_NAMES for c in names) or len(set(names)) != len(names):
            raise ValueError(f"--acting-configs: {configs!r}; expected run, all or distinct names of "
                             f"{','.join(CONFIG_NAMES)} separated by commas")
    ref = own_reference if reference is None or reference == "run" else reference
    if ref not in VETO_REFERENCES:
        raise ValueError(f"--veto-reference: {reference!r}; expected run or one of {VETO_REFERENCES}")
    return names, ref


def stall_escape_flag_value(flag: str | None, own: str) -> str:
    """Where the flag ``--stall-escape`` says a stall drives: one of STALL_ESCAPES, or ``own`` for None or
    ``run``. A bad value: ValueError naming the flag."""
    if flag is None or flag == "run":
        return own
    if flag not in STALL_ESCAPES:
        raise ValueError(f"--stall-escape: {flag!r}; expected run or one of {STALL_ESCAPES}")
    return flag


def stall_hold_flag_value(flag: str | None, own: float | None) -> float | None:
    """The speed fraction the flag ``--stall-hold`` says the stall escape holds under: a number as text, None for
    ``off``, or ``own`` for None or ``run``. A value that is not a number: ValueError naming the flag (a number out of
    range fails where it is applied, naming its key)."""
    if flag is None or flag == "run":
        return own
    if flag == "off":
        return None
    try:
        return float(flag)
    except ValueError:
        raise ValueError(f"--stall-hold: {flag!r}; expected run, off or a fraction of the commanded speed") from None


def shield_fast_flag_value(flag: str | None, own: bool) -> bool:
    """Whether the flag ``--shield-fast`` says the fast shield acts: ``on``, ``off``, or ``own`` for None or
    ``run``. A bad value: ValueError naming the flag."""
    if flag is None or flag == "run":
        return bool(own)
    if flag not in SHIELD_FAST_CHOICES:
        raise ValueError(f"--shield-fast: {flag!r}; expected one of {SHIELD_FAST_CHOICES}")
    return flag == "on"


def with_acting_flags(rl: RLRun, configs: str | None, reference: str | None, escape: str | None = None,
                      shield_fast: str | None = None, shield_columns: str | None = None,
                      shield_fast_columns: str | None = None, stall_hold: str | None = "run") -> RLRun:
    """The flags ``--acting-configs``, ``--veto-reference``, ``--stall-escape``, ``--shield-fast``,
    ``--shield-columns`` and ``--stall-hold`` (eval.py, the studies; :func:`acting_flag_values`,
    :func:`stall_escape_flag_value`, :func:`shield_fast_flag_value`, :func:`stall_hold_flag_value`): the run ``rl``
    acting with only those configurations, the vetoes' heights from that plane, a stall driving there, the fast
    shield on or off, the shield on those columns and the escape held under that speed fraction (or not); None or
    ``run`` keeps the run's own (the run's hold under the escape acted with: none for ``best``). A bad value fails
    naming its flag (or, for an escape outside the acting configurations, a fast shield or outer columns without a
    shield, or a hold out of range or without an escape, its key). ``--shield-fast-columns`` places the fast window
    (after ``--shield-fast``)."""
    a = rl.cfg.agent
    if shield_columns not in (None, "run"):
        if shield_columns not in SHIELD_COLUMNS:
            raise ValueError(f"--shield-columns: {shield_columns!r}; expected run or one of {SHIELD_COLUMNS}")
        if shield_columns != a.shield_columns:
            rl = rl.with_shield_columns(shield_columns)
    names, ref = acting_flag_values(configs, reference, a.acting_configs, a.veto_reference)
    esc = stall_escape_flag_value(escape, a.stall_escape)
    fast = shield_fast_flag_value(shield_fast, a.shield_fast)
    if fast != a.shield_fast:
        rl = rl.with_shield_fast(fast)
    if shield_fast_columns not in (None, "run"):
        if shield_fast_columns not in SHIELD_FAST_COLUMNS:
            raise ValueError(f"--shield-fast-columns: {shield_fast_columns!r}; expected run or one of "
                             f"{SHIELD_FAST_COLUMNS}")
        if shield_fast_columns != rl.cfg.agent.shield_fast_columns:
            rl = rl.with_shield_fast_columns(shield_fast_columns)
    if (names, ref, esc) != (tuple(a.acting_configs), a.veto_reference, a.stall_escape):
        rl = rl.with_acting(names, ref, esc)
    hold = stall_hold_flag_value(stall_hold, rl.cfg.agent.stall_hold)
    if hold != rl.cfg.agent.stall_hold:
        rl = rl.with_stall_hold(hold)
    return rl


def load_rl(run_dir: str | Path) -> RLRun:
    """The RL run at ``run_dir``. RunError (naming the file) when the directory, its record or every
    checkpoint is unusable; a RuntimeWarning per package whose installed version differs from the run's."""
    run_dir = Path(run_dir)
    rec = runs.read_record(run_dir, "RL run")
    try:
        cfg = from_dict(RLConfig, rec["config"])
        seeds = tuple(rec["seeds"])
    except (KeyError, TypeError, ConfigError) as e:
        raise runs.RunError(f"{run_dir / runs.RECORD}: unreadable run config ({e})") from None
    versions = rec.get("versions", {})
    for w in runs.version_warnings(versions):
        warnings.warn(f"{run_dir}: version differs from the run's (results may not match bit for bit): {w}",
                      RuntimeWarning, stacklevel=2)
    agent = make_agent(cfg)
    n_obs = ObsSpec.of(cfg.sim.sensing).n_obs
    template = jax.vmap(lambda k: agent.init(k, n_obs))(seed_keys(seeds))
    mngr = runs.checkpoint_manager(run_dir, cfg.keep_checkpoints)
    try:
        if mngr.latest_step() is None:
            raise runs.RunError(f"{run_dir}: no checkpoint under state/")
        if cfg.eval.select == "best":
            got = runs.restore_fields(mngr, {"params": template, "iteration": jnp.zeros(len(seeds), jnp.int32)},
                                      item="kept")
            params, kept_iteration = got.state["params"], tuple(int(i) for i in got.state["iteration"])
        else:
            got = runs.restore_part(mngr, "params", template)
            params, kept_iteration = got.state, (got.step,) * len(seeds)
    finally:
        mngr.close()
    return RLRun(path=run_dir, cfg=cfg, seeds=seeds, params=params, agent=agent, versions=versions,
                 step=got.step, fallback=tuple(got.errors), kept_iteration=kept_iteration)

