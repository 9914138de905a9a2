"""Several teacher-student pairs read together: the pooled success of teachers and students with intervals.

    python -m jaxtrav.distill.pool READING.json [READING.json ...] [--json OUT.json]

Each READING (``.json`` or ``.json.gz``) is what ``python -m jaxtrav.distill.evaluate --json`` wrote for one pair (usually one per teacher
seed, all on one suite and dynamics). Prints one row per pair (teacher and student success with their 95 %
bootstrap intervals, the share retained, crashes, unsafe moves) and the pooled row: success over every pair's
episodes, its interval resampling episodes within pair and family (the suite's composition kept), and the
retained share of the pooled success. The last line is JSON: ``pairs``, ``teacher_success``,
``teacher_success_ci``, ``student_success``, ``student_success_ci``, ``retained`` (pooled student / teacher),
``retained_per_pair``, ``retained_worst``, ``crashes_teacher``, ``crashes_student`` (flip-overs + falls, all
pairs), ``unsafe_teacher``, ``unsafe_student`` (unsafe moves, all pairs).
"""
from __future__ import annotations

import argparse
import gzip
import json
import sys
from pathlib import Path

import numpy as np

from jaxtrav.eval.metrics import bootstrap_ci

ROLES = ("teacher", "student")


class ReadingError(ValueError):
    """A file that is not a ``jaxtrav.distill.evaluate`` reading, or readings that cannot be pooled."""


def load_reading(path: str | Path) -> dict:
    """One reading, checked: its teacher's and student's episodes, on the same terrains."""
    try:
        raw = Path(path).read_bytes()
        d = json.loads(gzip.decompress(raw) if str(path).endswith(".gz") else raw)
    except (OSError, EOFError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ReadingError(f"{path}: cannot read it as JSON ({e})") from e
    for role in ROLES:
        r = d.get(role) if isinstance(d.get(role), dict) else {}
        eo, ov = r.get("episode_outcomes"), r.get("overall")
        if not (isinstance(eo, dict) and {"success", "family"} <= set(eo) and isinstance(ov, dict)
                and {"success_rate", "success_ci", "flipovers", "falls", "unsafe_moves"} <= set(ov)):
            raise ReadingError(f"{path}: no {role} episodes (not written by python -m jaxtrav.distill.evaluate --json)")
    if not isinstance(d.get("retention"), dict) or "success_ratio" not in d["retention"]:
        raise ReadingError(f"{path}: no retention (not written by python -m jaxtrav.distill.evaluate --json)")
    if d["teacher"]["episode_outcomes"]["family"] != d["student"]["episode_outcomes"]["family"]:
        raise ReadingError(f"{path}: teacher and student did not run the same episodes")
    return d


def pool(readings: list[dict]) -> dict:
    """The pooled summary of readings (dicts as :func:`load_reading` returns); keys as the module docstring's
    JSON, plus ``per_pair``: [{"teacher", "student": success, "teacher_ci", "student_ci", "retained",
    "crashes_teacher", "crashes_student", "unsafe_teacher", "unsafe_student", "dynamics"}]."""
    if not readings:
        raise ReadingError("give at least one reading")
    dyn = {r.get("setup", {}).get("dynamics") for r in readings}
    if len(dyn) > 1:
        raise ReadingError(f"readings under different dynamics cannot be pooled: {sorted(map(str, dyn))}")
    suites = {tuple(r.get("retention", {}).get(k) for k in ("suite", "terrain_seed", "per_family", "episodes"))
              for r in readings}
    if len(suites) > 1:   # (suite, terrain seed, terrains a family, episodes): pairs must meet the same terrains
        raise ReadingError(f"readings on different suites cannot be pooled: {sorted(map(str, suites))}")
    per_pair, pooled = [], {role: ([], []) for role in ROLES}
    for i, r in enumerate(readings):
        # A pair's own numbers are the evaluator's (jaxtrav.distill.dagger.retention); only the pooled rates
        # need the episodes.
        row = {"dynamics": r.get("setup", {}).get("dynamics"), "retained": r["retention"]["success_ratio"]}
        for role in ROLES:
            ov, eo = r[role]["overall"], r[role]["episode_outcomes"]
            row[role], row[f"{role}_ci"] = ov["success_rate"], ov["success_ci"]
            row[f"crashes_{role}"], row[f"unsafe_{role}"] = ov["flipovers"] + ov["falls"], ov["unsafe_moves"]
            pooled[role][0].extend(map(float, eo["success"]))
            pooled[role][1].extend(f"{i}:{f}" for f in eo["family"])     # strata: pair x family
        per_pair.append(row)
    out = {"pairs": len(readings), "dynamics": dyn.pop()}
    for role in ROLES:
        x, strata = pooled[role]
        out[f"{role}_success"], out[f"{role}_success_ci"] = float(np.mean(x)), bootstrap_ci(x, strata)
        out[f"crashes_{role}"] = sum(p[f"crashes_{role}"] for p in per_pair)
        out[f"unsafe_{role}"] = sum(p[f"unsafe_{role}"] for p in per_pair)
    out["retained"] = out["student_success"] / out["teacher_success"] if out["teacher_success"] > 0 else None
    kept = [p["retained"] for p in per_pair if p["retained"] is not None]
    out["retained_per_pair"] = [p["retained"] for p in per_pair]
    out["retained_worst"] = min(kept) if kept else None
    out["per_pair"] = per_pair
    return out


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def format_pool(names: list[str], res: dict) -> str:
    """A markdown table: one row a pair, then the pooled row."""
    ci = lambda c: f"[{_pct(c[0])}, {_pct(c[1])}]"
    lines = [f"{res['pairs']} pairs, {res['dynamics']} dynamics",
             "| pair | teacher % [95 % CI] | student % [95 % CI] | retained % | crashes (teacher / student) "
             "| unsafe moves (teacher / student) |", "|---|---|---|---|---|---|"]
    for name, p in zip(names, res["per_pair"]):
        lines.append(f"| {name} | {_pct(p['teacher'])} {ci(p['teacher_ci'])} | {_pct(p['student'])} "
                     f"{ci(p['student_ci'])} | {_pct(p['retained'])} | {p['crashes_teacher']} / "
                     f"{p['crashes_student']} | {p['unsafe_teacher']} / {p['unsafe_student']} |")
    lines.append(f"| **pooled** | **{_pct(res['teacher_success'])} {ci(res['teacher_success_ci'])}** | "
                 f"**{_pct(res['student_success'])} {ci(res['student_success_ci'])}** | **{_pct(res['retained'])}** "
                 f"(worst pair {_pct(res['retained_worst'])}) | {res['crashes_teacher']} / {res['crashes_student']} | "
                 f"{res['unsafe_teacher']} / {res['unsafe_student']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxtrav.distill.pool", description=__doc__.split("\n")[0])
    p.add_argument("readings", nargs="+", help="JSON files of python -m jaxtrav.distill.evaluate --json")
    p.add_argument("--json", default=None, help="also write the summary here")
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    try:
        res = pool([load_reading(f) for f in args.readings])
    except ReadingError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_pool([Path(f).name for f in args.readings], res))
    summary = {k: v for k, v in res.items() if k != "per_pair"}
    if args.json:
        from jaxtrav.runs import write_json
        write_json(args.json, res)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    import jaxtrav
    jaxtrav.configure_xla()  # before jax starts its backend (jaxtrav.eval imports jax)
    sys.exit(main())
