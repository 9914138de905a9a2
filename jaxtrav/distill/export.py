"""Export a distilled student for on-robot inference.

    python -m jaxtrav.distill.export --checkpoint checkpoints/RUN_student --out DIR

writes into DIR:

    policy.onnx               the whole policy: raw input [N, n] (NaN allowed in the DEM heights) ->
                              q_configs [N, 4], gate [N], q_cells [N, n_arm], probe_mask [N, n_arm] (bool) and
                              action [N] (int64, the decision rule included); ONNX opset 17, float32
    policy.npz                the weights and the normalisation (layer{i}.weight [in, out], layer{i}.bias [out],
                              norm.clip_low / clip_high / shift / scale [n])
    policy.json               input features in order (name, unit, NaN meaning), the normalisation, the network,
                              the rule and eps (and the acting configurations, the V veto, the stall rule, where
                              it drives and the escape's hold, the hazard veto's drop, the track shield's cells and its fast window's, and
                              the lowest contact's geometry the vetoes' heights are measured from, if the teacher
                              acted with them), the action / configuration / cell names, the jaxtrav version and the
                              source checkpoint
    policy_test_vectors.npz   recorded raw inputs (from the student's own rollouts, NaN-heavy ones included) with
                              the JAX student's outputs: a check for any other runtime (``jaxtrav.deploy`` runs it)

The ONNX graph is built node by node with ``onnx.helper`` from the weights (IsNaN, Where, Max/Min, Sub, Div,
Concat, MatMul, Add, Relu, ArgMax, ...): the student is a small MLP, and building it directly keeps the graph
exactly the computation of ``jaxtrav.distill.student`` and ``jaxtrav.deploy`` with no converter in the way.
jax2onnx was not used: it would add about 18 packages (equinox, huggingface_hub, netron, ...) for a graph of
30 nodes. Needs ``pip install -e '.[export]'`` (onnx; onnxruntime for the parity check here).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import jaxtrav
from jaxtrav.config import CONFIG_NAMES
from jaxtrav.deploy import (   # numpy only: the runtime reads what this writes
    FORMAT,
    FORMAT_ACTING,
    FORMAT_NO_VETO,
    FORMAT_SHIELD,
    FORMAT_SHIELD_FAST,
    FORMAT_STALL,
    FORMAT_STALL_ESCAPE,
    FORMAT_STALL_HOLD,
    FORMAT_V_RISE,
    FORMAT_V_VETO,
)
OPSET = 17


def action_names(cell_names) -> list:
    return [f"drive_{c}" for c in CONFIG_NAMES] + ["STOP"] + [f"probe_{c}" for c in cell_names]


def stall_indices(lay) -> dict:
    """Where the stall rule reads the raw input x (:meth:`ObsSpec.input_stalled`), as policy.json's
    ``rule.stall`` gives them: indices into x of v_real and v_cmd, the main tracks' currents [2] and the
    configuration's one-hot [4] (CONFIG_NAMES order), and the arm cells' heights as a DEM slice [start, stop]."""
    names = lay.input_names()
    return {"v_real_index": names.index("v_real"), "v_cmd_index": names.index("v_cmd"),
            "current_indices": [names.index("cur_main_l"), names.index("cur_main_r")],
            "config_indices": [names.index(f"config_{c}") for c in CONFIG_NAMES],
            "dem_index": [lay.arm_dem_slice.start, lay.arm_dem_slice.stop]}


def angle_indices(lay) -> list:
    """Where the lowest contact's depth reads the raw input x: indices into x of the four flipper angles (rad,
    FLIPPERS order; :meth:`ObsSpec.input_flipper_angles`), as policy.json's ``rule.veto_reference`` gives them."""
    from jaxtrav.robot.mjcf import FLIPPERS
    names = lay.input_names()
    return [names.index(f"angle_{f}") for f in FLIPPERS]


def veto_reference(student) -> dict:
    """policy.json's ``rule.veto_reference`` (formats /7 and /8): the plane the vetoes' heights are measured from,
    with the lowest contact's geometry (m) and where its flipper angles are in the input."""
    c = student.contact
    if c is None:
        return {"plane": "tracks"}
    return {"plane": "contact", "roller_s": [float(v) for v in c.roller_s],
            "roller_excess": [float(v) for v in c.roller_excess], "signs": [float(v) for v in c.SIGNS],
            "angle_indices": angle_indices(student.layout),
            "what": "lift = max(0, max over flippers k and rollers j of signs[k] * sin(x[angle_indices[k]]) * "
                    "roller_s[j] + roller_excess[j]) m: the lowest contact's depth below the main tracks' plane "
                    "(roller_s: each flipper roller's distance from its hinge, roller_excess: its radius less the "
                    "main rollers'); the V veto and the hazard veto compare every known height plus lift"}


