"""How the rule's eps trades probes for safety: a trained run's greedy policy on one suite at several eps.

    python -m jaxtrav.studies.gate_eps --checkpoint checkpoints/RUN [--eps 0.25,0,-0.5,-1] [--suite val]
        [--dynamics nominal] [--per-family 8] [--episodes-per-terrain 3] [--seed 12345] [--veto run|off|on|both]
        [--shield run|on|off] [--shield-line L] [--shield-probe run|nearest|furthest] [--max-decisions N]
        [--val-families all|F,G] [--v-veto-drop run|off|M]
        [--v-veto-rise run|off|M] [--stall run|on|off] [--acting-configs run|all|I,L,U]
        [--veto-reference run|tracks|contact] [--stall-escape run|best|U]
        [--stall-hold run|off|FRACTION] [--json OUT]

eps is the rule's threshold on the gate: probe while the gate is at or above eps and a cell is probeable
(:func:`jaxtrav.agents.qat.decide`); a run trains and is evaluated with its own (``agent.eps``). A lower eps
probes on where the networks see less to gain from it; a higher one drives sooner. Every eps runs on the
terrains, episode key and start configurations of eval.py's comparison with the same ``--suite``,
``--per-family``, ``--episodes-per-terrain``, ``--seed`` and ``--dynamics``, so the run's own eps reproduces
its ``rl`` column; eps is an input of the one compiled rollout. ``--veto`` is the hazard veto after the rule
(:func:`jaxtrav.agents.qat.veto_drives`, at the run's ``terrain.hazard_drop``): ``run`` (the default) as the
run is configured (``agent.hazard_veto``), ``on``, ``off``, or ``both``, every eps with and without it (also an
input of the same compiled rollout). ``--shield on`` acts with the track shield after the veto
(:func:`jaxtrav.agents.qat.shield_drives`: no drive while the nearest two arm cells of a track's column are
unknown; it probes the nearer instead); ``run`` (the default) as the run is configured, ``off`` without it;
``--shield-line`` moves its window to start at that DEM line (the run's ``agent.shield_line`` by default);
``--shield-probe`` has it probe a blind track's nearest or furthest window cell (the run's ``agent.shield_probe``
by default).
``--max-decisions`` evaluates under another time limit than the run's
``env.max_decisions`` (a diagnostic: the networks trained under their own). ``--val-families`` reads val with
these val-only families (``all``: every one of this version, :data:`jaxtrav.config.VAL_ONLY_FAMILIES`) instead
of the run's ``terrain.val_families``, so a run trained before a val-only family existed is read on it; the
default keeps a run's val the one its rule was written for. ``--v-veto-drop`` and ``--v-veto-rise`` act with
the V veto at that drop and rise (m; :meth:`jaxtrav.agents.qat.Agent.choosable`), ``off`` without it that way,
``run`` (the default) as the run is configured (``agent.v_veto_drop``, ``agent.v_veto_rise``). ``--stall`` acts with the
stall rule (:func:`jaxtrav.agents.qat.without_stalled`) ``on``, ``off`` or as the run is configured (``run``,
``agent.stall_speed``). ``--acting-configs``, ``--veto-reference`` and ``--stall-escape`` act with only those
configurations, the vetoes' heights from that plane and a stall driving there
(:func:`jaxtrav.agents.trained.with_acting_flags`). Choose on val, and read test once
for the choice made. Prints a table; the last line is JSON: per eps, the success mean over seeds with its bootstrap
interval, the worst seed, flip-overs plus falls, unsafe moves and needless stops a seed, probes an episode,
each outcome's episodes a seed and the per-family success.
"""
from __future__ import annotations

import argparse
import sys

import jaxtrav

jaxtrav.configure_xla()  # an entry point (python -m): before jax starts, and before mjx prints on import

import jax.numpy as jnp  # noqa: E402

from jaxtrav.config import (STALL_CHOICES, acting_description, add_acting_args, shield_columns_description,  # noqa: E402
                            shield_fast_description,
                            stall_escape_description, stall_hold_description)
