"""The sweep's results table: one row per grid setting over its seeds, ranked on val. Shared by the local
launcher (:mod:`jaxtrav.agents.sweep`) and the Ray Tune one (:mod:`jaxtrav.agents.ray_launcher`)."""
from __future__ import annotations

import csv
import io
from pathlib import Path


def setting_name(setting: dict) -> str:
    """'agent.lr=0.001,agent.updates_per_iter=2' -> a directory-safe name."""
    if not setting:
        return "base"
    return ",".join(f"{k.split('.')[-1]}={v}" for k, v in setting.items()).replace("/", "_").replace(" ", "")


def result_row(setting: dict, summary: dict) -> dict:
    """One table row: the setting, the eval suite, and over seeds: success mean with its interval, worst
    seed and IQM with its interval (:func:`jaxtrav.eval.metrics.seed_aggregate`), mean/std of the rest."""
    ev = summary["eval"]
    agg = ev["seeds"]
    row = {"setting": setting_name(setting), **{k: setting[k] for k in setting}, "seeds": len(summary["seeds"]),
           "suite": ev["suite"], "success_ci_low": round(agg["mean_ci"][0], 4),
           "success_ci_high": round(agg["mean_ci"][1], 4), "success_worst": round(agg["worst"], 4),
           "success_iqm": round(agg["iqm"], 4), "success_iqm_ci_low": round(agg["iqm_ci"][0], 4),
           "success_iqm_ci_high": round(agg["iqm_ci"][1], 4)}
    for k in ("success_rate", "unsafe_moves", "flipovers", "falls", "probes_per_episode"):
        row[f"{k}_mean"] = round(ev[k], 4)
        row[f"{k}_std"] = round(ev[f"{k}_std"], 4)
    row["train_time_s"] = summary["train_time_s"]
    return row


def results_table(rows: list) -> tuple[str, str]:
    """(markdown, csv) of the result rows."""
    if not rows:
        return "(no trials)\n", ""
    suites = {r["suite"] for r in rows}
    if suites != {"val"}:
        raise ValueError(f"sweep rows must be ranked on the val suite, got {sorted(suites)}")
    rows = sorted(rows, key=lambda r: (-r["success_rate_mean"], -r["success_worst"], r["setting"]))
    cols = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, cols)
    w.writeheader()
    w.writerows(rows)
    md = ["| rank | setting | seeds | val success % [95 % CI] | worst seed % | IQM % [95 % CI] | unsafe moves "
          "| flip-overs | falls | probes/episode | train s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    pm = lambda r, k, f: f"{r[k + '_mean']:{f}} ± {r[k + '_std']:{f}}"
    pc = lambda v: f"{100 * v:.1f}"
    for i, r in enumerate(rows):
        md.append(f"| {i + 1} | {r['setting']} | {r['seeds']} | {pc(r['success_rate_mean'])} "
                  f"[{pc(r['success_ci_low'])}, {pc(r['success_ci_high'])}] | {pc(r['success_worst'])} "
                  f"| {pc(r['success_iqm'])} [{pc(r['success_iqm_ci_low'])}, {pc(r['success_iqm_ci_high'])}] "
                  f"| {pm(r, 'unsafe_moves', '.1f')} | {pm(r, 'flipovers', '.1f')} | {pm(r, 'falls', '.1f')} "
                  f"| {pm(r, 'probes_per_episode', '.2f')} | {r['train_time_s']:.0f} |")
    note = ("\n\n(ranked by mean val success over seeds, then the worst seed; intervals: stratified bootstrap over "
            "seeds within each family, Agarwal et al. 2021; unsafe moves etc. mean ± std over seeds; the test "
            "suite is not used here)\n")
    return "\n".join(md) + note, buf.getvalue()


def write_results(root: Path, cfg, rows: list) -> None:
    """``root/<cfg.name>/results.{md,csv}`` of a sweep (``cfg``: its SweepConfig)."""
    md, text = results_table(rows)
    d = root / cfg.name
    d.mkdir(parents=True, exist_ok=True)
    (d / "results.md").write_text(f"# Sweep {cfg.name}\n\nbase {cfg.base}, grid {cfg.grid}, set {cfg.set}\n\n" + md)
    (d / "results.csv").write_text(text)
