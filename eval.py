"""Evaluation front.

    python eval.py --checkpoint checkpoints/RUN [--baseline tree] [--tree-checkpoint checkpoints/tree_baseline]
                   [--suite test|val|train] [--per-family N] [--episodes-per-terrain K] [--terrain FILE.npz ...]
                   [--random-probe] [--no-video] [--episode-seed S] [--decisions N] [--dynamics nominal|shifted]
                   [--hazard-veto on|off] [--v-veto-drop M|off|run] [--v-veto-rise M|off|run]
                   [--json OUT.json] [--report DIR]
        the RL run against the tree baseline, its ablations and the fixed configurations, closed loop and
        offline; --report writes report.md with figures and GIFs (jaxtrav/compare/report.py)
    python eval.py --baseline tree [--checkpoint checkpoints/tree_baseline] [--suite test|val|train] [--per-family N]
                   [--episodes-per-terrain K] [--terrain FILE.npz ...] [--random-probe] [--json OUT.json]
    python eval.py --baseline tree --offline [--checkpoint checkpoints/tree_baseline] --json OUT.json
    python eval.py behaviour [--config FILE] [--set key=value ...] [--json OUT.json]
    python eval.py export --checkpoint checkpoints/RUN_student --out DIR
        policy.onnx, policy.npz and policy.json of a distilled student (jaxtrav/distill/export.py)
    python eval.py distill --checkpoint checkpoints/RUN_student [--seed S] [--episodes-per-terrain K]
        the student and its teacher side by side on the held-out suite

The test suite (``--suite test``, the default here) is the held-out one: training runs, sweeps and every
selection evaluate on ``val``; report test once, for the choices made on val. ``--terrain F.npz`` adds user
terrains (``--per-family 0``: only them); their hazards and passability come from the file or, where it
has none, from the geometric rule of ``jaxtrav.terrain.safety``, and the report gives per file and method
the episode outcomes (goal, safe stop, fell, flipped, timeout, ...), unsafe moves and probes.
"""
import argparse
import dataclasses
import json
import sys
from pathlib import Path

import jaxtrav

jaxtrav.configure_xla()  # the XLA CPU flag against the scheduler hang, before jax starts

from jaxtrav.config import STALL_CHOICES, ConfigError, DemoConfig, add_acting_args, load  # noqa: E402


def behaviour(argv) -> int:
    p = argparse.ArgumentParser(prog="eval.py behaviour", description="fixed configurations on every terrain family")
    p.add_argument("--config", default="configs/demo.yaml")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    try:
        cfg = load(DemoConfig, args.config, args.set)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    jaxtrav.enable_compilation_cache()
    from jaxtrav.eval.behaviour import run_and_print
    return run_and_print(cfg, args.json)