from jaxtrav.studies import run_study  # noqa: E402


def eps_policy(agent, drop: float, shield_line: int | None = None, shield_probe: str = "nearest"):
    """A ParamPolicyFn: the greedy rule of ``agent`` with its eps an input, params = {"net": one seed's
    params, "eps": float32 [], "veto": bool []: the hazard veto at ``drop`` m after the rule, "shield": bool
    []: then the track shield (:func:`jaxtrav.agents.qat.shield_drives`) with its window from DEM line
    ``shield_line`` (None: the arm's first line), probing the window cell ``shield_probe`` says}; with
    ``eps == agent.eps``, no veto and no shield it acts as the rule of ``agent.policy()``. The shield's fast
    window and its columns are the agent's (``agent.shield_fast``, ``agent.shield_columns``:
    :func:`jaxtrav.agents.trained.with_acting_flags` sets them). The V veto and the
    stall rule are the agent's own (``agent.v_veto_drop``, ``agent.v_veto_rise``, ``agent.stall_speed``:
    :func:`jaxtrav.agents.trained.with_v_veto_flags` and :func:`~jaxtrav.agents.trained.with_stall_flag` set them)."""
    from jaxtrav.agents.qat import decide, shield_drives, veto_drives
    lay = agent.layout

    def pol(p, obs, state, key):
        q, g, qc, m = agent.heads(p["net"], obs)
        act = decide(agent.choosable(q, obs), g, qc, m, p["eps"])
        act = jnp.where(p["veto"], veto_drives(act, agent.hazard(obs, drop)), act)
        blind, cell = lay.blind_ahead(obs, agent.shield_columns, first_line=shield_line, probe=shield_probe,
                                      fast_speed=agent.shield_fast, fast_columns=agent.shield_fast_columns)
        return jnp.where(p["shield"], shield_drives(act, blind, cell), act)
    return pol


def acting_shield(agent, shield: bool | None, shield_line: int | None,
                  shield_probe: str | None = None) -> tuple[bool, int | None, str, list | None]:
    """(shield on, its window's first line, the window cell it probes, its cells in probe order as lists or
    None when off) a study acts with: ``shield``, ``shield_line`` and ``shield_probe`` where given, else the
    run's (``agent.shield``, ``agent.shield_line``, ``agent.shield_probe``). A window outside the arm or an
    unknown probe fails here (ValueError), not inside the compiled rollout."""
    on = agent.shield if shield is None else bool(shield)
    line = agent.shield_line if shield_line is None else int(shield_line)
    probe = agent.shield_probe if shield_probe is None else shield_probe
    cells = [list(c) for c in agent.layout.shield_cells(agent.shield_columns, first_line=line, probe=probe)]
    return on, line, probe, cells if on else None


def with_val_families(sim, val_families: tuple | None):
    """``sim`` with its val split's val-only families ``val_families`` (None: unchanged); a family this version
    does not know fails here, naming ``terrain.val_families``."""
    import dataclasses
    if val_families is None:
        return sim
    terrain = dataclasses.replace(sim.terrain, val_families=tuple(val_families))
    terrain.validate("terrain")
    return dataclasses.replace(sim, terrain=terrain)


def val_families_arg(text: str | None) -> tuple | None:
    """``--val-families``: None (the run's), ``all`` (every val-only family of this version) or a comma list."""
    from jaxtrav.config import VAL_ONLY_FAMILIES
    if text is None:
        return None
    return VAL_ONLY_FAMILIES if text == "all" else tuple(f.strip() for f in text.split(",") if f.strip())


VETO_CHOICES = {"run": None, "off": (False,), "on": (True,), "both": (False, True)}   # None: the run's own


