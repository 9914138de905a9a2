"""Teacher and student side by side on a terrain suite, from a saved student.

    python -m jaxtrav.distill.evaluate --checkpoint checkpoints/RUN_student [--teacher checkpoints/RUN]
                                       [--suite test] [--per-family 8] [--terrain-seed 12345] [--seed 0]
                                       [--episodes-per-terrain K] [--dynamics nominal|shifted]
                                       [--hazard-veto on|off] [--stall run|on|off]
                                       [--acting-configs run|all|I,L,U] [--veto-reference run|tracks|contact]
                                       [--stall-escape run|best|U] [--stall-hold run|off|FRACTION]
                                       [--shield-fast run|on|off] [--json OUT.json]

The teacher is the run the student was distilled from (its ``config.json`` names it) unless ``--teacher``
says otherwise; both run on the same terrains with the same key (start configurations, operator speeds,
sensing noise); the student decides on its raw input built from the simulator state, NaN and all. Prints
the retention line (student success / teacher success, goal >= 0.98; unsafe moves, goal no more) and the
table of ``jaxtrav.eval.suite.format_table``. ``--hazard-veto`` makes both act with or without the hazard
veto (:func:`jaxtrav.agents.qat.veto_drives`, at the teacher's ``terrain.hazard_drop``) whatever they were
configured with; the networks are unchanged. The teacher acts with the V veto, the stall rule and its escape,
the acting configurations and the vetoes' plane its student was distilled with (the student's record:
``DistillConfig.v_veto_drop``, ``v_veto_rise``, ``stall``, ``stall_escape``, ``acting_configs`` and
``veto_reference`` may have set them). ``--stall`` makes both act with the stall rule
(:func:`jaxtrav.agents.qat.without_stalled`) as the student's record says (``run``, the default), with it (``on``:
at the record's ``stall_speed``, or :data:`jaxtrav.config.STALL_SPEED` if it has none; at the record's
``stall_current``, or the teacher's ``agent.stall_current`` if it has none) or without it (``off``, and so with no
escape); the header line says which.
``--acting-configs`` makes both choose only among those configurations (:func:`jaxtrav.agents.qat.only_configs`):
as the student's record says (``run``, the default), all four (``all``) or the names given (``I,L,U``);
``--veto-reference`` makes both vetoes measure their heights from the main tracks' plane (``tracks``), the
robot's lowest contact (``contact``: the record's geometry, or the teacher robot's if it has none) or as the
record says (``run``); the second header line says which. ``--stall-escape`` makes a stall of both drive in the
configuration named (one of the acting configurations, unless stalled in it:
:func:`jaxtrav.agents.qat.stall_escape_to`; it needs the stall rule), the best other one (``best``) or as the record
says (``run``); the first header line says which. ``--stall-hold`` makes both hold that escape under a fraction of
the commanded speed (:func:`jaxtrav.agents.qat.stall_hold_to`: in the escape's configuration, every arm cell known
and slower than that, a drive goes in the escape; it needs an escape), not at all (``off``) or as the record says
(``run``: none where the escape is ``best``); the first header line says which. ``--shield-fast`` makes the track shield of both read its fast
window above the commanded speed at which a decision's travel exceeds the window
(:func:`jaxtrav.sensing.observation.shield_fast_speed`, 0.4 m/s: the arm's last lines, any probeable cell of a
track's column there making it blind; ``on``, which needs the shield in both, ``off``, or ``run``: as the record
says, the teacher with it where it has the shield); the second header line says when it is on.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import jaxtrav
from jaxtrav.config import (CONFIG_NAMES, SHIELD_COLUMNS, SHIELD_FAST_CHOICES, SHIELD_FAST_COLUMNS, STALL_CHOICES,
                            STALL_ESCAPES, VETO_REFERENCES, shield_columns_description, shield_fast_description,
                            stall_escape_description, stall_hold_description)
from jaxtrav.runs import write_json


def as_distilled(teacher, student):
    """The teacher acting with the V veto (drop and rise), the stall rule, its escape and the escape's hold, the
    acting configurations, the vetoes' plane and, where the teacher has the track shield, the shield's fast window of
    ``student``, as the DAgger labels were made."""
    from jaxtrav.distill.dagger import acting_record
    teacher = teacher.with_v_veto(student.v_veto_drop, student.v_veto_rise)
    teacher = teacher.with_stall(student.stall_speed, None if student.stall_speed is None else student.stall_current)
    if teacher.agent.shield:
        teacher = teacher.with_shield_fast(student.shield_fast is not None).with_shield_columns(student.shield_columns)
        teacher = teacher.with_shield_fast_columns(student.shield_fast_columns)
    rec = acting_record(student)
    return teacher.with_acting(rec["acting_configs"], rec["veto_reference"], rec["stall_escape"]).with_stall_hold(
        student.stall_hold)


def with_stall_flag(teacher, student, flag: str):
    """(teacher, student) both acting with the stall rule as ``--stall`` says (module docstring): ``run`` as
    the student's record, ``on`` with it, ``off`` without (a stall then drives nowhere: no escape, no hold); the
    networks are unchanged."""
    from jaxtrav.config import STALL_SPEED
    if flag not in STALL_CHOICES:
        raise ValueError(f"--stall: {flag!r}; expected one of {STALL_CHOICES}")
    recorded = student.stall_speed is not None
    speed = None if flag == "off" else student.stall_speed if flag == "run" or recorded else STALL_SPEED
    current = student.stall_current if recorded else float(teacher.cfg.agent.stall_current)   # N m
    student = dataclasses.replace(student, stall_speed=speed, stall_current=current,   # none without it:
                                  stall_escape=None if speed is None else student.stall_escape,
                                  stall_hold=None if speed is None else student.stall_hold)
    return teacher.with_stall(speed, current), student


def with_acting_flags(teacher, student, configs: str, reference: str, escape: str = "run", shield_fast: str = "run",
                      shield_columns: str = "run", shield_fast_columns: str = "run", stall_hold: str = "run"):
    """(teacher, student) both choosing among the configurations ``--acting-configs`` names, measuring the
    vetoes' heights from the plane ``--veto-reference`` names, driving a stall where ``--stall-escape`` says,
    holding that escape as ``--stall-hold`` says and shielding with the fast window as ``--shield-fast`` says
    (module docstring); the networks are unchanged. A bad value: ValueError naming its flag (or, for an escape
    outside the acting configurations, a hold out of range or the fast window without the shield, ConfigError
    naming its key)."""
    from jaxtrav.agents.runner import acting_indices, escape_index
    from jaxtrav.agents.trained import (acting_flag_values, shield_fast_flag_value, stall_escape_flag_value,
                                        stall_hold_flag_value)
    from jaxtrav.config import check_key
    from jaxtrav.distill.dagger import acting_record
    from jaxtrav.sensing.observation import shield_fast_speed
    rec = acting_record(student)
    names, ref = acting_flag_values(configs, reference, rec["acting_configs"], rec["veto_reference"])
    esc = stall_escape_flag_value(escape, rec["stall_escape"])
    if esc != "best" and student.stall_speed is None:
        raise ValueError(f"--stall-escape: {esc!r} is where the stall rule drives, and it is off (--stall on)")
    hold = stall_hold_flag_value(stall_hold, None if esc == "best" else student.stall_hold)   # run: under the escape
    if hold is not None and esc == "best":
        raise ValueError(f"--stall-hold: {stall_hold!r} holds the stall rule's escape, and there is none "
                         f"(--stall-escape U, with --stall on)")
    fast = shield_fast_flag_value(shield_fast, student.shield_fast is not None)
    if shield_fast == "on":
        check_key(student.shield and teacher.agent.shield, "agent.shield_fast",
                  "is the track shield's window at speed: the teacher or the student acts without the shield "
                  "(agent.track_shield)")
    if teacher.agent.shield:                     # run: as the record, where the teacher has the shield
        teacher = teacher.with_shield_fast(fast)
    if shield_columns not in ("run",) + SHIELD_COLUMNS:
        raise ValueError(f"--shield-columns: {shield_columns!r}; expected run, inner or outer")
    lay = student.layout
    columns = (student.shield_columns if shield_columns == "run" else None if shield_columns == "inner"
               else lay.outer_columns)
    if columns is not None:
        check_key(student.shield and teacher.agent.shield, "agent.shield_columns",
                  "chooses the track shield's columns: the teacher or the student acts without the shield")
    if teacher.agent.shield:
        teacher = teacher.with_shield_columns(columns)
    if shield_fast_columns not in ("run",) + SHIELD_FAST_COLUMNS:
        raise ValueError(f"--shield-fast-columns: {shield_fast_columns!r}; expected run, shield or wide")
    fast_columns = (None if not fast else student.shield_fast_columns if shield_fast_columns == "run"
                    else None if shield_fast_columns == "shield" else lay.wide_columns)
    if shield_fast_columns == "wide":
        check_key(fast, "agent.shield_fast_columns", "chooses the fast window's columns: it is off (--shield-fast on)")
    if teacher.agent.shield:
        teacher = teacher.with_shield_fast_columns(fast_columns)
    teacher = teacher.with_acting(names, ref, esc).with_stall_hold(hold)
    contact = None if ref == "tracks" else student.contact if student.contact is not None else teacher.agent.contact
    sim = teacher.cfg.sim      # on: the teacher's speed; run: the record's
    speed = (None if not fast else student.shield_fast if student.shield_fast is not None
             else shield_fast_speed(sim.sensing, sim.env.decision_dt))
    return teacher, dataclasses.replace(student, acting_configs=acting_indices(names), contact=contact,
                                        stall_escape=escape_index(esc), shield_fast=speed, shield_columns=columns,
                                        shield_fast_columns=fast_columns, stall_hold=hold)


def acting_line(student) -> str:
    """The acting configurations, the vetoes' plane and, when on, the shield's fast window: the printed header's
    second line."""
    configs = ("all four configurations" if student.acting_configs is None
               else "only " + ", ".join(CONFIG_NAMES[i] for i in student.acting_configs))
    plane = "the tracks' plane" if student.contact is None else "the lowest contact (the flipper angles')"
    fast = ("" if student.shield_fast is None
            else f"{shield_fast_description(True)} (above {student.shield_fast:g} m/s commanded)")
    outer = shield_columns_description(student.shield_columns is not None, student.shield_fast_columns is not None)
    return f"acting rule: {configs}; the vetoes' heights from {plane}{fast}{outer} (teacher and student alike)"


def stall_line(student) -> str:
    """Whether the stall rule was on, and at what: the printed header's first line."""
    if student.stall_speed is None:
        return "stall rule: off"
    from jaxtrav.agents.runner import escape_name
    escape = escape_name(student.stall_escape)
    return (f"stall rule: on (the configuration being driven left out while the speed is under "
            f"{student.stall_speed:g} of the commanded, a main track's current over {student.stall_current:g} N m "
            f"and every arm cell known{stall_escape_description(escape)}"
            f"{stall_hold_description(student.stall_hold, escape)}; teacher and student alike)")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxtrav.distill.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="a student run directory (checkpoints/RUN_student)")
    p.add_argument("--teacher", default=None, help="the teacher's run directory (default: the one it was distilled from)")
    p.add_argument("--suite", choices=["test", "val", "train"], default="test")
    p.add_argument("--per-family", type=int, default=8)
    p.add_argument("--terrain-seed", type=int, default=12345)
    p.add_argument("--seed", type=int, default=0, help="episode key")
    p.add_argument("--episodes-per-terrain", type=int, default=1)
    p.add_argument("--max-decisions", type=int, default=0, help="decisions per episode (0: the env's limit)")
    p.add_argument("--dynamics", choices=["nominal", "shifted"], default="nominal",
                   help="shifted: the robot, ground and sensing drawn outside the training ranges (sim.dynamics)")
    p.add_argument("--hazard-veto", choices=["on", "off"], default=None,
                   help="teacher and student act with or without the hazard veto (default: as configured)")
    p.add_argument("--stall", choices=STALL_CHOICES, default="run",
                   help="teacher and student act with the stall rule as the student's record says (run), with it "
                        "(on) or without it (off)")
    p.add_argument("--acting-configs", default="run",
                   help="teacher and student choose among the configurations as the student's record says (run), "
                        "all four (all), or the names given, separated by commas (I,L,U)")
    p.add_argument("--veto-reference", default="run", choices=("run",) + VETO_REFERENCES,
                   help="teacher and student measure the vetoes' heights as the student's record says (run), from "
                        "the main tracks' plane (tracks) or from the robot's lowest contact (contact)")
    p.add_argument("--stall-escape", default="run", choices=("run",) + STALL_ESCAPES,
                   help="teacher and student drive a stall as the student's record says (run), in the best other "
                        "configuration (best) or in the one named (unless stalled in it; needs the stall rule)")
    p.add_argument("--stall-hold", default="run",
                   help="teacher and student hold the stall escape as the student's record says (run), not at all "
                        "(off) or under a fraction of the commanded speed (in the escape's configuration, every arm "
                        "cell known and slower than that, a drive goes in the escape; needs an escape)")
    p.add_argument("--shield-fast", default="run", choices=SHIELD_FAST_CHOICES,
                   help="teacher and student shield with the fast window (above the commanded speed at which a "
                        "decision's travel exceeds the window, 0.4 m/s: the arm's last lines, any probeable cell "
                        "of a track's column there making it blind) as the student's record says (run), with it "
                        "(on; needs the track shield) or without it (off)")
    p.add_argument("--shield-fast-columns", default="run", choices=("run",) + SHIELD_FAST_COLUMNS,
                   help="teacher and student read the fast window on the DEM columns the student's record says "
                        "(run), the shield's own (shield) or every column but the centre line's (wide; needs the "
                        "fast window)")
    p.add_argument("--shield-columns", default="run", choices=("run",) + SHIELD_COLUMNS,
                   help="teacher and student shield on the DEM columns the student's record says (run), beside the "
                        "centre line (inner) or the outermost, under the flippers' contact lines (outer; needs the "
                        "track shield)")
    p.add_argument("--json", default=None)
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    from jaxtrav.agents.runner import EvalConfig
    from jaxtrav.distill.dagger import (
        DistillError,
        acting_record,
        format_retention,
        load_student,
        load_teacher,
        retention,
    )
    try:
        student, net, norm, rec = load_student(args.checkpoint)
        teacher = load_teacher(args.teacher or rec["teacher"]["run"],
                               0 if args.teacher else int(rec["teacher"].get("seed_index", 0)))
    except DistillError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.per_family < 1 or args.episodes_per_terrain < 1:
        print("error: --per-family and --episodes-per-terrain must be >= 1", file=sys.stderr)
        return 2
    teacher, student = with_stall_flag(as_distilled(teacher, student), student, args.stall)
    try:
        teacher, student = with_acting_flags(teacher, student, args.acting_configs, args.veto_reference,
                                             args.stall_escape, args.shield_fast, args.shield_columns,
                                             args.shield_fast_columns, args.stall_hold)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.hazard_veto is not None:
        teacher = teacher.with_hazard_veto(args.hazard_veto == "on")
        student = dataclasses.replace(student, veto_drop=teacher.agent.veto_drop)
    jaxtrav.enable_compilation_cache()
    ev = EvalConfig(suite=args.suite, per_family=args.per_family, terrain_seed=args.terrain_seed, seed=args.seed)
    t0 = time.time()
    res = retention(teacher.cfg.sim, ev, teacher, student, net, norm, args.max_decisions,
                    episodes_per_terrain=args.episodes_per_terrain, dynamics=args.dynamics)
    res["setup"] = {"teacher": teacher.run_dir, "student": str(args.checkpoint), "dynamics": args.dynamics,
                    "veto_drop": student.veto_drop, "v_veto_drop": student.v_veto_drop,
                    "v_veto_rise": student.v_veto_rise, "stall": student.stall_speed is not None,
                    "stall_speed": student.stall_speed,
                    "stall_current_nm": None if student.stall_speed is None else student.stall_current,
                    **{k: v for k, v in acting_record(student).items() if k != "contact"},
                    "stall_hold": student.stall_hold,
                    "shield_fast": student.shield_fast,
                    "shield_columns": None if student.shield_columns is None else list(student.shield_columns),
                    "shield_fast_columns": (None if student.shield_fast_columns is None
                                            else list(student.shield_fast_columns)),
                    "wall_s": round(time.time() - t0, 1)}
    print(stall_line(student))
    print(acting_line(student))
    print(format_retention(res))
    if args.json:
        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    import jaxtrav
    jaxtrav.configure_xla()  # before jax starts its backend
    sys.exit(main())
