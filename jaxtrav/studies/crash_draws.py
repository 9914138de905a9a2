"""Where a trained run crashes: every flip-over or fall of its greedy policy on one suite, with the episode's
dynamics draw and the decisions that led to it.

    python -m jaxtrav.studies.crash_draws --checkpoint checkpoints/RUN [--suite val] [--dynamics shifted]
        [--per-family 8] [--episodes-per-terrain 3] [--seed 12345] [--shield run|on|off] [--shield-line L]
        [--shield-probe run|nearest|furthest] [--val-families all|F,G] [--v-veto-drop run|off|M]
        [--v-veto-rise run|off|M] [--stall run|on|off] [--acting-configs run|all|I,L,U]
        [--veto-reference run|tracks|contact] [--stall-escape run|best|U]
        [--stall-hold run|off|FRACTION] [--last 8]
        [--json OUT]

The episodes are ``gate_eps``'s (eval.py's terrains, episode key and start configurations for the same
``--suite``, ``--per-family``, ``--episodes-per-terrain``, ``--seed`` and ``--dynamics``), the policy is the run's
greedy rule at its own eps with the veto as the run is configured and the track shield as ``--shield``,
``--shield-line`` and ``--shield-probe`` say and the V veto as ``--v-veto-drop`` and ``--v-veto-rise`` say, on val with
``--val-families`` (``gate_eps``'s meanings). A crash is
an episode that flips over or falls (one that does both
counts once here; ``gate_eps``'s ``crashes`` adds flip-overs and falls). For each: the seed, family, terrain,
decisions, whether the robot stood (STOP or a probe's halt) at the crash, its last ``--last`` actions by name and
its draw (the operator's speed, the servo delay, friction, servo torque and gain, track strength, masses, laser
noise and dropout, the share of reflective ground that returns). Prints one line a crash, then the mean of every
drawn value over the crash episodes beside its mean over all episodes; the last line is JSON: ``crashes`` (the
per-crash records), ``draws_mean_all``, ``draws_mean_crashes``, ``halted``, ``by_family``.
"""
from __future__ import annotations

import argparse
import sys

import jaxtrav

jaxtrav.configure_xla()  # an entry point (python -m): before jax starts, and before mjx prints on import

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxtrav.config import STALL_CHOICES, add_acting_args  # noqa: E402
from jaxtrav.studies import run_study  # noqa: E402


# The drawn values reported, each read from an episode's Dynamics (jaxtrav.env.dynamics).
DRAWS = (("speed", lambda d: d.speed), ("delay_steps", lambda d: d.delay_steps),
         ("friction", lambda d: d.model.friction), ("servo_torque", lambda d: d.servo_torque),
         ("servo_gain", lambda d: d.model.servo_gain), ("roller", lambda d: d.model.roller),
         ("body_mass", lambda d: d.model.body_mass), ("flipper_mass", lambda d: d.model.flipper_mass),
         ("com_x", lambda d: d.model.com[..., 0]), ("laser_noise", lambda d: d.laser.noise),
         ("laser_dropout", lambda d: d.laser.dropout), ("reflect_return", lambda d: d.laser.reflect_return))


def _record(state, action, next_state) -> dict:
    """Per-step record for the rollout: the action and the episode's drawn values ([B] each)."""
    dyn = state.pipeline_state.dyn
    return dict({name: get(dyn) for name, get in DRAWS}, action=action)


