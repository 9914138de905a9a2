"""``python -m jaxtrav.compare RESULTS.json[.gz] [--markdown OUT.md] [--per-terrain FAMILY]``: the markdown tables
of a saved comparison (``eval.py --json`` or ``python -m jaxtrav.bench seeds --json`` output), as ``eval.py``
prints them. The tables in docs/ are pasted from this, so they do not drift from what the code measured.
``--per-terrain FAMILY``: instead, every terrain of that family with its generator parameters (regenerated
from the suite's seed with the default terrain config) and each method's success on it (RL: per seed).
``--envelope``: instead, per family, the share of episodes that at least one baseline (a fixed configuration,
the scripted prober or the tree) got through, beside the RL mean, under each dynamics the file holds."""
import argparse
import sys
from pathlib import Path

import numpy as np

import jaxtrav

jaxtrav.configure_xla()  # an entry point: before jax starts, and before mjx prints on import

from jaxtrav.compare import report  # noqa: E402


def per_terrain(results: dict, family: str) -> str:
    """A markdown table: one row per terrain of ``family`` (its parameters), one column per RL seed and per
    other method (success over that terrain's episodes)."""
    from jaxtrav.config import SimConfig
    from jaxtrav.terrain.generator import bank_terrain_seed, generate
    st = results["setup"]
    if family not in st["families"] or not st["per_family"]:
        raise ValueError(f"family {family!r} is not among the suite's procedural families {st['families']}")
    first = st["families"].index(family) * st["per_family"]
    cols = [(f"rl seed {r['seed']}", r["episode_outcomes"]) for r in results["methods"]["rl"]["per_seed"]
            if "episode_outcomes" in r] if results["methods"].get("rl", {}).get("status") == "ok" else []
    cols += [(m, r["episode_outcomes"]) for m, r in results["methods"].items()
             if not m.startswith("rl") and r.get("status") == "ok" and "episode_outcomes" in r]
    lines = ["| terrain | parameters | " + " | ".join(c for c, _ in cols) + " |", "|---|---|" + "---|" * len(cols)]
    for i in range(st["per_family"]):
        params = generate(SimConfig().terrain, family, st["suite"], bank_terrain_seed(st["seed"], i)).params
        shown = ", ".join(f"{k} {v:.2f}" for k, v in params.items() if isinstance(v, float))
        cells = []
        for _, eo in cols:
            hit = np.asarray(eo["terrain_id"]) == first + i
            cells.append(f"{100 * np.mean(np.asarray(eo['success'])[hit]):.0f}" if hit.any() else "-")
        lines.append(f"| {i} | {shown} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def envelope(results: dict) -> str:
    """A markdown table: per family, the share of episodes (%) in which at least one baseline succeeded (every
    method met the same terrain, episode key and dynamics draw in the same episode slot), beside the RL mean
    over seeds, for nominal and, where the file holds it, shifted dynamics. Where no baseline gets through
    an episode, that episode may be beyond the robot (a lower bound on what is achievable, not a ceiling
    for a policy that switches configurations)."""
    runs = [("nominal", results["methods"])]
    if results.get("shifted"):
        runs.append(("shifted", results["shifted"]["methods"]))
    cols, body = [], {}
    for tag, methods in runs:
        base = [r["episode_outcomes"] for m, r in methods.items()
                if not m.startswith("rl") and r.get("status") == "ok" and "episode_outcomes" in r]
        if not base:
            raise ValueError(f"no baseline with per-episode outcomes under {tag} dynamics")
        fam = np.asarray(base[0]["family"])
        for eo in base[1:]:
            if list(eo["family"]) != list(fam) or list(eo["terrain_id"]) != list(base[0]["terrain_id"]):
                raise ValueError(f"the baselines under {tag} dynamics did not run the same episodes")
        some = np.any([np.asarray(eo["success"], bool) for eo in base], axis=0)
        rl = methods.get("rl", {})
        cols += [f"some baseline, {tag}", f"rl, {tag}"]
        for f in dict.fromkeys(fam):
            k = fam == f
            rl_f = rl.get("per_family", {}).get(f, {}).get("success_rate") if rl.get("status") == "ok" else None
            body.setdefault(f, []).extend([f"{100 * some[k].mean():.0f}", "-" if rl_f is None else f"{100 * rl_f:.0f}"])
        body.setdefault("**overall**", []).extend(
            [f"**{100 * some.mean():.1f}**", "-" if rl.get("status") != "ok" else f"**{100 * rl['overall']['success_rate']:.1f}**"])
    lines = ["| family | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    lines += [f"| {f} | " + " | ".join(v) + " |" for f, v in body.items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxtrav.compare", description=__doc__.split("\n")[0])
    p.add_argument("results", help="eval.py --json or bench seeds --json output (.json or .json.gz)")
    p.add_argument("--markdown", default=None, metavar="OUT.md", help="also write the tables to this file")
    p.add_argument("--per-terrain", default=None, metavar="FAMILY",
                   help="each terrain of FAMILY: its parameters and every method's success on it")
    p.add_argument("--envelope", action="store_true",
                   help="per family, the share of episodes some baseline got through, beside rl's success")
    args = p.parse_args(argv)
    try:
        results = report.read_results(args.results)
        md = (per_terrain(results, args.per_terrain) if args.per_terrain else envelope(results) if args.envelope
              else report.tables(results))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.markdown:
        Path(args.markdown).write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
