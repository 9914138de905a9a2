"""``python -m jaxtrav.bench seeds``: a learner over several seeds, on val and on the test suite.

    python -m jaxtrav.bench seeds [--config configs/quick.yaml] [--seeds 0,1,2,3,4] [--set key=value ...]
                                  [--run NAME | --checkpoint checkpoints/RUN [--from-json EVAL.json]]
                                  [--tree-checkpoint DIR] [--oracle-checkpoint DIR] [--episodes-per-terrain 3]
                                  [--json OUT.json]

Trains every seed of the config at once (vmapped; the run's own ``eval.json`` is its val evaluation), or
with ``--checkpoint`` takes a finished run, then evaluates each seed, the tree baseline and the fixed
configurations on the test suite with one episode key (:func:`jaxtrav.compare.report.compare`). Prints a
per-seed and per-family table and, last, one JSON line: ``seeds``, ``success_mean``, ``success_worst``,
``success_ci`` (test, pooled over seeds, 95 % bootstrap), ``unsafe_moves_max``, ``crashes_max`` (flip-overs +
falls of the worst seed), ``probes_per_episode_min`` (the least-probing seed, on the families with hidden
ground), ``beats_tree_every_family`` (every seed at least the tree's success on every family),
``oracle_success`` (the oracle upper bound's test success with ``--oracle-checkpoint``, an RL run trained
with ``sim.sensing.oracle``; else null), ``train_s_per_seed`` and the val numbers.
Selection belongs to the val columns; the test columns are the report.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HIDDEN_GROUND = ("foil_flat", "foil_step_down", "foil_pit", "foil_ramp", "foil_step_up", "foil_hole", "foil_notch",
                 "foil_shelf", "foil_long_flat", "foil_long_step_down", "foil_long_pit")


def summary(results: dict, val: dict | None, train_s_per_seed: float | None) -> dict:
    """The JSON line from a :func:`jaxtrav.compare.report.compare` result (test) and the run's val eval."""
    ms = results["methods"]
    rl = ms["rl"]
    per_seed = rl["per_seed"]
    fams = results["setup"]["families"]
    tree = ms.get("tree", {})
    hidden = [f for f in fams if f in HIDDEN_GROUND]
    beats = None
    if tree.get("status") == "ok":
        beats = all(r["per_family"][f]["success_rate"] >= tree["per_family"][f]["success_rate"] - 1e-9
                    for r in per_seed for f in fams)

    def probes_hidden(r):
        eps = [r["per_family"][f] for f in hidden if f in r["per_family"]]
        n = sum(e["episodes"] for e in eps)
        return sum(e["probes_per_episode"] * e["episodes"] for e in eps) / n if n else None
    overall = [r["overall"] for r in per_seed]
    out = {"seeds": [r["seed"] for r in per_seed], "suite": results["setup"]["suite"],
           "episodes_per_seed": overall[0]["episodes"],
           "success_per_seed": [o["success_rate"] for o in overall],
           "success_mean": float(np.mean([o["success_rate"] for o in overall])),
           "success_worst": float(min(o["success_rate"] for o in overall)),
           "success_ci": rl["overall"]["success_ci"], "success_iqm": rl["seeds"]["iqm"],
           "success_iqm_ci": rl["seeds"]["iqm_ci"],
           "unsafe_moves_max": int(max(o["unsafe_moves"] for o in overall)),
           "crashes_max": int(max(o["flipovers"] + o["falls"] for o in overall)),
           "probes_per_episode_min": min((p for p in map(probes_hidden, per_seed) if p is not None), default=None),
           "beats_tree_every_family": beats,
           "tree_success": tree.get("overall", {}).get("success_rate"),
           "oracle_success": (ms["oracle"]["overall"]["success_rate"]
                              if ms.get("oracle", {}).get("status") == "ok" else None),
           "train_s_per_seed": train_s_per_seed}
    if val is not None:
        out["val_success_per_seed"] = [r["overall"]["success_rate"] for r in val["per_seed"]]
        out["val_success_mean"] = val["success_rate"]
        out["val_success_worst"] = val.get("success_rate_worst")
    return out


