"""Offline decision quality of the tree baseline against the annotator, as the thesis measured it.

Sets: *train* (the training states) and *test*: unseen states (recorded with another seed on other terrains
of the train ranges) plus the training states with their DEM heights perturbed by N(0, perturb_std), as the
thesis did (ch. 6.3).

A decision's category (thesis Fig. 6.3): where the annotator finds some configuration acceptable, the chosen
configuration c* = argmax_c Q(F_H, c) is *optimal* if its label is 1.0, *suboptimal* if 0.5 and *incorrect*
otherwise (0.0 or -1.0). Where nothing is acceptable (every label -1, a cliff ahead), stopping by eq. 6.4 is
optimal and driving on is incorrect. ``incorrect3_pct``: the share of decisions that are incorrect together
with the two before them in the same episode (Fig. 6.4). Probing (Fig. 7.4): on the test DEMs with the arm
lines hidden, probes until the NaN forest falls below eps, for Q_EX (greedy) and for random probing.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxtrav.baseline import probe_mc
from jaxtrav.baseline.decision import decide
from jaxtrav.baseline.pipeline import TreeBaseline, TreeBaselineConfig, perturb_dem, probe_problem
from jaxtrav.config import from_dict
from jaxtrav.env.traverse import STOP
from jaxtrav.eval.metrics import incorrect_in_a_row  # noqa: F401  (same 0 = incorrect encoding; re-exported)

THESIS = {"optimal_pct": 75.0, "suboptimal_pct": 15.0, "incorrect_pct": 10.0, "model4_incorrect_pct": 7.8,
          "incorrect3_pct": 0.8, "probes_mean_qex": 8.8, "probes_mean_random": 12.8}


def categorise(q_conf: np.ndarray, q_nan: np.ndarray, labels: np.ndarray, eps: float) -> np.ndarray:
    """Per decision: 2 optimal, 1 suboptimal, 0 incorrect."""
    action, _ = decide(q_conf, q_nan, eps)
    nothing_ok = (labels <= -1.0).all(1)
    chosen = labels[np.arange(len(labels)), np.argmax(q_conf, 1)]
    cat = np.where(chosen >= 1.0, 2, np.where(chosen >= 0.5, 1, 0))
    return np.where(nothing_ok, np.where(action == STOP, 2, 0), cat)


def quality(model: TreeBaseline, f, labels, episode, step) -> dict:
    q, qn = model.q_values(f)
    cat = categorise(q, qn, labels, model.eps)
    n = max(len(cat), 1)
    return {"n": int(len(cat)), "optimal_pct": 100 * float((cat == 2).sum()) / n,
            "suboptimal_pct": 100 * float((cat == 1).sum()) / n, "incorrect_pct": 100 * float((cat == 0).sum()) / n,
            "incorrect3_pct": 100 * float(incorrect_in_a_row(cat, episode, step).sum()) / n}


def probing(model: TreeBaseline, data: dict, sensing, seed: int = 0, random_repeats: int = 5) -> dict:
    full, hidden = probe_problem(data, sensing)
    mdp = probe_mc.ProbeMDP(sensing.arm_first_line, sensing.arm_last_line, sensing.dem_cols, eps=model.eps)
    obs = np.where(hidden, np.nan, full)
    gate = model.gate_fn(data["f"], sensing)
    rng = np.random.default_rng(seed)
    # Only DEMs whose hidden arm lines make the gate fire need probing; the means are over those that
    # reach a safe decision (the others run out of cells: safe_pct says how many do).
    need = gate(obs) >= model.eps
    obs, full, f_rows = obs[need], full[need], data["f"][need]
    gate = model.gate_fn(f_rows, sensing)
    out = {"dems": int(len(need)), "needing_probes_pct": 100 * float(need.mean())}
    if not need.any():
        return dict(out, probes_mean_qex=float("nan"), probes_mean_random=float("nan"))
    if model.qex is not None:
        *_, p, safe = probe_mc.run_episodes(obs, full, gate, mdp, probe_mc.greedy_policy(model.qex), rng)
        out.update(probes_mean_qex=float(p[safe].mean()) if safe.any() else float("nan"),
                   safe_pct_qex=100 * float(safe.mean()))
    rep = lambda x: np.concatenate([x] * random_repeats)
    gate_r = model.gate_fn(rep(f_rows), sensing)
    *_, p, safe = probe_mc.run_episodes(rep(obs), rep(full), gate_r, mdp, probe_mc.random_policy, rng)
    out.update(probes_mean_random=float(p[safe].mean()) if safe.any() else float("nan"),
               safe_pct_random=100 * float(safe.mean()))
    return out


def load_run(run_dir: str | Path):
    run_dir = Path(run_dir)
    missing = [p for p in ("config.json", "trees_model4.npz", "dataset_train.npz", "dataset_test.npz")
               if not (run_dir / p).exists()]
    if missing:
        raise FileNotFoundError(f"{run_dir}: not a tree-baseline run (missing {', '.join(missing)}); "
                                "run `python train.py --config configs/tree_baseline.yaml` first")
    cfg = from_dict(TreeBaselineConfig, json.loads((run_dir / "config.json").read_text()))
    models = {fs: TreeBaseline.from_arrays(np.load(run_dir / f"trees_{fs}.npz"))
              for fs in ("model4", "raw") if (run_dir / f"trees_{fs}.npz").exists()}
    data = {s: dict(np.load(run_dir / f"dataset_{s}.npz")) for s in ("train", "test")}
    return cfg, models, data


def evaluate(run_dir: str | Path) -> dict:
    cfg, models, data = load_run(run_dir)
    tr, te = data["train"], data["test"]
    rng = np.random.default_rng(cfg.seed + 1)
    pert_f = perturb_dem(tr["f"], cfg.perturb_std, rng)
    off = int(te["episode"].max()) + 1 if len(te["episode"]) else 0
    test = {"f": np.concatenate([te["f"], pert_f]), "labels": np.concatenate([te["labels"], tr["labels"]]),
            "episode": np.concatenate([te["episode"], tr["episode"] + off]),
            "step": np.concatenate([te["step"], tr["step"]])}
    res = {"run": str(run_dir), "thesis": THESIS, "models": {}}
    for fs, model in models.items():
        r = {"train": quality(model, tr["f"], tr["labels"], tr["episode"], tr["step"]),
             "test": quality(model, test["f"], test["labels"], test["episode"], test["step"]),
             "test_unseen": quality(model, te["f"], te["labels"], te["episode"], te["step"])}
        if fs == "model4":
            r["probing"] = probing(model, te, cfg.sim.sensing, cfg.seed)
        res["models"][fs] = r
    m4 = res["models"]["model4"]
    res.update({k: m4["test"][k] for k in ("optimal_pct", "suboptimal_pct", "incorrect_pct", "incorrect3_pct")})
    res.update(probes_mean_qex=m4["probing"].get("probes_mean_qex"), probes_mean_random=m4["probing"]["probes_mean_random"])
    labels = tr["labels"]
    res["label_distribution_train_pct"] = {str(v): 100 * float((labels == v).mean()) for v in (1.0, 0.5, 0.0, -1.0)}
    return res


def format_report(res: dict) -> str:
    t = res["thesis"]
    lines = ["Tree baseline, offline decision quality against the annotator (test set = unseen states + train "
             "states with DEM noise)", "",
             "| model | set | optimal % | suboptimal % | incorrect % | incorrect 3x in a row % |", "|---|---|---|---|---|---|"]
    for fs, r in res["models"].items():
        for s in ("train", "test", "test_unseen"):
            q = r[s]
            lines.append(f"| {fs} | {s} (n={q['n']}) | {q['optimal_pct']:.1f} | {q['suboptimal_pct']:.1f} | "
                         f"{q['incorrect_pct']:.1f} | {q['incorrect3_pct']:.1f} |")
    lines.append(f"| thesis (all models; Model 4) | test | ~{t['optimal_pct']:.0f} | ~{t['suboptimal_pct']:.0f} | "
                 f"~{t['incorrect_pct']:.0f}; {t['model4_incorrect_pct']} | {t['incorrect3_pct']} |")
    p = res["models"]["model4"]["probing"]
    lines += ["", f"Probes to a safe decision (test DEMs with lines 11-15 hidden, n={p['dems']}; "
              f"{p['needing_probes_pct']:.0f} % need probing): Q_EX {p.get('probes_mean_qex', float('nan')):.2f} "
              f"(safe in {p.get('safe_pct_qex', float('nan')):.0f} %), random {p['probes_mean_random']:.2f} "
              f"(safe in {p['safe_pct_random']:.0f} %); thesis: {t['probes_mean_qex']} against about "
              f"{t['probes_mean_random']}."]
    return "\n".join(lines)
