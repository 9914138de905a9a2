"""What the time limit leaves for probing: scripted probers, from one that is safe by construction to one
probe per 0.2 m, on eval.py's terrains, episode key, start configurations and time limit.

    python -m jaxtrav.studies.probe_budget [--config configs/quick.yaml | --checkpoint checkpoints/RUN]
        [--suite val] [--dynamics nominal] [--per-family 8] [--episodes-per-terrain 3] [--seed 12345]
        [--set key=value ...] [--json OUT]

The probers (:mod:`jaxtrav.baseline.scripted`; each STOPs at a failed probe or a known drop, else drives I):

  every     probes every arm cell before it drives: it never drives while an arm cell is unknown, so it
            makes no unsafe move by construction (the env's unsafe move is a drive while a hazardous arm
            cell is unknown). What such safety costs in time on harmless patches.
  tracks    probes every arm cell of the two columns beside the centre line, under the tracks (0-based 1 and
            3 of 5), and no other: it may drive while a cell of the map's edge columns or of the centre line is unknown.
  centre    probes every arm cell of the centre column, and no other.
  pairs     keeps one of the two nearest arm cells of each of those two columns known (the track shield,
            :func:`jaxtrav.baseline.scripted.shielded_prober`): one probe a track per 0.2 m of hidden ground.
  scripted  eval.py's hand-written prober (the centre cells of the first two arm lines).

A learned gate that tells a hazard from its harmless twin only by probing is bounded by what these pay: if
``every`` times out on a harmless patch, no policy both makes no unsafe move there and crosses it in time
without knowing more than the probes tell. The sim (terrains, sensing, time limit) is the config's ``sim``
(default: the quick config, what ``python train.py`` trains) or a run's own (``--checkpoint``), with the
default reward scales as every closed-loop comparison uses. Prints a table; the last line is JSON: per
prober, the success with its bootstrap interval, flip-overs plus falls, unsafe moves, timeouts on passable
ground (needless stops), probes an episode, each outcome's episodes and the per-family success with
intervals, probes and the time to the goal.
"""
from __future__ import annotations

import argparse
import sys

import jaxtrav

jaxtrav.configure_xla()  # an entry point (python -m): before jax starts, and before mjx prints on import

from jaxtrav.studies import config_or_run_sim, run_study  # noqa: E402