def shield_fast(student) -> dict:
    """policy.json's ``rule.shield.fast`` (format /9): the speed the commanded one must exceed (m/s, the margin of
    :func:`jaxtrav.sensing.observation.is_fast` included), where v_cmd is in the input, and the fast window's arm
    cells (:meth:`ObsSpec.fast_cells`: per track column, furthest first)."""
    from jaxtrav.sensing.observation import FAST_SPEED_MARGIN
    lay = student.layout
    return {"speed": float(student.shield_fast + FAST_SPEED_MARGIN), "v_cmd_index": lay.input_names().index("v_cmd"),
            "cells": [list(c) for c in lay.fast_cells(student.shield_columns if student.shield_fast_columns is None
                                                      else student.shield_fast_columns)],
            "what": "where x[v_cmd_index] > speed (m/s), the shield reads these cells as well as its own (the arm's "
                    "last lines, per column it reads, furthest first): a column of them is blind while any of its "
                    "cells is probeable, and where one is, a drive becomes a probe of the first probeable cell of "
                    "the first such column"}


def _trained_under(record: dict) -> dict:
    """The robot and sensing the policy was trained under: the nominal values and, with domain
    randomisation, the ranges every training episode drew from (a record without dynamics: nominal)."""
    sim = record.get("teacher", {}).get("config", {}).get("sim", {})
    dyn = record.get("dynamics") or sim.get("dynamics") or {"draw": "nominal"}
    robot, sens, env = sim.get("robot", {}), sim.get("sensing", {}), sim.get("env", {})
    out = {"draw": dyn["draw"],
           "nominal": {"friction": robot.get("friction"), "body_mass_kg": robot.get("body_mass"),
                       "flipper_mass_kg": robot.get("flipper_mass"), "flipper_kp": robot.get("flipper_kp"),
                       "flipper_torque_nm": {c: [v.get("front_torque"), v.get("rear_torque")]
                                             for c, v in robot.get("configs", {}).items()},
                       "roller_kv": robot.get("track_kv"), "roller_torque_nm": robot.get("track_torque"),
                       "laser_noise_m": sens.get("height_noise"), "probe_noise_m": sens.get("probe_noise"),
                       "speed_range_m_s": env.get("speed_range")}}
    if dyn["draw"] != "nominal":
        out["ranges"] = dyn["train"]
        out["ranges_are"] = ("friction, body_mass, flipper_mass, servo_torque, servo_gain, roller: scales of the "
                             "nominal values; com_x, com_y (m), laser_noise, probe_noise (m), laser_dropout, "
                             "reflect_return (probabilities), speed (m/s), delay (s): values")
        out["reflect_none"] = dyn.get("reflect_none", 0.0)   # share of draws whose foil returned nothing
    return out