def sweep(run_dir: str, eps_values, suite: str = "val", per_family: int = 8, episodes_per_terrain: int = 3,
          seed: int = 12345, dynamics: str = "nominal", n_steps: int | None = None, veto: str = "run",
          max_decisions: int | None = None, shield: bool | None = None, shield_line: int | None = None,
          shield_probe: str | None = None, val_families: tuple | None = None, v_veto: str | None = None,
          v_veto_rise: str | None = None, stall: str | None = None, acting_configs: str | None = None,
          veto_reference: str | None = None, stall_escape: str | None = None, shield_fast: str | None = None,
          shield_columns: str | None = None, shield_fast_columns: str | None = None,
          stall_hold: str | None = None) -> dict:
    """{"checkpoint", "suite", "dynamics", "episodes", "seeds", "trained_eps", "veto_drop", "per_eps": [{"eps", "veto",
    "success_rate", "success_ci", "success_worst", "per_seed", "crashes", "unsafe_moves", "needless_stops",
    "probes_per_episode", "outcomes", "per_family"}], "time_limit_s", "shield"}: counts are means over the run's
    seeds; every row acts with the track shield after the veto if ``shield`` (None: as the run does,
    ``agent.track_shield``), its window from DEM line ``shield_line`` (None: the run's ``agent.shield_line``),
    probing the window cell ``shield_probe`` says (None: the run's ``agent.shield_probe``); val
    with the val-only families ``val_families`` (None: the run's ``terrain.val_families``); the V veto as
    ``v_veto`` and ``v_veto_rise`` say (:func:`jaxtrav.agents.trained.with_v_veto_flags`; None: the run's); the
    stall rule as ``stall`` says (:func:`jaxtrav.agents.trained.with_stall_flag`; None: the run's); the acting
    configurations, the vetoes' plane, the stall's escape, the shield's fast window, its columns, the fast
    window's and the escape's hold as ``acting_configs``, ``veto_reference``, ``stall_escape``, ``shield_fast``,
    ``shield_columns``, ``shield_fast_columns`` and ``stall_hold`` say (:func:`jaxtrav.agents.trained.with_acting_flags`;
    None: the run's)."""
    import dataclasses
    from jaxtrav.agents.runner import seed_slice
    from jaxtrav.agents.trained import load_rl, with_acting_flags, with_stall_flag, with_v_veto_flags
    from jaxtrav.baseline.closed_loop import closed_loop_sim
    from jaxtrav.compare.report import across_seeds, episode_draws, log_summary, run_logged
    from jaxtrav.eval.rollout import Rollouts
    from jaxtrav.eval.suite import suite_env
    eps_values = [float(e) for e in eps_values]
    if not eps_values:
        raise ValueError("--eps: give at least one value")
    if veto not in VETO_CHOICES:
        raise ValueError(f"--veto: {veto!r} is not one of {sorted(VETO_CHOICES)}")
    rl = with_acting_flags(with_stall_flag(with_v_veto_flags(load_rl(run_dir), v_veto, v_veto_rise), stall),
                           acting_configs, veto_reference, stall_escape, shield_fast, shield_columns,
                           shield_fast_columns, stall_hold=stall_hold)
    shield, shield_line, shield_probe, shield_cells = acting_shield(rl.agent, shield, shield_line, shield_probe)
    sim = with_val_families(closed_loop_sim(rl.sim), val_families)
    if max_decisions is not None:
        if max_decisions < 1:
            raise ValueError(f"--max-decisions: {max_decisions}; need at least 1")
        sim = dataclasses.replace(sim, env=dataclasses.replace(sim.env, max_decisions=max_decisions))
    env = suite_env(sim, suite, per_family, seed, dynamics=dynamics)
    tids, drawn, k_run = episode_draws(env, episodes_per_terrain, seed)
    drop = float(rl.sim.terrain.hazard_drop)
    rollouts, pol = Rollouts(env), eps_policy(rl.agent, drop, shield_line, shield_probe)
    out = []
    vetoes = VETO_CHOICES[veto] or (rl.agent.veto_drop is not None,)
    for eps, v in [(e, v) for e in eps_values for v in vetoes]:
        per_seed = []
        for i, s in enumerate(rl.seeds):
            lg = run_logged(rollouts, pol, k_run, tids, drawn, n_steps,
                            params={"net": seed_slice(rl.params, i), "eps": jnp.float32(eps), "veto": jnp.bool_(v),
                                    "shield": jnp.bool_(shield)})
            per_seed.append(dict(log_summary(env, lg), seed=s))
        r = across_seeds(per_seed)
        o = r["overall"]
        out.append({"eps": eps, "veto": v, "success_rate": o["success_rate"], "success_ci": o["success_ci"],
                    "success_worst": r["seeds"]["worst"],
                    "per_seed": [p["overall"]["success_rate"] for p in per_seed],
                    "crashes": o["flipovers"] + o["falls"], "unsafe_moves": o["unsafe_moves"],
                    "needless_stops": o["needless_stops"], "probes_per_episode": o["probes_per_episode"],
                    "outcomes": o["outcomes"],
                    "per_family": {f: v["success_rate"] for f, v in r["per_family"].items()}})
    return {"checkpoint": str(run_dir), "suite": suite, "dynamics": dynamics, "episodes": len(tids),
            "seeds": list(rl.seeds), "trained_eps": float(rl.agent.eps), "veto_drop": drop, "per_eps": out,
            "time_limit_s": sim.env.max_decisions * sim.env.decision_dt, "shield": bool(shield),
            "shield_cells": shield_cells, "shield_probe": shield_probe, "v_veto_drop": rl.agent.v_veto_drop,
            "v_veto_rise": rl.agent.v_veto_rise, "stall_speed": rl.agent.stall_speed,
            "stall_current_nm": None if rl.agent.stall_speed is None else rl.cfg.agent.stall_current,
            "acting_configs": list(rl.cfg.agent.acting_configs), "veto_reference": rl.cfg.agent.veto_reference,
            "stall_escape": rl.cfg.agent.stall_escape, "stall_hold": rl.cfg.agent.stall_hold,
            "shield_fast": bool(shield) and rl.cfg.agent.shield_fast,
            "shield_columns": rl.cfg.agent.shield_columns,
            "shield_fast_columns": rl.cfg.agent.shield_fast_columns}