def closed_loop(args) -> int:
    """The tree baseline (Q_EX probing) and every fixed configuration on the terrain suite, side by side."""
    import time

    import jax
    import jax.numpy as jnp

    from jaxtrav.baseline.closed_loop import (
        closed_loop_sim,
        load_tree_baseline,
        tree_policy,
    )
    from jaxtrav.config import CONFIG_NAMES
    from jaxtrav.env.traverse import TraverseEnv
    from jaxtrav.eval.rollout import fixed_config_policy
    from jaxtrav.eval.suite import (
        evaluate_policy,
        format_table,
        suite_bank,
        terrain_layout,
    )
    from jaxtrav.terrain import TerrainFileError
    try:
        model, cfg = load_tree_baseline(args.checkpoint)
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    sim = closed_loop_sim(cfg.sim).under("nominal")
    try:
        bank = suite_bank(sim, args.suite, args.per_family, args.seed, files=args.terrain)
    except (TerrainFileError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    jaxtrav.enable_compilation_cache()
    # The physics, sensing and env settings the baseline was trained with (the checkpoint's config.json).
    env = TraverseEnv(sim, bank)
    key = jax.random.PRNGKey(args.seed)
    b = len(terrain_layout(env, args.episodes_per_terrain))
    # name -> (policy, start configurations): the tree starts in configurations drawn from the key, a
    # fixed configuration in itself. Every method gets the same key: the same speeds and sensing noise.
    methods = {"tree": (tree_policy(env, model), None)}
    if args.random_probe:
        methods["tree_random_probe"] = (tree_policy(env, model, random_probe=True), None)
    for c, name in enumerate(CONFIG_NAMES):
        methods[name] = (fixed_config_policy(jnp.full(b, c, jnp.int32)), c)
    results = {}
    for name, (policy, start) in methods.items():
        t0 = time.time()
        results[name] = evaluate_policy(env, policy, key, args.episodes_per_terrain, start_configs=start)
        results[name]["setup"] = {"checkpoint": str(args.checkpoint), "suite": args.suite,
                                  "per_family": args.per_family, "seed": args.seed, "terrain_files": args.terrain}
        print(f"{name}: {b} episodes in {time.time() - t0:.1f} s (including compilation)", file=sys.stderr)
    print(f"Closed loop on the {args.suite} suite ({len(bank)} terrains x {args.episodes_per_terrain}, "
          f"{env.backend} backend, seed {args.seed}); tree = {model.feature_set} forests, eq. 6.4, "
          "Q_EX probing" + (" (tree_random_probe: uniform probing)" if args.random_probe else "")
          + "; I, V, L, U = always that configuration\n")
    print(format_table(results))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


def _is_rl_run(path) -> bool:
    """A directory written by the RL job (config.json of job "rl", or a state/ folder)."""
    from pathlib import Path
    p = Path(path)
    if (p / "state").is_dir():
        return True
    try:
        return json.loads((p / "config.json").read_text()).get("config", {}).get("job") == "rl"
    except (OSError, ValueError, AttributeError):
        return False


def comparison(args) -> int:
    """RL against the tree baseline and the fixed configurations (jaxtrav.compare.report)."""
    from jaxtrav.compare import report
    from jaxtrav.terrain import TerrainFileError
    jaxtrav.enable_compilation_cache()
    rc = report.ReportConfig(checkpoint=args.checkpoint, tree_checkpoint=args.tree_checkpoint,
                             oracle_checkpoint=args.oracle_checkpoint, suite=args.suite,
                             per_family=args.per_family, terrain=tuple(args.terrain), seed=args.seed,
                             episodes_per_terrain=args.episodes_per_terrain, tree_random_probe=args.random_probe,
                             offline=not args.no_offline, report_dir=args.report, render=not args.no_video,
                             n_steps=args.decisions, episode_seed=args.episode_seed,
                             hazard_veto=None if args.hazard_veto is None else args.hazard_veto == "on",
                             v_veto_drop=args.v_veto_drop, v_veto_rise=args.v_veto_rise, stall=args.stall,
                             acting_configs=args.acting_configs, veto_reference=args.veto_reference,
                             stall_escape=args.stall_escape, shield_fast=args.shield_fast,
                             shield_columns=args.shield_columns, shield_fast_columns=args.shield_fast_columns,
                             stall_hold=args.stall_hold)
    log = lambda m: print(m, file=sys.stderr)
    try:
        results, _ = report.compare(rc, log=log)
        if args.dynamics == "shifted":
            # Every method again on the same terrains and episode key, under dynamics no training met.
            shifted, _ = report.compare(dataclasses.replace(rc, dynamics="shifted", report_dir=None, render=False,
                                                            offline=False), log=log)
    except (TerrainFileError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    st = results["setup"]
    print(f"{st['suite']} suite: {st['episodes']} episodes, {st['backend']} backend, terrain seed {st['seed']}, "
          f"episode seed {st['episode_seed']}; "
          f"RL {st['checkpoint']} (seeds {st['rl_seeds']}), tree {st['tree_checkpoint']}\n")
    for m, r in results["methods"].items():
        if r["status"] != "ok":
            print(f"missing: {m}: {r['reason']}")
    md = report.tables(results)
    print(md)
    print("Goals (RL policy):\n" + "\n".join(report._goal_lines(results["goals"])))
    if args.dynamics == "shifted":
        shift = report.dynamics_shift(results, shifted)
        results["shifted"] = shifted
        results["dynamics_shift"] = shift
        shift_md = report.dynamics_table(shift)
        print("\nNominal against shifted dynamics (the same terrains and episode key; shifted: "
              "every value drawn outside the training ranges, jaxtrav.config.DynamicsConfig):\n" + shift_md)
        md += "\n\n### Nominal against shifted dynamics\n\n" + shift_md
        if args.report:
            with open(Path(args.report) / "report.md", "a") as f:
                f.write("\n\n## Nominal against shifted dynamics\n\n" + shift_md + "\n")
    if args.json:
        report.write_json(results, args.json)
    if args.markdown:
        Path(args.markdown).write_text(md)
    if args.report:
        print(f"\nreport: {args.report}/report.md ({results['timing'].get('total_s', 0):.0f} s in all)")
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["behaviour"]:
        return behaviour(argv[1:])
    if argv[:1] == ["export"]:           # python eval.py export --checkpoint checkpoints/RUN_student --out DIR
        from jaxtrav.distill.export import main as export_main
        return export_main(argv[1:])
    if argv[:1] == ["distill"]:          # python eval.py distill --checkpoint checkpoints/RUN_student
        from jaxtrav.distill.evaluate import main as distill_eval_main
        return distill_eval_main(argv[1:])
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--baseline", choices=["tree"], default=None,
                   help="alone (no RL --checkpoint, no --report): the tree baseline's own closed loop or --offline")
    p.add_argument("--offline", action="store_true",
                   help="decision quality against the annotator instead of closed-loop episodes")
    p.add_argument("--checkpoint", default=None,
                   help="an RL run (comparison) or, with --baseline tree alone, the tree run (default "
                        "checkpoints/tree_baseline)")
    p.add_argument("--tree-checkpoint", default=None, help="the tree run of the comparison "
                   "(default checkpoints/tree_baseline)")
    p.add_argument("--report", default=None, metavar="DIR", help="write DIR/report.md with figures and GIFs")
    p.add_argument("--no-video", action="store_true", help="comparison: skip the rendered GIFs")
    p.add_argument("--no-offline", action="store_true", help="comparison: skip the offline decision quality")
    p.add_argument("--episode-seed", type=int, default=None,
                   help="comparison: episode key (start configurations, speeds, sensing noise; default --seed)")
    p.add_argument("--decisions", type=int, default=None,
                   help="comparison: decisions per episode (default: the env's limit, 60 = 30 s)")
    p.add_argument("--suite", choices=["test", "val", "train"], default="test",
                   help="terrain split: test (held-out ranges and test-only compositions; report it once), "
                        "val (unseen terrains of the train ranges: what selection uses), train")
    p.add_argument("--per-family", type=int, default=8, help="terrains per family")
    p.add_argument("--episodes-per-terrain", type=int, default=3,
                   help="episodes per terrain (other speeds, sensing noise, start configurations); every "
                        "episode's outcome is saved in the JSON")
    p.add_argument("--terrain", nargs="*", default=[], metavar="FILE.npz", help="user terrains to add")
    p.add_argument("--random-probe", action="store_true",
                   help="also run the tree baseline with uniformly random probing (ablation)")
    p.add_argument("--oracle-checkpoint", default=None, metavar="DIR",
                   help="an RL run trained with --set sim.sensing.oracle=true: the oracle column (upper bound)")
    p.add_argument("--dynamics", choices=["nominal", "shifted"], default="nominal",
                   help="comparison: shifted also runs every method on the same suite with the robot, ground "
                        "and sensing drawn outside the training ranges (sim.dynamics), side by side with nominal")
    p.add_argument("--hazard-veto", choices=["on", "off"], default=None,
                   help="comparison: the RL columns act with or without the hazard veto (a hand-written filter: "
                        "a drive at a failed probe or a known cell deeper than terrain.hazard_drop becomes STOP); "
                        "default: as the run was configured (agent.hazard_veto)")
    p.add_argument("--v-veto-drop", default="run",
                   help="comparison: the RL columns' V veto (a hand-written filter: V left out of the choice while a "
                        "known cell ahead lies this many m below the tracks): a drop in m, off, or run (as the run "
                        "was configured, agent.v_veto_drop)")
    p.add_argument("--v-veto-rise", default="run",
                   help="comparison: the V veto's rise (V left out while a known cell ahead lies this many m above "
                        "the tracks): a rise in m, off, or run (agent.v_veto_rise)")
    p.add_argument("--stall", choices=STALL_CHOICES, default="run",
                   help="comparison: the RL columns' stall rule (a hand-written filter: the configuration the robot "
                        "is stalled in on sensed ground is left out of the choice): on, off, or run (as the run was "
                        "configured, agent.stall_speed)")
    add_acting_args(p, "comparison: the RL columns' ")
    p.add_argument("--seed", type=int, default=12345, help="terrain suite and episode key")
    p.add_argument("--json", default=None)
    p.add_argument("--markdown", default=None, metavar="OUT.md",
                   help="comparison: write its markdown tables (what docs/ pastes) to this file")
    args = p.parse_args(argv)
    compare = (args.baseline is None or args.report or args.tree_checkpoint or args.oracle_checkpoint
               or (args.checkpoint is not None and _is_rl_run(args.checkpoint)))
    if compare and not args.offline:
        if args.checkpoint is None and args.baseline is None:
            p.error("give --checkpoint checkpoints/RUN (an RL run) or --baseline tree")
        args.tree_checkpoint = args.tree_checkpoint or "checkpoints/tree_baseline"
        return comparison(args)
    if args.dynamics != "nominal":
        p.error("--dynamics shifted runs the comparison: give --checkpoint checkpoints/RUN (an RL run)")
    args.checkpoint = args.checkpoint or "checkpoints/tree_baseline"
    if not args.offline:
        return closed_loop(args)
    from jaxtrav.compare.offline import evaluate_tree, format_tree_report
    try:
        res = evaluate_tree(args.checkpoint)
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_tree_report(res))
    if args.json:
        from jaxtrav.runs import write_json
        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