def policy_meta(student, norm: dict, record: dict, source: str) -> dict:
    """The policy.json content."""
    lay = student.layout
    feats = lay.input_features()
    n_conf = len(CONFIG_NAMES)
    cells = lay.cell_names()
    arm = lay.arm_dem_slice
    sens = record.get("sensing", {})
    acting = student.acting_configs is not None or student.contact is not None
    escape = None if student.stall_escape is None else CONFIG_NAMES[student.stall_escape]
    return {
        "format": (FORMAT_STALL_HOLD if student.stall_hold is not None
                   else FORMAT_SHIELD_FAST if student.shield_fast is not None
                   else FORMAT_STALL_ESCAPE if escape is not None else FORMAT_ACTING if acting
                   else FORMAT_STALL if student.stall_speed is not None
                   else FORMAT_V_RISE if student.v_veto_rise is not None else FORMAT_V_VETO if student.v_veto
                   else FORMAT_SHIELD if student.shield
                   else FORMAT if student.veto_drop is not None else FORMAT_NO_VETO),
        "jaxtrav_version": jaxtrav.__version__,
        "source_checkpoint": str(source),
        "teacher": record.get("teacher", {}).get("run"),
        "teacher_seed": record.get("teacher", {}).get("seed"),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        # The robot and sensing of the teacher's training and the DAgger data: draw "nominal" is one robot
        # and sensor; "train", every episode drawn from "ranges".
        "trained_under": _trained_under(record),
        "input": {
            "name": "sense", "dtype": "float32", "shape": ["batch", lay.n_inputs],
            "features": feats,
            "names": [f["name"] for f in feats],
            "blocks": {"dem_heights": [0, lay.n_dem], "arm_failed": [lay.failed_slice.start, lay.failed_slice.stop],
                       "proprio": [lay.proprio_slice.start, lay.proprio_slice.stop]},
            "dem": {"lines": lay.lines, "cols": lay.cols, "cell_m": sens.get("dem_cell"),
                    "order": "line-major; line 1 is the rearmost, lines from front_first_line on lie ahead; "
                             "column 1 is on the left; heights relative to the robot's ground plane (flat ground "
                             "under a level robot reads 0)",
                    "front_first_line": sens.get("front_first_line")},
            "nan": "allowed only in dem_heights (an unknown cell); anywhere else the input is invalid",
        },
        "normalisation": {
            "formula": "v = where(isnan(x), 0, (clip(x, clip_low, clip_high) - shift) / scale); "
                       "unknown = float(isnan(x[dem_heights]))",
            "clip_low": [float(v) for v in norm["clip_low"]],
            "clip_high": [float(v) for v in norm["clip_high"]],
            "shift": [float(v) for v in norm["shift"]],
            "scale": [float(v) for v in norm["scale"]],
        },
        "network": {
            "input": "concat(v [n_inputs], unknown [n_dem])",
            "sizes": student.sizes(), "activation": "relu (hidden layers), linear output",
            "params": student.n_params(),
            "weights": "policy.npz: layer{i}.weight [in, out], layer{i}.bias [out]; y = x @ W + b",
            "outputs": {"q_configs": [0, n_conf], "gate": [n_conf, n_conf + 1],
                        "q_cells": [n_conf + 1, n_conf + 1 + lay.n_arm]},
        },
        "rule": {
            "eps": float(student.eps),
            "probe_mask": "isnan(x[arm cells' heights]) and x[arm_failed] < 0.5",
            "text": "probe argmax over probeable cells of q_cells if gate >= eps and some cell is probeable; "
                    "else drive on in argmax q_configs if max q_configs > 0; else STOP (ties: the first index)"
                    + ("" if student.acting_configs is None else
                       "; only the configurations acting_configs are in that argmax and max")
                    + ("" if not student.v_veto else
                       "; where a known height of v_veto.dem_index lies below -v_veto.drop or above v_veto.rise "
                       "(null: no bound that way), the configuration v_veto.configuration is left out of that "
                       "argmax and max")
                    + ("" if student.stall_speed is None else
                       "; where x[stall.v_real_index] < stall.speed_fraction * x[stall.v_cmd_index], "
                       "max(x[stall.current_indices]) > stall.current and every height of stall.dem_index is known, "
                       "the configuration k with x[stall.config_indices[k]] > 0.5 is left out of that argmax and "
                       "max too")
                    + ("" if escape is None else
                       "; there, unless x[stall.config_indices[e]] > 0.5 for e = stall.escape or e is already out, "
                       "every configuration but e is left out too and e takes the largest value left (max unchanged)")
                    + ("" if student.stall_hold is None else
                       "; and where x[stall.config_indices[e]] > 0.5, every height of stall.dem_index is known and "
                       "x[stall.v_real_index] < stall.hold * x[stall.v_cmd_index] (stalled or not), every "
                       "configuration but e is left out and e takes the larger of the largest value left and its own "
                       "value before the stall rule")
                    + ("" if student.veto_drop is None else
                       "; then the hazard veto: a drive becomes STOP if some arm cell has x[arm_failed] >= 0.5 or "
                       "a known height below -veto_drop")
                    + ("" if not student.shield else
                       "; then the track shield: a drive becomes a probe of shield.cells[j][0] for the first "
                       "track column j whose cells shield.cells[j] are all probeable")
                    + ("" if student.shield_fast is None else
                       "; but where x[shield.fast.v_cmd_index] > shield.fast.speed, instead: a drive becomes a "
                       "probe of the first probeable cell of shield.fast.cells[j] (in its order) for the first track "
                       "column j with one")
                    + ("" if student.contact is None else
                       "; the V veto and the hazard veto compare every known height plus veto_reference's lift "
                       "(the heights from the robot's lowest contact)"),
            "acting_configs": (None if student.acting_configs is None
                               else [CONFIG_NAMES[i] for i in student.acting_configs]),
            "veto_reference": veto_reference(student) if acting or escape is not None else None,
            "v_veto": None if not student.v_veto else {
                "configuration": "V", "drop": None if student.v_veto_drop is None else float(student.v_veto_drop),
                **({} if student.v_veto_rise is None else {"rise": float(student.v_veto_rise)}),
                "dem_index": [lay.ahead_slice.start, lay.ahead_slice.stop],
                "lines": [lay.body_line, lay.arm_last_line],
                "what": "DEM heights (flat, line-major) of the lines from the body centre's to the arm's last"},
            "stall": None if student.stall_speed is None else {
                "speed_fraction": float(student.stall_speed), "current": float(student.stall_current),
                **stall_indices(lay), **({} if escape is None else {"escape": escape}),
                **({} if student.stall_hold is None else {"hold": float(student.stall_hold)}),
                "what": "indices into the input: the last decision's speed and the commanded one (m/s), the main "
                        "tracks' currents (N m; current is in N m too), the configuration being driven (one-hot), "
                        "and the arm cells' heights (dem_index: DEM slice), all of which must be known"},
            "veto_drop": None if student.veto_drop is None else float(student.veto_drop),
            "shield": None if not student.shield else {
                "cells": [list(c) for c in lay.shield_cells(student.shield_columns, first_line=student.shield_line,
                                                            probe=student.shield_probe)],
                "columns": [int(c) + 1 for c in (lay.track_columns if student.shield_columns is None
                                                 else student.shield_columns)],
                "first_line": lay.shield_first_line(student.shield_line),
                "probe": student.shield_probe,
                **({} if student.shield_fast is None else {"fast": shield_fast(student)}),
                "what": "arm cell indices per track column (DEM columns, 1-based) of the DEM lines from first_line "
                        "on, the one probed first (the nearest line, or the furthest: probe)"},
            "arm_cells_dem_index": [arm.start, arm.stop],
        },
        "configurations": list(CONFIG_NAMES),
        "cells": [{"index": k, "name": c, "line": int(c[1:3]), "col": int(c.split("_c")[1]),
                   "dem_index": arm.start + k, "action": n_conf + 1 + k} for k, c in enumerate(cells)],
        "actions": action_names(cells),
        "onnx": {"file": "policy.onnx", "opset": OPSET, "input": "sense",
                 "outputs": ["q_configs", "gate", "q_cells", "probe_mask", "action"]},
    }


