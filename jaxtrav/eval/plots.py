"""The report's figures (matplotlib, Agg backend; every function writes one PNG and returns its path).

- :func:`decision_quality_bars`: % optimal / suboptimal / incorrect / incorrect 3x in a row per method
  (thesis Fig. 6.3, 6.4);
- :func:`probes_histogram`: probes to a safe decision per method (Fig. 7.4);
- :func:`dem_panel`: the DEM, the configuration Q values and the gate before and after probing
  (Fig. 7.1 / 7.2);
- :func:`traces`: pitch, roll and configuration over an obstacle, several methods on one terrain;
- :func:`learning_curve`: a training run's metrics rows, behaviour and greedy policy.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxtrav.config import CONFIG_NAMES

COLORS = {"rl": "tab:blue", "rl_no_gate": "tab:cyan", "rl_random_probe": "tab:purple", "tree": "tab:orange",
          "tree_random_probe": "tab:brown", "I": "tab:green", "V": "tab:red", "L": "tab:olive", "U": "tab:gray"}


def _save(plt, fig, path: Path) -> Path:
    """The figure laid out, written to ``path`` and closed; returns ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def learning_curve(rows: list, path: Path, title: str) -> Path:
    """Return, success and probes per episode against env decisions, per seed (thin) and mean (thick): the
    exploring behaviour policy's (solid) and, where logged, the greedy policy's on val (dashed)."""
    plt = _plt()
    x = np.array([r["env_steps"] for r in rows]) / 1e3
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, key, label in zip(axes, ("return", "success_rate", "probes_per_episode"),
                              ("episode return", "success rate", "probes per episode")):
        per_seed = np.array([r[f"{key}_per_seed"] for r in rows])
        for s in range(per_seed.shape[1]):
            ax.plot(x, per_seed[:, s], lw=0.8, alpha=0.5)
        ax.plot(x, per_seed.mean(1), color="k", lw=1.8, label="behaviour (exploring), mean")
        g = [(xi, r[f"greedy_{key}_per_seed"]) for xi, r in zip(x, rows) if f"greedy_{key}_per_seed" in r]
        if g:
            gx, gy = np.array([a for a, _ in g]), np.array([b for _, b in g])
            for s in range(gy.shape[1]):
                ax.plot(gx, gy[:, s], lw=0.8, ls="--", alpha=0.6)
            ax.plot(gx, gy.mean(1), color="tab:red", lw=1.8, ls="--", label="greedy on val, mean")
        ax.set_xlabel("env decisions (thousands)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[1].legend(loc="lower right", fontsize=8)
    fig.suptitle(title, fontsize=10)
    return _save(plt, fig, path)


def decision_quality_bars(quality: dict[str, dict], path: Path, title: str = "") -> Path:
    """``quality``: method -> decision_quality dict (optimal_pct, ...)."""
    plt = _plt()
    methods = list(quality)
    keys = [("optimal_pct", "optimal", "tab:green"), ("suboptimal_pct", "suboptimal", "tab:olive"),
            ("incorrect_pct", "incorrect", "tab:red"), ("incorrect3_pct", "incorrect 3x in a row", "darkred")]
    fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(methods) + 2), 3.8))
    w = 0.8 / len(keys)
    x = np.arange(len(methods))
    for i, (k, label, color) in enumerate(keys):
        v = [quality[m][k] or 0.0 for m in methods]
        bars = ax.bar(x + (i - 1.5) * w, v, w, label=label, color=color)
        for b, val in zip(bars, v):
            ax.text(b.get_x() + b.get_width() / 2, val + 1, f"{val:.1f}", ha="center", va="bottom", fontsize=6)
    ax.set_xticks(x, methods)
    ax.set_ylabel("% of decisions")
    ax.set_ylim(0, 110)
    ax.legend(fontsize=8, ncol=4, loc="upper center")
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(title or "decision quality against the annotator", fontsize=10)
    return _save(plt, fig, path)