def table(results: dict) -> str:
    """Success % per family (rows) for every seed, the tree and the best fixed configuration (columns)."""
    ms = results["methods"]
    per_seed = ms["rl"]["per_seed"]
    fams = results["setup"]["families"]
    fixed = [c for c in ("I", "V", "L", "U") if ms.get(c, {}).get("status") == "ok"]
    head = [f"seed {r['seed']}" for r in per_seed] + (["tree"] if ms.get("tree", {}).get("status") == "ok" else [])
    head += ["best fixed"] if fixed else []
    lines = ["| family | " + " | ".join(head) + " |", "|---|" + "---|" * len(head)]
    for f in fams + ["overall"]:
        get = (lambda r: r["overall"]) if f == "overall" else (lambda r: r["per_family"][f])
        cells = [f"{100 * get(r)['success_rate']:.0f}" for r in per_seed]
        if "tree" in head:
            cells.append(f"{100 * get(ms['tree'])['success_rate']:.0f}")
        if fixed:
            best = max(fixed, key=lambda c: get(ms[c])["success_rate"])
            cells.append(f"{100 * get(ms[best])['success_rate']:.0f} ({best})")
        lines.append(f"| {f} | " + " | ".join(cells) + " |")
    for k, label in (("unsafe_moves", "unsafe moves"), ("probes_per_episode", "probes / episode")):
        cells = [f"{r['overall'][k]:.4g}" for r in per_seed]
        if "tree" in head:
            cells.append(f"{ms['tree']['overall'][k]:.4g}")
        if fixed:
            cells.append("")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    crashes = [f"{r['overall']['flipovers'] + r['overall']['falls']:.0f}" for r in per_seed]
    lines.append("| flip-overs + falls | " + " | ".join(crashes + [""] * (len(head) - len(crashes))) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    import jaxtrav
    from jaxtrav.config import ConfigError, load
    p = argparse.ArgumentParser(prog="python -m jaxtrav.bench seeds", description=__doc__.split("\n")[0])
    p.add_argument("--config", default="configs/quick.yaml")
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument("--run", default=None, help="run name (default: <config's run>_seeds)")
    p.add_argument("--checkpoint", default=None, help="evaluate this finished run instead of training")
    p.add_argument("--from-json", default=None, metavar="EVAL.json[.gz]",
                   help="with --checkpoint: take the test results from this `eval.py --json` output of that "
                        "run (.json or .json.gz; same suite and episodes) instead of evaluating again")
    p.add_argument("--tree-checkpoint", default="checkpoints/tree_baseline")
    p.add_argument("--oracle-checkpoint", default=None, metavar="DIR",
                   help="an RL run trained with --set sim.sensing.oracle=true: the oracle upper bound")
    p.add_argument("--episodes-per-terrain", type=int, default=3)
    p.add_argument("--per-family", type=int, default=8)
    p.add_argument("--json", default=None)
    p.add_argument("--markdown", default=None, metavar="OUT.md",
                   help="write the per-seed table and the comparison's tables (what docs/ pastes) to this file")
    args = p.parse_args(argv)
    jaxtrav.enable_compilation_cache()
    from jaxtrav.agents.runner import RLConfig, train
    from jaxtrav.runs import RunError
    from jaxtrav.compare import report
    if args.checkpoint is None:
        try:
            seeds = tuple(int(s) for s in args.seeds.split(",") if s.strip())
            cfg = load(RLConfig, args.config, args.set)
        except (ConfigError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        run = args.run or f"{cfg.run}_seeds"
        out = Path("checkpoints") / run
        try:
            train(load(RLConfig, args.config, args.set + [f"run={run}"]), out, seeds=seeds,
                  log=lambda m: print(m, file=sys.stderr), progress=False)
        except RunError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    else:
        out = Path(args.checkpoint)
    ev_path = out / "eval.json"
    ev = json.loads(ev_path.read_text()) if ev_path.exists() else {}
    n = len(ev.get("seeds", [])) or None
    rc = report.ReportConfig(checkpoint=str(out), tree_checkpoint=args.tree_checkpoint,
                             oracle_checkpoint=args.oracle_checkpoint, suite="test",
                             per_family=args.per_family, episodes_per_terrain=args.episodes_per_terrain,
                             offline=False, render=False, rl_ablations=False)
    if args.from_json:
        try:
            results = report.read_results(args.from_json)
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if results["setup"].get("checkpoint") != str(out) or results["setup"].get("suite") != "test":
            print(f"error: {args.from_json} is not the test-suite comparison of {out}", file=sys.stderr)
            return 2
    else:
        results, _ = report.compare(rc, log=lambda m: print(m, file=sys.stderr))
    res = summary(results, ev.get("eval"), ev["train_time_s"] / n if n else None)
    print(f"{out}: test suite, {res['episodes_per_seed']} episodes a seed\n")
    print(table(results))
    print()
    if args.markdown:
        Path(args.markdown).write_text(table(results) + "\n\n" + report.tables(results))
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": res, "results": results}, indent=1,
                                              default=report._json_default))
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    import jaxtrav
    jaxtrav.configure_xla()  # before jax starts its backend
    sys.exit(main())