def format_sweep(res: dict) -> str:
    lines = [f"{res['checkpoint']}: {res['suite']} suite, {res['dynamics']} dynamics, {res['episodes']} episodes "
             f"a seed, seeds {res['seeds']}; trained with eps = {res['trained_eps']:g}; counts are a seed's; "
             f"veto: drives stopped at a failed probe or a known cell {res['veto_drop']:g} m below; "
             f"time limit {res['time_limit_s']:g} s" + ("; with the track shield" if res["shield"] else "")
             + shield_fast_description(res.get("shield_fast"))
             + shield_columns_description(res["shield"] and res.get("shield_columns") == "outer",
                                          bool(res.get("shield_fast")) and res.get("shield_fast_columns") == "wide")
             + ("" if res.get("v_veto_drop") is None else f"; V not chosen over a known drop of "
                f"{res['v_veto_drop']:g} m")
             + ("" if res.get("v_veto_rise") is None else f"; V not chosen before a known rise of "
                f"{res['v_veto_rise']:g} m")
             + ("" if res.get("stall_speed") is None else f"; the configuration it is stalled in not chosen "
                f"(speed under {res['stall_speed']:g} of the commanded, a main track over "
                f"{res['stall_current_nm']:g} N m, the arm's cells known)"
                + stall_escape_description(res.get("stall_escape"))
                + stall_hold_description(res.get("stall_hold"), res.get("stall_escape")))
             + acting_description(res.get("acting_configs"), res.get("veto_reference")),
             "| eps | veto | success % [95 % CI] | worst seed | crashes | unsafe moves | needless stops | probes / episode |",
             "|---|---|---|---|---|---|---|---|"]

    def row(r):
        return f"{r['eps']:g} | {'on' if r['veto'] else 'off'}"
    for r in res["per_eps"]:
        lo, hi = r["success_ci"]
        lines.append(f"| {row(r)} | {100 * r['success_rate']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] | "
                     f"{100 * r['success_worst']:.1f} | {r['crashes']:.1f} | {r['unsafe_moves']:.1f} | "
                     f"{r['needless_stops']:.1f} | {r['probes_per_episode']:.2f} |")
    fams = list(res["per_eps"][0]["per_family"])
    lines += ["", "| eps | veto | " + " | ".join(fams) + " |", "|---" * (len(fams) + 2) + "|"]
    for r in res["per_eps"]:
        lines.append(f"| {row(r)} | " + " | ".join(f"{100 * r['per_family'][f]:.0f}" for f in fams) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--eps", default="0.25,0,-0.5,-1", help="comma-separated eps values")
    p.add_argument("--suite", default="val", choices=["train", "val", "test"])
    p.add_argument("--dynamics", default="nominal", choices=["nominal", "shifted"])
    p.add_argument("--per-family", type=int, default=8)
    p.add_argument("--episodes-per-terrain", type=int, default=3)
    p.add_argument("--seed", type=int, default=12345, help="terrain suite and episode key (eval.py's default)")
    p.add_argument("--veto", default="run", choices=sorted(VETO_CHOICES),
                   help="the hazard veto after the rule: run (as the run is configured), off, on, or both "
                        "(every eps with and without)")
    p.add_argument("--max-decisions", type=int, default=None,
                   help="evaluate under this time limit (decisions) instead of the run's env.max_decisions")
    p.add_argument("--shield", default="run", choices=["run", "on", "off"],
                   help="the track shield after the veto (no drive while the ground right ahead of a track, the "
                        "nearest two arm cells of its column, is unknown; probe it instead): run (as the run is "
                        "configured, agent.track_shield), on or off")
    p.add_argument("--shield-line", type=int, default=None,
                   help="the shield window's first DEM line (1-based, inside the arm's reach; default: the run's "
                        "agent.shield_line, else the arm's first line)")
    p.add_argument("--shield-probe", default="run", choices=["run", "nearest", "furthest"],
                   help="which window cell of a blind track the shield probes: run (the run's agent.shield_probe), "
                        "nearest or furthest")
    p.add_argument("--val-families", default=None,
                   help="the val-only families of --suite val, comma-separated, or 'all' (every one of this "
                        "version); default: the run's terrain.val_families")
    p.add_argument("--v-veto-drop", default="run",
                   help="the V veto (no drive in V while a known cell ahead lies this many m below the tracks): "
                        "run (the run's agent.v_veto_drop), off, or a drop in m")
    p.add_argument("--v-veto-rise", default="run",
                   help="the V veto's rise (no drive in V while a known cell ahead lies this many m above the "
                        "tracks): run (the run's agent.v_veto_rise), off, or a rise in m")
    p.add_argument("--stall", default="run", choices=STALL_CHOICES,
                   help="the stall rule (the configuration the robot is stalled in is not chosen, on sensed "
                        "ground): run (the run's agent.stall_speed), on or off")
    add_acting_args(p)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    val_families = val_families_arg(args.val_families)
    try:
        eps = [float(e) for e in args.eps.split(",") if e.strip()]
    except ValueError:
        print(f"error: --eps {args.eps!r}: comma-separated numbers expected", file=sys.stderr)
        return 2
    jaxtrav.enable_compilation_cache()
    return run_study(lambda: sweep(args.checkpoint, eps, args.suite, args.per_family, args.episodes_per_terrain,
                                   args.seed, args.dynamics, veto=args.veto, max_decisions=args.max_decisions,
                                   shield={"run": None, "on": True, "off": False}[args.shield],
                                   shield_line=args.shield_line,
                                   shield_probe=None if args.shield_probe == "run" else args.shield_probe,
                                   val_families=val_families, v_veto=args.v_veto_drop,
                                   v_veto_rise=args.v_veto_rise, stall=args.stall,
                                   acting_configs=args.acting_configs, veto_reference=args.veto_reference,
                                   stall_escape=args.stall_escape, shield_fast=args.shield_fast,
                                   shield_columns=args.shield_columns,
                                   shield_fast_columns=args.shield_fast_columns, stall_hold=args.stall_hold),
                     args.json, format_sweep)


if __name__ == "__main__":
    sys.exit(main())