def build_onnx(student, net: dict, norm: dict):
    """The ONNX ModelProto of the student and the rule."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    lay = student.layout
    n, nd, na = lay.n_inputs, lay.n_dem, lay.n_arm
    n_conf = len(CONFIG_NAMES)
    f32 = lambda a: np.asarray(a, np.float32)
    i64 = lambda a: np.asarray(a, np.int64)
    inits = {"clip_low": f32(norm["clip_low"]), "clip_high": f32(norm["clip_high"]), "shift": f32(norm["shift"]),
             "scale": f32(norm["scale"]), "zero": f32(0.0), "half": f32(0.5), "eps": f32(student.eps),
             "neg_inf": f32(-np.inf), "stop": i64(n_conf), "first_probe": i64(n_conf + 1)}
    for i, layer in enumerate(net["layers"]):
        inits[f"W{i}"] = f32(layer["w"])
        inits[f"b{i}"] = f32(layer["b"])

    slices = {"dem": (0, nd), "arm": (lay.arm_dem_slice.start, lay.arm_dem_slice.stop),
              "failed": (lay.failed_slice.start, lay.failed_slice.stop)}
    inits["split"] = i64([n_conf, 1, na])
    for k, (a, b) in slices.items():
        inits[f"{k}_start"], inits[f"{k}_end"] = i64([a]), i64([b])
    inits["ax1"] = i64([1])
    N = helper.make_node
    nodes = [
        N("IsNaN", ["sense"], ["nan"]),
        N("Max", ["sense", "clip_low"], ["x_lo"]),
        N("Min", ["x_lo", "clip_high"], ["x_clip"]),
        N("Sub", ["x_clip", "shift"], ["x_sub"]),
        N("Div", ["x_sub", "scale"], ["x_norm"]),
        N("Where", ["nan", "zero", "x_norm"], ["v"]),
        N("Slice", ["nan", "dem_start", "dem_end", "ax1"], ["nan_dem"]),
        N("Cast", ["nan_dem"], ["unknown"], to=TensorProto.FLOAT),
        N("Concat", ["v", "unknown"], ["h0"], axis=1),
    ]
    n_layers = len(net["layers"])
    for i in range(n_layers):
        nodes.append(N("MatMul", [f"h{i}", f"W{i}"], [f"mm{i}"]))
        last = i == n_layers - 1
        nodes.append(N("Add", [f"mm{i}", f"b{i}"], ["out" if last else f"pre{i}"]))
        if not last:
            nodes.append(N("Relu", [f"pre{i}"], [f"h{i + 1}"]))
    nodes += [
        N("Split", ["out", "split"], ["q_configs", "gate2", "q_cells"], axis=1),
        N("Squeeze", ["gate2", "ax1"], ["gate"]),
    ]
    stall = student.stall_speed is not None
    choice = "q_configs"               # what the rule's argmax reads, after each filter on the choice
    if student.acting_configs is not None:
        # the acting configurations: the others' values at -inf, out of the rule's choice, before the V veto
        inits["acting"] = np.asarray([c in student.acting_configs for c in range(n_conf)], bool)
        nodes.append(N("Where", ["acting", "q_configs", "neg_inf"], ["q_acting"]))
        choice = "q_acting"
    lifted = student.contact is not None and (student.v_veto or student.veto_drop is not None)
    if lifted:
        # the lowest contact's depth below the tracks' plane from the flipper angles, [batch, 1] m >= 0: both
        # vetoes compare the known heights plus it
        c = student.contact
        inits["angle_indices"] = i64(angle_indices(lay))
        inits["contact_signs"], inits["ax2"] = f32(c.SIGNS), i64([2])
        inits["roller_s"], inits["roller_excess"] = f32(c.roller_s), f32(c.roller_excess)
        nodes += [
            N("Gather", ["sense", "angle_indices"], ["flipper_angles"], axis=1),       # [batch, 4] rad
            N("Sin", ["flipper_angles"], ["flipper_sin"]),
            N("Mul", ["flipper_sin", "contact_signs"], ["flipper_down"]),
            N("Unsqueeze", ["flipper_down", "ax2"], ["flipper_down3"]),               # [batch, 4, 1]
            N("Mul", ["flipper_down3", "roller_s"], ["roller_down"]),                 # [batch, 4, rollers]
            N("Add", ["roller_down", "roller_excess"], ["roller_reach"]),
            N("ReduceMax", ["roller_reach"], ["flipper_reach"], axes=[2], keepdims=0),  # [batch, 4]
            N("ReduceMax", ["flipper_reach"], ["reach"], axes=[1], keepdims=1),       # [batch, 1]
            N("Max", ["reach", "zero"], ["lift"]),
        ]
    if student.v_veto:
        # the V veto: V's value at -inf (out of the rule's choice) where a known cell ahead lies below -drop
        # or above rise; comparisons are False where NaN (unknown)
        ahead = lay.ahead_slice
        inits["ahead_start"], inits["ahead_end"] = i64([ahead.start]), i64([ahead.stop])
        inits["v_column"] = np.asarray([c == "V" for c in CONFIG_NAMES], bool)
        if lifted:
            nodes += [N("Slice", ["sense", "ahead_start", "ahead_end", "ax1"], ["ahead_sensed"]),
                      N("Add", ["ahead_sensed", "lift"], ["ahead_h"])]
        else:
            nodes.append(N("Slice", ["sense", "ahead_start", "ahead_end", "ax1"], ["ahead_h"]))
        both = student.v_veto_drop is not None and student.v_veto_rise is not None
        if student.v_veto_drop is not None:
            inits["neg_v_drop"] = f32(-student.v_veto_drop)
            nodes.append(N("Less", ["ahead_h", "neg_v_drop"], ["ahead_low" if both else "ahead_deep"]))
        if student.v_veto_rise is not None:
            inits["v_rise"] = f32(student.v_veto_rise)
            nodes.append(N("Greater", ["ahead_h", "v_rise"], ["ahead_high" if both else "ahead_deep"]))
        if both:
            nodes.append(N("Or", ["ahead_low", "ahead_high"], ["ahead_deep"]))
        nodes += [
            N("Cast", ["ahead_deep"], ["ahead_deep_f"], to=TensorProto.FLOAT),
            N("ReduceMax", ["ahead_deep_f"], ["deep_f"], axes=[1], keepdims=1),   # [batch, 1]
            N("Greater", ["deep_f", "zero"], ["deep"]),
            N("And", ["deep", "v_column"], ["v_out"]),                          # [batch, n_conf]
            N("Where", ["v_out", "neg_inf", choice], ["q_v"]),
        ]
        choice = "q_v"
    unstalled = choice                 # the choice as the stall rule finds it (the escape's hold reads it)
    if stall:
        # the stall rule: the configuration being driven at -inf while slower than the speed fraction of the
        # commanded speed, a main track's current above the stall current and every arm cell known
        ix = stall_indices(lay)
        inits["stall_speed"], inits["stall_current"] = f32(student.stall_speed), f32(student.stall_current)
        inits["v_real_index"], inits["v_cmd_index"] = i64([ix["v_real_index"]]), i64([ix["v_cmd_index"]])
        inits["current_indices"], inits["config_indices"] = i64(ix["current_indices"]), i64(ix["config_indices"])
        inits["stall_start"], inits["stall_end"] = i64(ix["dem_index"][:1]), i64(ix["dem_index"][1:])
        nodes += [
            N("Gather", ["sense", "v_real_index"], ["v_real"], axis=1),                # [batch, 1]
            N("Gather", ["sense", "v_cmd_index"], ["v_cmd"], axis=1),
            N("Mul", ["stall_speed", "v_cmd"], ["v_slow"]),
            N("Less", ["v_real", "v_slow"], ["slow"]),
            N("Gather", ["sense", "current_indices"], ["main_current"], axis=1),      # [batch, 2]
            N("ReduceMax", ["main_current"], ["main_current_max"], axes=[1], keepdims=1),
            N("Greater", ["main_current_max", "stall_current"], ["pushing"]),
            N("Slice", ["nan", "stall_start", "stall_end", "ax1"], ["stall_unknown"]),
            N("Cast", ["stall_unknown"], ["stall_unknown_f"], to=TensorProto.FLOAT),
            N("ReduceMax", ["stall_unknown_f"], ["some_unknown"], axes=[1], keepdims=1),
            N("Less", ["some_unknown", "half"], ["all_known"]),
            N("And", ["slow", "pushing"], ["slow_pushing"]),
            N("And", ["slow_pushing", "all_known"], ["stalled"]),                     # [batch, 1]
            N("Gather", ["sense", "config_indices"], ["config_onehot"], axis=1),      # [batch, n_conf]
            N("Greater", ["config_onehot", "half"], ["driving"]),
            N("And", ["stalled", "driving"], ["stall_out"]),
            N("Where", ["stall_out", "neg_inf", choice], ["q_stall"]),
        ]
        choice = "q_stall"
    if stall and student.stall_escape is not None:
        # the stall rule's escape: where stalled, not in the escape and the escape still finite, it alone keeps a
        # value, the best left (drive or stop unchanged)
        e = student.stall_escape
        inits["escape_index"] = i64([e])
        inits["escape_column"] = np.arange(n_conf) == e
        nodes += [
            N("Gather", ["config_onehot", "escape_index"], ["in_escape_f"], axis=1),     # [batch, 1]
            N("LessOrEqual", ["in_escape_f", "half"], ["not_in_escape"]),
            N("Gather", [choice, "escape_index"], ["q_escape"], axis=1),
            N("Sub", ["q_escape", "q_escape"], ["q_escape_0"]),     # 0 where finite, NaN at an infinity
            N("Equal", ["q_escape_0", "zero"], ["escape_finite"]),
            N("And", ["stalled", "not_in_escape"], ["stalled_elsewhere"]),
            N("And", ["stalled_elsewhere", "escape_finite"], ["escape_out"]),
            N("ReduceMax", [choice], ["q_stall_max"], axes=[1], keepdims=1),           # [batch, 1]
            N("Where", ["escape_column", "q_stall_max", "neg_inf"], ["q_only_escape"]),   # [batch, n_conf]
            N("Where", ["escape_out", "q_only_escape", choice], ["q_escape_to"]),
        ]
        choice = "q_escape_to"
    if stall and student.stall_escape is not None and student.stall_hold is not None:
        # the escape's hold: in the escape, every arm cell known and slower than the hold's fraction of the commanded
        # speed, the escape alone keeps a value, the larger of the best left and its own before the stall rule
        inits["hold_speed"] = f32(student.stall_hold)
        nodes += [
            N("Mul", ["hold_speed", "v_cmd"], ["v_hold"]),
            N("Less", ["v_real", "v_hold"], ["hold_slow"]),                            # [batch, 1]
            N("Greater", ["in_escape_f", "half"], ["in_escape"]),
            N("And", ["in_escape", "all_known"], ["in_escape_known"]),
            N("Gather", [unstalled, "escape_index"], ["q_escape_own"], axis=1),        # [batch, 1]
            N("Sub", ["q_escape_own", "q_escape_own"], ["q_escape_own_0"]),  # 0 where finite, NaN at an infinity
            N("Equal", ["q_escape_own_0", "zero"], ["escape_own_finite"]),
            N("And", ["in_escape_known", "hold_slow"], ["held_slow"]),
            N("And", ["held_slow", "escape_own_finite"], ["held"]),
            N("ReduceMax", [choice], ["q_hold_max"], axes=[1], keepdims=1),
            N("Max", ["q_hold_max", "q_escape_own"], ["q_hold_best"]),
            N("Where", ["escape_column", "q_hold_best", "neg_inf"], ["q_only_held"]),   # [batch, n_conf]
            N("Where", ["held", "q_only_held", choice], ["q_held"]),
        ]
        choice = "q_held"
    nodes += [
        # the rule
        N("Slice", ["nan", "arm_start", "arm_end", "ax1"], ["arm_unknown"]),
        N("Slice", ["sense", "failed_start", "failed_end", "ax1"], ["failed"]),
        N("Less", ["failed", "half"], ["not_failed"]),
        N("And", ["arm_unknown", "not_failed"], ["probe_mask"]),
        N("Where", ["probe_mask", "q_cells", "neg_inf"], ["q_cells_masked"]),
        N("ReduceMax", ["q_cells_masked"], ["q_cells_max"], axes=[1], keepdims=0),
        N("Greater", ["q_cells_max", "neg_inf"], ["can_probe"]),          # = any(probe_mask): q_cells is finite
        N("GreaterOrEqual", ["gate", "eps"], ["gate_fires"]),
        N("And", ["gate_fires", "can_probe"], ["probe"]),
        N("ArgMax", ["q_cells_masked"], ["cell"], axis=1, keepdims=0),
        N("Add", ["cell", "first_probe"], ["probe_action"]),
        N("ArgMax", [choice], ["best"], axis=1, keepdims=0),
        N("ReduceMax", [choice], ["q_max"], axes=[1], keepdims=0),
        N("Greater", ["q_max", "zero"], ["drive"]),
        N("Where", ["drive", "best", "stop"], ["drive_or_stop"]),
        N("Where", ["probe", "probe_action", "drive_or_stop"], ["rule_action" if student.veto_drop is not None
                                                                else "unshielded_action" if student.shield
                                                                else "action"]),
    ]
    if student.veto_drop is not None:
        # the hazard veto: a drive (action < STOP) becomes STOP at a failed probe or a known cell below -drop
        inits["neg_drop"] = f32(-student.veto_drop)
        nodes += [
            N("Slice", ["sense", "arm_start", "arm_end", "ax1"], ["arm_sensed" if lifted else "arm_h"]),
            *([N("Add", ["arm_sensed", "lift"], ["arm_h"])] if lifted else []),
            N("Less", ["arm_h", "neg_drop"], ["arm_deep"]),                   # False where NaN (unknown)
            N("GreaterOrEqual", ["failed", "half"], ["arm_failed"]),        # as the runtimes: NaN is not failed
            N("Or", ["arm_deep", "arm_failed"], ["arm_hazard"]),
            N("Cast", ["arm_hazard"], ["arm_hazard_f"], to=TensorProto.FLOAT),
            N("ReduceMax", ["arm_hazard_f"], ["hazard_f"], axes=[1], keepdims=0),
            N("Greater", ["hazard_f", "zero"], ["hazard"]),
            N("Less", ["rule_action", "stop"], ["is_drive"]),
            N("And", ["is_drive", "hazard"], ["vetoed"]),
            N("Where", ["vetoed", "stop", "rule_action"], ["unshielded_action" if student.shield else "action"]),
        ]
    if student.shield:
        # the track shield: a drive becomes a probe of the first blind track column's first cell (probe order)
        cells = np.asarray(lay.shield_cells(student.shield_columns, first_line=student.shield_line,
                                            probe=student.shield_probe), np.int64)          # [C, lines]
        inits["shield_cells"], inits["shield_first"] = i64(cells), i64(cells[:, 0])
        fast = student.shield_fast is not None
        nodes += [
            N("Gather", ["probe_mask", "shield_cells"], ["col_mask"], axis=1),     # [batch, C, lines]
            N("Cast", ["col_mask"], ["col_mask_f"], to=TensorProto.FLOAT),
            N("ReduceMin", ["col_mask_f"], ["col_blind"], axes=[2], keepdims=0),  # [batch, C]: all probeable
            N("ReduceMax", ["col_blind"], ["blind_f"], axes=[1], keepdims=0),
            N("ArgMax", ["col_blind"], ["first_col"], axis=1, keepdims=0),        # ties: the first column
            N("Gather", ["shield_first", "first_col"], ["window_cell" if fast else "shield_cell"], axis=0),
        ]
        if fast:
            # the fast window above the speed: the first probeable of its cells, column by column (furthest
            # first), lies in the first column with one
            f = shield_fast(student)
            inits["fast_cells"] = i64(np.asarray(f["cells"]).reshape(-1))                  # [C * lines]
            inits["fast_v_cmd_index"], inits["fast_speed"] = i64(f["v_cmd_index"]), f32(f["speed"])
            nodes += [
                N("Gather", ["sense", "fast_v_cmd_index"], ["fast_v_cmd"], axis=1),     # [batch]
                N("Greater", ["fast_v_cmd", "fast_speed"], ["fast"]),
                N("Gather", ["probe_mask", "fast_cells"], ["fast_mask"], axis=1),       # [batch, C * lines]
                N("Cast", ["fast_mask"], ["fast_mask_f"], to=TensorProto.FLOAT),
                N("ReduceMax", ["fast_mask_f"], ["fast_any_f"], axes=[1], keepdims=0),
                N("ArgMax", ["fast_mask_f"], ["fast_first"], axis=1, keepdims=0),     # ties: the first cell
                N("Gather", ["fast_cells", "fast_first"], ["fast_cell"], axis=0),
                N("Greater", ["fast_any_f", "zero"], ["fast_any"]),
                N("And", ["fast", "fast_any"], ["fast_use"]),                           # as well as the window
                # on the floats: onnxruntime has no Where on bool
                N("Where", ["fast_use", "fast_any_f", "blind_f"], ["fast_blind_f"]),
                N("Max", ["fast_blind_f", "blind_f"], ["shield_blind_f"]),
                N("Where", ["fast_use", "fast_cell", "window_cell"], ["shield_cell"]),
            ]
        nodes += [
            N("Greater", ["shield_blind_f" if fast else "blind_f", "zero"], ["blind"]),
            N("Add", ["shield_cell", "first_probe"], ["shield_action"]),
            N("Less", ["unshielded_action", "stop"], ["drives"]),
            N("And", ["drives", "blind"], ["shielded"]),
            N("Where", ["shielded", "shield_action", "unshielded_action"], ["action"]),
        ]
    inp = helper.make_tensor_value_info("sense", TensorProto.FLOAT, ["batch", n])
    outs = [helper.make_tensor_value_info("q_configs", TensorProto.FLOAT, ["batch", n_conf]),
            helper.make_tensor_value_info("gate", TensorProto.FLOAT, ["batch"]),
            helper.make_tensor_value_info("q_cells", TensorProto.FLOAT, ["batch", na]),
            helper.make_tensor_value_info("probe_mask", TensorProto.BOOL, ["batch", na]),
            helper.make_tensor_value_info("action", TensorProto.INT64, ["batch"])]
    graph = helper.make_graph(nodes, "jaxtrav_student", [inp], outs,
                              initializer=[numpy_helper.from_array(v, k) for k, v in inits.items()])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="jaxtrav",
                              producer_version=jaxtrav.__version__)
    model.ir_version = 8
    model.doc_string = ("jaxtrav distilled student: raw sensed vector (NaN = unknown DEM cell) -> Q of the "
                        "configurations, NaN gate, probe-cell Q, probe mask and the decision; see policy.json")
    onnx.checker.check_model(model, full_check=True)
    return model


def onnx_session(path, threads: int = 1):
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.log_severity_level = 3
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def export(checkpoint, out, log=print, with_onnx: bool = True) -> dict:
    """Write the files; returns {"files": [...], "parity": {...}} (parity of numpy and onnxruntime against
    the JAX student on the test vectors; onnxruntime where installed). ``with_onnx=False`` skips
    policy.onnx (the numpy runtime needs only policy.npz and policy.json)."""
    from jaxtrav.distill.dagger import load_student
    from jaxtrav.distill.student import flat_arrays
    checkpoint, out = Path(checkpoint), Path(out)
    student, net, norm, record = load_student(checkpoint)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    if with_onnx:
        import onnx
        onnx.save(build_onnx(student, net, norm), str(out / "policy.onnx"))
        files.append("policy.onnx")
    np.savez(out / "policy.npz", **flat_arrays(net, norm))
    (out / "policy.json").write_text(json.dumps(policy_meta(student, norm, record, checkpoint), indent=1))
    files += ["policy.npz", "policy.json"]
    x = _test_inputs(student, checkpoint)
    ref = _jax_outputs(student, net, norm, x)
    np.savez(out / "policy_test_vectors.npz", x=x, **ref)
    files.append("policy_test_vectors.npz")
    parity = check_parity(out, x, ref)
    log(f"exported {checkpoint} ({student.n_params()} parameters) to {out}/: {', '.join(files)}")
    for k, v in parity.items():
        log(f"  parity {k}: {v}")
    return {"files": [str(out / f) for f in files], "parity": parity}


def _test_inputs(student, checkpoint: Path) -> np.ndarray:
    """The checkpoint's recorded inputs, plus synthetic ones: random, all-unknown DEM, nothing unknown, and
    in U over known steps whose vetoes differ by the plane their heights are measured from; with a stall escape,
    stalled in every configuration too; with its hold, slow in every configuration about the hold's speed too; with
    the shield's fast window, about its speed too."""
    from jaxtrav.distill.testvec import fast_inputs, held_inputs, posed_inputs, stalled_inputs, synthetic_inputs
    rec = checkpoint / "recorded_inputs.npz"
    parts = []
    if rec.exists():
        with np.load(rec) as z:
            parts.append(np.asarray(z["x"], np.float32))
    parts += [synthetic_inputs(student.layout, 64, seed=0), posed_inputs(student.layout, 32, seed=0)]
    if student.stall_escape is not None:   # the inputs where the escape acts; without one they add nothing
        parts.append(stalled_inputs(student.layout, 32, seed=0))
    if student.stall_hold is not None:     # the inputs where the hold acts, stalled or not
        parts.append(held_inputs(student.layout, 40, seed=0, hold=student.stall_hold))
    if student.shield_fast is not None:    # the inputs where the fast window acts; the recorded ones are slower
        parts.append(fast_inputs(student.layout, 64, seed=0))
    return np.concatenate(parts)