def crashes(run_dir: str, suite: str = "val", dynamics: str = "shifted", per_family: int = 8,
            episodes_per_terrain: int = 3, seed: int = 12345, shield: bool | None = None,
            shield_line: int | None = None, last: int = 8, n_steps: int | None = None,
            shield_probe: str | None = None, val_families: tuple | None = None, v_veto: str | None = None,
            v_veto_rise: str | None = None, stall: str | None = None, acting_configs: str | None = None,
            veto_reference: str | None = None, stall_escape: str | None = None,
            shield_fast: str | None = None, shield_columns: str | None = None,
            shield_fast_columns: str | None = None, stall_hold: str | None = None) -> dict:
    """The module docstring's JSON, as a dict (``n_steps``: decisions a rollout, default the time limit's)."""
    from jaxtrav.agents.runner import seed_slice
    from jaxtrav.agents.trained import load_rl, with_acting_flags, with_stall_flag, with_v_veto_flags
    from jaxtrav.baseline.closed_loop import closed_loop_sim
    from jaxtrav.compare.report import episode_draws
    from jaxtrav.env.traverse import FIRST_PROBE, STOP
    from jaxtrav.eval.rollout import Rollouts
    from jaxtrav.eval.suite import suite_env
    from jaxtrav.studies.gate_eps import acting_shield, eps_policy, with_val_families
    from jaxtrav.config import CONFIG_NAMES
    if last < 1:
        raise ValueError(f"--last: {last}; need at least 1")
    rl = with_acting_flags(with_stall_flag(with_v_veto_flags(load_rl(run_dir), v_veto, v_veto_rise), stall),
                           acting_configs, veto_reference, stall_escape, shield_fast, shield_columns,
                           shield_fast_columns, stall_hold=stall_hold)
    shield, shield_line, shield_probe, shield_cells = acting_shield(rl.agent, shield, shield_line, shield_probe)
    lay = rl.agent.layout
    env = suite_env(with_val_families(closed_loop_sim(rl.sim), val_families), suite, per_family, seed,
                    dynamics=dynamics)
    tids, drawn, k_run = episode_draws(env, episodes_per_terrain, seed)
    fams = np.asarray(env.bank.families)[np.asarray(env.bank.family_id)[tids]]
    names = [f"drive_{c}" for c in CONFIG_NAMES] + ["STOP"] + [f"probe_{c}" for c in lay.cell_names()]
    pol = eps_policy(rl.agent, float(rl.sim.terrain.hazard_drop), shield_line, shield_probe)
    rollouts = Rollouts(env)
    out, draws = [], None
    for i, s in enumerate(rl.seeds):
        params = {"net": seed_slice(rl.params, i), "eps": jnp.float32(rl.agent.eps),
                  "veto": jnp.bool_(rl.agent.veto_drop is not None), "shield": jnp.bool_(shield)}
        m, alive = rollouts.run(pol, k_run, tids, drawn, n_steps, params=params, record=_record)
        if draws is None:    # the same episodes for every seed: the draws are the first step's
            draws = {name: np.asarray(m[name][0], np.float64) for name, _ in DRAWS}
        crashed = ((m["flipped"] + m["fell"]) * alive).sum(0) > 0
        for b in np.nonzero(crashed)[0]:
            t_end = int(alive[:, b].sum())
            acts = m["action"][max(0, t_end - last):t_end, b].tolist()
            out.append({"seed": int(s), "slot": int(b), "terrain": int(tids[b]), "family": str(fams[b]),
                        "decisions": t_end, "flipped": bool((m["flipped"][:, b] * alive[:, b]).sum() > 0),
                        "fell": bool((m["fell"][:, b] * alive[:, b]).sum() > 0),
                        "halted": bool(acts[-1] == STOP or acts[-1] >= FIRST_PROBE),
                        "last_actions": [names[a] for a in acts],
                        "draw": {k: round(float(v[b]), 4) for k, v in draws.items()}})
    mean_crash = ({k: float(np.mean([c["draw"][k] for c in out])) for k in draws} if out else None)
    by_family: dict = {}
    for c in out:
        by_family[c["family"]] = by_family.get(c["family"], 0) + 1
    return {"checkpoint": str(run_dir), "suite": suite, "dynamics": dynamics, "episodes": len(tids),
            "timestep": float(env.cfg.physics.timestep), "seeds": list(rl.seeds), "shield": shield,
            "shield_cells": shield_cells, "shield_probe": shield_probe, "v_veto_drop": rl.agent.v_veto_drop,
            "v_veto_rise": rl.agent.v_veto_rise, "stall_speed": rl.agent.stall_speed,
            "acting_configs": list(rl.cfg.agent.acting_configs), "veto_reference": rl.cfg.agent.veto_reference,
            "stall_escape": rl.cfg.agent.stall_escape, "stall_hold": rl.cfg.agent.stall_hold,
            "shield_fast": bool(shield) and rl.cfg.agent.shield_fast,
            "shield_columns": rl.cfg.agent.shield_columns,
            "shield_fast_columns": rl.cfg.agent.shield_fast_columns,
            "crashes": out, "halted": sum(c["halted"] for c in out), "by_family": by_family,
            "draws_mean_all": {k: float(v.mean()) for k, v in draws.items()}, "draws_mean_crashes": mean_crash}