# name -> (its kind in jaxtrav.baseline.scripted.hand_written, the 0-based DEM columns it probes given the
# layout, or None: the centre cells of the first two arm lines)
PROBERS = {"every": ("columns", lambda lay: tuple(range(lay.cols))),
           "tracks": ("columns", lambda lay: lay.track_columns),
           "centre": ("columns", lambda lay: (lay.cols // 2,)),
           "pairs": ("pairs", lambda lay: lay.track_columns),
           "scripted": ("scripted", None)}


def measure(sim, suite: str = "val", per_family: int = 8, episodes_per_terrain: int = 3, seed: int = 12345,
            dynamics: str = "nominal", probers=tuple(PROBERS), n_steps: int | None = None, source: str = "") -> dict:
    """{"source", "suite", "dynamics", "episodes", "time_limit_s", "probe_time_s", "probers": {name: {"columns",
    "success_rate", "success_ci", "crashes", "unsafe_moves", "needless_stops", "probes_per_episode",
    "outcomes", "per_family": {family: {"success_rate", "success_ci", "probes_per_episode", "unsafe_moves",
    "needless_stops", "time_to_traverse_s"}}}}}: counts are over the suite's episodes; time_to_traverse_s is
    the mean time (s) to the goal of the family's crossed episodes (None if none crossed)."""
    from jaxtrav.baseline.closed_loop import closed_loop_sim
    from jaxtrav.baseline.scripted import COLUMNS, PAIRS, SCRIPTED, hand_written, prober_params
    from jaxtrav.compare.report import episode_draws, log_summary, run_logged
    from jaxtrav.eval.rollout import Rollouts
    from jaxtrav.eval.suite import suite_env
    from jaxtrav.sensing.observation import ObsSpec
    unknown = [p for p in probers if p not in PROBERS]
    if unknown or not probers:
        raise ValueError(f"--probers: {unknown or 'none'}; choose among {sorted(PROBERS)}")
    sim = closed_loop_sim(sim)
    s = sim.sensing
    env = suite_env(sim, suite, per_family, seed, dynamics=dynamics)
    tids, drawn, k_run = episode_draws(env, episodes_per_terrain, seed)
    drop = float(sim.terrain.hazard_drop)
    rollouts, policy, lay = Rollouts(env), hand_written(s, drop), ObsSpec.of(s)    # one compilation for all
    out = {}
    kinds = {"columns": COLUMNS, "pairs": PAIRS, "scripted": SCRIPTED}
    for name in probers:
        kind, columns = PROBERS[name]
        cols = None if columns is None else columns(lay)
        params = prober_params(s, kinds[kind], cols if kind == "columns" else None)
        lg = run_logged(rollouts, policy, k_run, tids, drawn, n_steps, params=params)
        r = log_summary(env, lg)
        o = r["overall"]
        out[name] = {"columns": None if cols is None else list(cols),
                     "success_rate": o["success_rate"], "success_ci": o["success_ci"],
                     "crashes": o["flipovers"] + o["falls"], "unsafe_moves": o["unsafe_moves"],
                     "needless_stops": o["needless_stops"], "probes_per_episode": o["probes_per_episode"],
                     "outcomes": o["outcomes"],
                     "per_family": {f: {k: v[k] for k in ("success_rate", "success_ci", "probes_per_episode",
                                                          "unsafe_moves", "needless_stops", "time_to_traverse_s")}
                                    for f, v in r["per_family"].items()}}
    return {"source": source, "suite": suite, "dynamics": dynamics, "episodes": len(tids),
            "time_limit_s": sim.env.max_decisions * sim.env.decision_dt, "probe_time_s": s.probe_time,
            "probers": out}


def format_budget(res: dict) -> str:
    lines = [f"{res['source']}: {res['suite']} suite, {res['dynamics']} dynamics, {res['episodes']} episodes; "
             f"time limit {res['time_limit_s']:g} s, a probe holds the robot {res['probe_time_s']:g} s",
             "| prober | success % [95 % CI] | crashes | unsafe moves | timeouts on passable ground | probes / episode |",
             "|---|---|---|---|---|---|"]
    for name, r in res["probers"].items():
        lo, hi = r["success_ci"]
        lines.append(f"| {name} | {100 * r['success_rate']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] | "
                     f"{r['crashes']:g} | {r['unsafe_moves']:g} | {r['needless_stops']:g} | "
                     f"{r['probes_per_episode']:.2f} |")
    names = list(res["probers"])
    fams = list(res["probers"][names[0]]["per_family"])
    lines += ["", "success % [95 % CI] (probes an episode; mean s to the goal where crossed) per family:", "",
              "| family | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for f in fams:
        cells = []
        for n in names:
            v = res["probers"][n]["per_family"][f]
            lo, hi = v["success_ci"]
            t = v["time_to_traverse_s"]
            cells.append(f"{100 * v['success_rate']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}] "
                         f"({v['probes_per_episode']:.1f}" + ("" if t is None else f"; {t:.0f} s") + ")")
        lines.append(f"| {f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    src = p.add_mutually_exclusive_group()
    src.add_argument("--config", default="configs/quick.yaml", help="an rl config; its sim is used")
    src.add_argument("--checkpoint", default=None, help="a run directory; its saved sim is used")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a --config key")
    p.add_argument("--probers", default=",".join(PROBERS), help=f"comma-separated, among {', '.join(PROBERS)}")
    p.add_argument("--suite", default="val", choices=["train", "val", "test"])
    p.add_argument("--dynamics", default="nominal", choices=["nominal", "shifted"])
    p.add_argument("--per-family", type=int, default=8)
    p.add_argument("--episodes-per-terrain", type=int, default=3)
    p.add_argument("--seed", type=int, default=12345, help="terrain suite and episode key (eval.py's default)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    probers = tuple(x.strip() for x in args.probers.split(",") if x.strip())
    jaxtrav.enable_compilation_cache()

    def study():
        sim, source = config_or_run_sim(args.config, args.checkpoint, args.set)
        return measure(sim, args.suite, args.per_family, args.episodes_per_terrain, args.seed, args.dynamics,
                       probers, source=source)
    return run_study(study, args.json, format_budget)


if __name__ == "__main__":
    sys.exit(main())