def _jax_outputs(student, net, norm, x) -> dict:
    import jax
    import jax.numpy as jnp

    q, g, qc, m = jax.device_get(student.heads(net, norm, jnp.asarray(x)))
    return {"q_configs": np.asarray(q), "gate": np.asarray(g), "q_cells": np.asarray(qc), "probe_mask": np.asarray(m),
            "action": np.asarray(student.act(net, norm, jnp.asarray(x)))}


def check_parity(out: Path, x: np.ndarray, ref: dict) -> dict:
    """Max abs differences to the JAX outputs ``ref`` and decision agreement, for the numpy runtime and (if
    installed) onnxruntime."""
    from jaxtrav.deploy import Policy
    res = {}
    pol = Policy.load(out)
    got = pol.forward(x)
    res["numpy"] = _compare(got, ref)
    if not (out / "policy.onnx").exists():
        return res
    try:
        sess = onnx_session(out / "policy.onnx")
    except ImportError:
        res["onnxruntime"] = "not installed (pip install -e '.[export]')"
        return res
    names = [o.name for o in sess.get_outputs()]
    vals = dict(zip(names, sess.run(None, {"sense": x})))
    res["onnxruntime"] = _compare(vals, ref)
    return res


PARITY_TOL = 1e-5   # the largest output error a runtime may show, relative to the outputs' scale (_compare)