def probes_histogram(hists: dict[str, dict], path: Path, title: str = "") -> Path:
    """``hists``: method -> probe_summary dict (probes_hist = counts of 0, 1, 2, ... probes)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    methods = [m for m in hists if hists[m].get("probes_hist")]
    w = 0.8 / max(len(methods), 1)
    for i, m in enumerate(methods):
        h = np.asarray(hists[m]["probes_hist"], float)
        frac = 100 * h / max(h.sum(), 1)
        mean = hists[m]["probes_to_safe_mean"]
        ax.bar(np.arange(len(h)) + (i - (len(methods) - 1) / 2) * w, frac, w, color=COLORS.get(m),
               label=f"{m}: mean {mean:.2f}, safe {hists[m]['safe_pct']:.0f} % (n={hists[m]['needing_probes']:.0f})")
    ax.set_xlabel("probes to a safe decision")
    ax.set_ylabel("% of the DEMs made safe")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(title or "probes until the gate falls below eps (arm lines hidden)", fontsize=10)
    return _save(plt, fig, path)


def _dem_image(ax, obs, sensing, title, probe_cell=None, q_cells=None):
    lines, cols = sensing.dem_lines, sensing.dem_cols
    n = lines * cols
    h = obs[:n].reshape(lines, cols)
    known = obs[n:2 * n].reshape(lines, cols) > 0.5
    failed = np.zeros((lines, cols), bool)
    a0 = sensing.arm_first_line - 1
    failed[a0:sensing.arm_last_line] = obs[2 * n:2 * n + sensing.arm_cells].reshape(-1, cols) > 0.5
    img = np.where(known, h, np.nan)
    cmap = _plt().get_cmap("terrain").copy()
    cmap.set_bad("0.75")
    # Row 0 of the image at the bottom: line 1 (behind the robot) low, line 20 (ahead) high.
    im = ax.imshow(img, origin="lower", cmap=cmap, vmin=-0.4, vmax=0.4, extent=(0.5, cols + 0.5, 0.5, lines + 0.5),
                   aspect="auto")
    for li in range(lines):
        for c in range(cols):
            if not known[li, c]:
                ax.text(c + 1, li + 1, "x" if failed[li, c] else "?", ha="center", va="center", fontsize=6,
                        color="darkred" if failed[li, c] else "0.35")
    if q_cells is not None:
        for k, v in enumerate(q_cells):
            li, c = a0 + k // cols, k % cols
            if known[li, c] or failed[li, c]:
                continue                       # not probeable: its value plays no part
            ax.text(c + 1.35, li + 1.3, f"{v:.1f}", ha="center", va="center", fontsize=4.5, color="navy")
    from matplotlib import patches
    ax.add_patch(patches.Rectangle((0.5, a0 + 0.5), cols, sensing.arm_last_line - a0, fill=False, ec="k", lw=1.2,
                                   ls="--"))
    # The chassis (0.5 x 0.3 m: lines 6-10, columns 2-4 with the default DEM).
    ax.add_patch(patches.Rectangle((1.5, 5.5), 3, 5, fill=False, ec="tab:orange", lw=1.5))
    if probe_cell is not None:
        li, c = a0 + probe_cell // cols, probe_cell % cols
        ax.plot(c + 1, li + 1, marker="*", ms=12, mec="k", mfc="yellow")
    ax.set_xticks(range(1, cols + 1))
    ax.set_yticks([1, 5, 10, 11, 15, 20])
    ax.set_xlabel("column (1 = left)")
    ax.set_ylabel("DEM line (11-15: arm)")
    ax.set_title(title, fontsize=9)
    return im


def dem_panel(frames: list[dict], sensing, eps: float, path: Path, title: str) -> Path:
    """``frames``: dicts with obs [n_obs], q [4], gate, q_cells [25], action (int), label (str)."""
    plt = _plt()
    fig, axes = plt.subplots(len(frames), 2, figsize=(8, 4.2 * len(frames)), gridspec_kw={"width_ratios": [1, 1.3]})
    axes = np.atleast_2d(axes)
    from jaxtrav.env.traverse import FIRST_PROBE, STOP
    for row, fr in zip(axes, frames):
        a = int(fr["action"])
        probe_cell = a - FIRST_PROBE if a >= FIRST_PROBE else None
        what = (f"PROBE cell {probe_cell}" if probe_cell is not None else "STOP" if a == STOP
                else f"drive in {CONFIG_NAMES[a]}")
        im = _dem_image(row[0], np.asarray(fr["obs"]), sensing, f"{fr['label']}: {what}", probe_cell,
                        fr.get("q_cells") if probe_cell is not None else None)
        fig.colorbar(im, ax=row[0], label="height (m, ? unknown, x probe failed)", shrink=0.8)
        ax = row[1]
        vals = list(np.asarray(fr["q"], float)) + [float(fr["gate"])]
        names = list(CONFIG_NAMES) + ["gate"]
        colors = ["tab:blue"] * len(CONFIG_NAMES) + ["tab:red" if fr["gate"] >= eps else "tab:green"]
        bars = ax.bar(names, vals, color=colors)
        for b, v in zip(bars, vals):
            ax.text(b.get_x() + b.get_width() / 2, v, f"{v:.2f}", ha="center", va="bottom" if v >= 0 else "top",
                    fontsize=8)
        ax.axhline(eps, color="k", ls="--", lw=1)
        ax.text(len(names) - 0.5, eps, f" eps = {eps}", va="bottom", ha="right", fontsize=8)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_ylabel("Q (return units)")
        ax.set_title("Q_AT(c) and the NaN gate", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(title, fontsize=10)
    return _save(plt, fig, path)


def traces(runs: dict[str, dict], profile: tuple[np.ndarray, np.ndarray], path: Path, title: str) -> Path:
    """``runs``: method -> {"x", "pitch_deg", "roll_deg", "config", "probe"} arrays over the episode's
    decisions; ``profile``: (x, z) of the terrain along the robot's line."""
    plt = _plt()
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True, gridspec_kw={"height_ratios": [1, 1.3, 1, 1]})
    px, pz = profile
    axes[0].fill_between(px, pz, pz.min() - 0.1, color="0.7")
    axes[0].plot(px, pz, color="k", lw=1)
    axes[0].set_ylabel("terrain z (m)")
    for m, r in runs.items():
        c = COLORS.get(m)
        axes[1].plot(r["x"], r["pitch_deg"], "-o", ms=2.5, lw=1.2, color=c, label=m)
        axes[2].plot(r["x"], r["roll_deg"], "-o", ms=2.5, lw=1.2, color=c, label=m)
        axes[3].step(r["x"], r["config"], where="post", lw=1.5, color=c, label=m)
        pr = np.asarray(r["probe"], bool)
        if pr.any():
            axes[3].plot(np.asarray(r["x"])[pr], np.asarray(r["config"])[pr], "v", color=c, ms=5)
    axes[1].set_ylabel("pitch (deg, + nose down)")
    axes[2].set_ylabel("roll (deg)")
    axes[3].set_yticks(range(len(CONFIG_NAMES)), CONFIG_NAMES)
    axes[3].set_ylabel("configuration (v: probe)")
    axes[3].set_xlabel("body x (m)")
    axes[1].legend(fontsize=8, ncol=len(runs))
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    return _save(plt, fig, path)
