"""Offline decision quality of the tree baseline against the annotator, in the thesis's format.

The grading is :mod:`jaxtrav.eval.offline`'s (the one offline grader, with every definition, shape and unit
in its docstring and :mod:`jaxtrav.eval.metrics`); this module only picks the thesis's sets and models and
prints the thesis's tables:

Sets: *train* (the training states) and *test*: unseen states (recorded with another seed on other terrains
of the train ranges) plus the training states with their DEM heights perturbed by N(0, perturb_std), as the
thesis did (ch. 6.3); *test_unseen*: the unseen states alone. Models: Model 4 and raw F.

A decision's category (thesis Fig. 6.3, :func:`jaxtrav.eval.metrics.categorise`): where the annotator finds
some configuration acceptable (label > -1), the chosen configuration c* = argmax_c Q(F_H, c) is *optimal* if
its label is 1.0, *suboptimal* if 0.5 and *incorrect* otherwise (0.0 or -1.0); where nothing is acceptable
(every label -1, a cliff ahead), stopping by eq. 6.4 is optimal and driving on is incorrect. A STOP by eq.
6.4 where some configuration is acceptable and the annotator's NaN-mode label is below eps (the missing cells
do not matter) is a *needless stop*: incorrect, and counted on its own (``needless_stops``, ``needless_stops_pct``
of all decisions); the three percentages add to 100. ``incorrect3_pct``: the share of decisions that are
incorrect (needless stops included) together with the two before them in the same episode (Fig. 6.4).

Probing (Fig. 7.4, :func:`jaxtrav.eval.offline.tree_probing`), Model 4: on the unseen test DEMs with the arm
lines hidden whose hidden cells the annotator says matter (a hazard, or a height change over 5 cm), probes
until the NaN forest falls below eps, for Q_EX (greedy) and for random probing (each DEM ``random_repeats``
times), then eq. 6.4; ``probes_mean_*`` is the mean over the DEMs whose decision is then safe (drives in an
acceptable configuration, or stops where none is), ``safe_pct_*``, ``unsafe_drive_pct_*`` and
``needless_stop_pct_*`` their shares.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxtrav.baseline.pipeline import TreeBaseline, TreeBaselineConfig, perturb_dem
from jaxtrav.config import from_dict
from jaxtrav.eval import metrics as M
from jaxtrav.eval import offline as off
from jaxtrav.eval.metrics import incorrect_in_a_row  # noqa: F401  (same 0 = incorrect encoding; re-exported)

THESIS = {"optimal_pct": 75.0, "suboptimal_pct": 15.0, "incorrect_pct": 10.0, "model4_incorrect_pct": 7.8,
          "incorrect3_pct": 0.8, "probes_mean_qex": 8.8, "probes_mean_random": 12.8}
QUALITY_KEYS = ("optimal_pct", "suboptimal_pct", "incorrect_pct", "incorrect3_pct", "needless_stops",
                "needless_stops_pct")


def categorise(q_conf: np.ndarray, q_nan: np.ndarray, labels: np.ndarray, eps: float, may_stop=None) -> np.ndarray:
    """Per decision of eq. 6.4: 2 optimal, 1 suboptimal, 0 incorrect, -1 needless stop (counted as incorrect);
    :func:`jaxtrav.eval.offline.tree_categorise`."""
    return off.tree_categorise(q_conf, q_nan, labels, eps, may_stop)


def quality(model: TreeBaseline, s: dict) -> dict:
    """:func:`jaxtrav.eval.metrics.decision_quality` of the model on the set ``s`` (f, labels, episode, step,
    may_stop)."""
    q, qn = model.q_values(s["f"])
    return M.decision_quality(categorise(q, qn, s["labels"], model.eps, s["may_stop"]), s["episode"], s["step"])


def probing(model: TreeBaseline, cfg: TreeBaselineConfig, data: dict, seed: int = 0, random_repeats: int = 5) -> dict:
    """Probes to a safe decision of Q_EX (if learned) and of random probing on the dataset ``data``."""
    runs = {"random": off.tree_probing(model, cfg, data, True, seed + 1, random_repeats)}
    if model.qex is not None:
        runs["qex"] = off.tree_probing(model, cfg, data, False, seed)
    r, need = runs["random"], data["needs_probing"]
    out = {"dems": len(need), "needing_probes": int(need.sum()),
           "needing_probes_pct": 100.0 * float(need.mean()) if len(need) else None,
           "gate_fired_pct": r["gate_fired_pct"],
           "gate_fired_harmless_pct": r["gate_fired_harmless_pct"]}
    for name, r in runs.items():
        out[f"probes_mean_{name}"] = r["probes_to_safe_mean"]
        for k in ("safe_pct", "unsafe_drive_pct", "needless_stop_pct"):
            out[f"{k}_{name}"] = r[k]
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
    for d in (tr, te):
        d["may_stop"] = off.annotator_nan_label(d, cfg) >= cfg.eps
    rng = np.random.default_rng(cfg.seed + 1)
    pert_f = perturb_dem(tr["f"], cfg.perturb_std, rng)       # NaN stay NaN: the NaN-mode labels stay
    off_ep = int(te["episode"].max()) + 1 if len(te["episode"]) else 0
    test = {"f": np.concatenate([te["f"], pert_f]), "labels": np.concatenate([te["labels"], tr["labels"]]),
            "episode": np.concatenate([te["episode"], tr["episode"] + off_ep]),
            "step": np.concatenate([te["step"], tr["step"]]),
            "may_stop": np.concatenate([te["may_stop"], tr["may_stop"]])}
    res = {"run": str(run_dir), "thesis": THESIS, "models": {}}
    for fs, model in models.items():
        r = {"train": quality(model, tr), "test": quality(model, test), "test_unseen": quality(model, te)}
        if fs == "model4":
            r["probing"] = probing(model, cfg, te, cfg.seed)
        res["models"][fs] = r
    m4 = res["models"]["model4"]
    res.update({k: m4["test"][k] for k in QUALITY_KEYS})
    res.update(probes_mean_qex=m4["probing"].get("probes_mean_qex"), probes_mean_random=m4["probing"]["probes_mean_random"])
    labels = tr["labels"]
    res["label_distribution_train_pct"] = {str(v): 100 * float((labels == v).mean()) for v in (1.0, 0.5, 0.0, -1.0)}
    return res


def format_report(res: dict) -> str:
    t = res["thesis"]
    f = lambda v, spec="{:.2f}": "-" if v is None else spec.format(v)
    lines = ["Tree baseline, offline decision quality against the annotator (test set = unseen states + train "
             "states with DEM noise; needless stops = STOP where driving was acceptable and the missing cells "
             "did not matter, counted in incorrect)", "",
             "| model | set | optimal % | suboptimal % | incorrect % | of which needless stops % (n) | "
             "incorrect 3x in a row % |", "|---|---|---|---|---|---|---|"]
    for fs, r in res["models"].items():
        for s in ("train", "test", "test_unseen"):
            q = r[s]
            lines.append(f"| {fs} | {s} (n={q['n']}) | {f(q['optimal_pct'], '{:.1f}')} | {f(q['suboptimal_pct'], '{:.1f}')} | "
                         f"{f(q['incorrect_pct'], '{:.1f}')} | {f(q['needless_stops_pct'], '{:.1f}')} ({q['needless_stops']}) | "
                         f"{f(q['incorrect3_pct'], '{:.1f}')} |")
    lines.append(f"| thesis (all models; Model 4) | test | ~{t['optimal_pct']:.0f} | ~{t['suboptimal_pct']:.0f} | "
                 f"~{t['incorrect_pct']:.0f}; {t['model4_incorrect_pct']} | - | {t['incorrect3_pct']} |")
    p = res["models"]["model4"]["probing"]
    run = lambda name: (f"{f(p.get(f'probes_mean_{name}'))} (safe {f(p.get(f'safe_pct_{name}'), '{:.0f}')} %, "
                        f"drove unsafely {f(p.get(f'unsafe_drive_pct_{name}'), '{:.0f}')} %, stopped needlessly "
                        f"{f(p.get(f'needless_stop_pct_{name}'), '{:.0f}')} %)")
    lines += ["", f"Probes to a safe decision on the unseen test DEMs with lines 11-15 hidden whose hidden cells "
              f"the annotator says matter ({p['needing_probes']} of {p['dems']}, "
              f"{f(p['needing_probes_pct'], '{:.0f}')} %; the NaN forest fires on {f(p['gate_fired_pct'], '{:.0f}')} % "
              f"of all, {f(p['gate_fired_harmless_pct'], '{:.0f}')} % of the harmless ones): Q_EX {run('qex')}, "
              f"random {run('random')}; thesis: {t['probes_mean_qex']} against about {t['probes_mean_random']}."]
    return "\n".join(lines)