def _compare(got: dict, ref: dict) -> dict:
    """A runtime's outputs against the JAX student's: the largest absolute error, and the largest relative to
    the outputs' scale in that input, max(1, max |q_configs|, |gate|, |q_cells| there) (what PARITY_TOL bounds:
    all three come out of one last layer, whose float32 sums, once they reach values in the tens, differ by a few
    of their ulps, 1e-5 or more, in every output), and whether actions and probe masks are the same."""
    keys = ("q_configs", "gate", "q_cells")
    flat = lambda d: np.concatenate([np.asarray(d[k], np.float64).reshape(len(d[k]), -1) for k in keys], axis=1)
    diff, out = np.abs(flat(got) - flat(ref)), np.abs(flat(ref))              # [N, 30]
    err = float(np.max(diff))
    rel = float(np.max(diff / np.maximum(1.0, out.max(axis=1, keepdims=True))))
    return {"max_abs_err": err, "max_rel_err": rel,
            "same_actions": bool(np.array_equal(np.asarray(got["action"]), ref["action"])),
            "same_probe_mask": bool(np.array_equal(np.asarray(got["probe_mask"]), ref["probe_mask"])),
            "n": len(ref["action"])}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxtrav.distill.export",
                                description="export a distilled student: policy.onnx, policy.npz, policy.json")
    p.add_argument("--checkpoint", required=True, help="a student run directory (checkpoints/RUN_student)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--json", default=None, help="also write the result (files, parity) as JSON here")
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    from jaxtrav.distill.dagger import DistillError
    try:
        import onnx  # noqa: F401
    except ImportError:
        print("error: exporting needs onnx: pip install -e '.[export]'", file=sys.stderr)
        return 2
    try:
        res = export(args.checkpoint, args.out)
    except DistillError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    bad = [k for k, v in res["parity"].items() if isinstance(v, dict)
           and (v["max_rel_err"] > PARITY_TOL or not v["same_actions"] or not v["same_probe_mask"])]
    if bad:
        print(f"error: parity check failed for {bad}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    import jaxtrav
    jaxtrav.configure_xla()  # before jax starts its backend
    sys.exit(main())