def format_crashes(res: dict) -> str:
    keys = list(res["draws_mean_all"])
    lines = [f"{res['checkpoint']}: {res['suite']} suite, {res['dynamics']} dynamics, {res['episodes']} episodes a "
             f"seed at a {res['timestep']:g} s physics step (delay_steps count its steps), seeds {res['seeds']}: "
             f"{len(res['crashes'])} crash episodes, {res['halted']} of them while the robot stood (STOP or a "
             f"probe's halt); by family {res['by_family']}"]
    for c in res["crashes"]:
        d = " ".join(f"{k}={c['draw'][k]:g}" for k in keys)
        lines.append(f"seed {c['seed']} slot {c['slot']} {c['family']} ({'flipped' if c['flipped'] else ''}"
                     f"{'+' if c['flipped'] and c['fell'] else ''}{'fell' if c['fell'] else ''}) after "
                     f"{c['decisions']} decisions, last {', '.join(c['last_actions'])}; {d}")
    lines.append("| drawn value | mean, all episodes | mean, crash episodes |")
    lines.append("|---|---|---|")
    for k in keys:
        mc = res["draws_mean_crashes"]
        lines.append(f"| {k} | {res['draws_mean_all'][k]:.4g} | {'' if mc is None else f'{mc[k]:.4g}'} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--suite", default="val", choices=["train", "val", "test"])
    p.add_argument("--dynamics", default="shifted", choices=["nominal", "shifted"])
    p.add_argument("--per-family", type=int, default=8)
    p.add_argument("--episodes-per-terrain", type=int, default=3)
    p.add_argument("--seed", type=int, default=12345, help="terrain suite and episode key (eval.py's default)")
    p.add_argument("--shield", default="run", choices=["run", "on", "off"],
                   help="the track shield after the veto: as the run is configured (agent.track_shield), on or off")
    p.add_argument("--shield-line", type=int, default=None,
                   help="the shield window's first DEM line (default: the run's agent.shield_line)")
    p.add_argument("--shield-probe", default="run", choices=["run", "nearest", "furthest"],
                   help="which window cell of a blind track the shield probes (default: the run's)")
    p.add_argument("--val-families", default=None,
                   help="val's val-only families, comma-separated, or 'all' (default: the run's)")
    p.add_argument("--v-veto-drop", default="run",
                   help="the V veto's drop: run (the run's agent.v_veto_drop), off, or a drop in m")
    p.add_argument("--v-veto-rise", default="run",
                   help="the V veto's rise: run (the run's agent.v_veto_rise), off, or a rise in m")
    p.add_argument("--stall", default="run", choices=STALL_CHOICES,
                   help="the stall rule: run (the run's agent.stall_speed), on or off")
    p.add_argument("--last", type=int, default=8, help="how many of the last decisions to list")
    add_acting_args(p)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    from jaxtrav.studies.gate_eps import val_families_arg
    jaxtrav.enable_compilation_cache()
    return run_study(lambda: crashes(args.checkpoint, args.suite, args.dynamics, args.per_family,
                                     args.episodes_per_terrain, args.seed,
                                     {"run": None, "on": True, "off": False}[args.shield], args.shield_line,
                                     args.last, shield_probe=None if args.shield_probe == "run" else args.shield_probe,
                                     val_families=val_families_arg(args.val_families),
                                     v_veto=args.v_veto_drop, v_veto_rise=args.v_veto_rise, stall=args.stall,
                                     acting_configs=args.acting_configs, veto_reference=args.veto_reference,
                                     stall_escape=args.stall_escape, shield_fast=args.shield_fast,
                                     shield_columns=args.shield_columns,
                                     shield_fast_columns=args.shield_fast_columns,
                                     stall_hold=args.stall_hold),
                     args.json, format_crashes)


if __name__ == "__main__":
    sys.exit(main())
