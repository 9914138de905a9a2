"""Export and the numpy runtime: the JAX student, onnxruntime and jaxtrav.deploy agree to 1e-5 and decide the
same on random and recorded inputs (NaN-heavy ones included); the runtime imports neither jax nor flax and
rejects wrong shapes and dtypes clearly."""
import dataclasses
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrav.agents.qat import decide
from jaxtrav.agents.runner import lowest_contact
from jaxtrav.config import STALL_CURRENT, STALL_SPEED, SimConfig, to_dict
from jaxtrav.deploy import Policy, PolicyFormatError
from jaxtrav.distill.dagger import acting_record, save_student
from jaxtrav.distill.export import angle_indices, build_onnx, export, stall_indices
from jaxtrav.distill.export import main as export_main
from jaxtrav.sensing.observation import FAST_SPEED_MARGIN, PROPRIO_NAMES, ObsSpec, shield_fast_speed
from jaxtrav.distill.student import Student, to_numpy
from jaxtrav.distill.testvec import U_ANGLES, fast_inputs, held_inputs, posed_inputs, stalled_inputs, synthetic_inputs
from jaxtrav.env.traverse import FIRST_PROBE, STOP

SIM = SimConfig()
LAY = ObsSpec.of(SIM.sensing)
TOL = 1e-5
# the track shield's arm cells (5 columns an arm line), by its window's first line: columns 2 and 4 (1-based),
# arm lines 11 and 12 (the default), or 13 and 14; in probe order (nearest first, or furthest first)
TRACK_CELLS = {(None, "nearest"): ((1, 6), (3, 8)), (13, "nearest"): ((11, 16), (13, 18)),
               (13, "furthest"): ((16, 11), (18, 13))}
# the fast shield's window (agent.shield_fast): the arm's last two lines (14 and 15) of the same columns, furthest
# first, above 0.4 m/s commanded (0.1 m cells, 0.5 s decisions)
FAST_CELLS = ((21, 16), (23, 18))
# the shield on the outer columns (agent.shield_columns outer: 1 and 5, 1-based), its window from line 13 probing
# the furthest, and its fast window on every column but the centre's (agent.shield_fast_columns wide: 1, 2, 4, 5)
OUTER_CELLS, WIDE_FAST_CELLS = ((15, 10), (19, 14)), ((20, 15), (21, 16), (23, 18), (24, 19))
FAST = shield_fast_speed(SIM.sensing, SIM.env.decision_dt)
# the export cases `bench deploy` runs on (a subprocess each): the rule alone, and every rule the default acts with
DEFAULT_CHAIN = "acting+contact+vveto-rise+stall-escapeU-hold+rule+veto+shield@13far+fast-wide"
BENCH_CASES = ("rule", DEFAULT_CHAIN)


# the V veto's DEM cells: lines 8 (under the body centre) to 15 (the arm's last), 5 columns a line
AHEAD_CELLS = (35, 75)
# what the stall rule reads in the raw input: the speeds, the main tracks' currents (N m), the one-hot of the
# configuration being driven, and the arm cells' heights (DEM lines 11 and 12)
V_REAL, V_CMD = LAY.n_dem + LAY.n_arm + 2, LAY.n_dem + LAY.n_arm + 3
MAIN_CURRENTS = [LAY.n_dem + LAY.n_arm + 4, LAY.n_dem + LAY.n_arm + 5]
CONFIG_ONEHOT = slice(LAY.n_dem + LAY.n_arm + 10, LAY.n_dem + LAY.n_arm + 14)
ARM_CELLS = (50, 75)
# the lowest contact's geometry (the default robot's) and where it reads the flipper angles in the raw input
CONTACT = lowest_contact(SIM)
ANGLES = slice(LAY.n_dem + LAY.n_arm + 14, LAY.n_dem + LAY.n_arm + 18)
ILU, IVU = (0, 2, 3), (0, 1, 3)  # acting configurations: V left out, or L (the V veto still has V to leave out)
L, U = 2, 3                      # stall escapes (indices into CONFIG_NAMES)
HOLD = 0.5                       # the stall escape's hold: under half the commanded speed


def _student(veto_drop=None, shield=False, shield_line=None, shield_probe="nearest", v_veto_drop=None,
             v_veto_rise=None, stall_speed=None, acting_configs=None, contact=None, stall_escape=None,
             shield_fast=None, shield_columns=None, shield_fast_columns=None, stall_hold=None) -> Student:
    """A student with these rules (no network: ``_student_params`` draws one)."""
    return Student(LAY, (64, 32), veto_drop=veto_drop, shield=shield, shield_line=shield_line,
                   shield_probe=shield_probe, v_veto_drop=v_veto_drop, v_veto_rise=v_veto_rise,
                   stall_speed=stall_speed, stall_current=STALL_CURRENT, acting_configs=acting_configs,
                   contact=contact, stall_escape=stall_escape, shield_fast=shield_fast, shield_columns=shield_columns,
                   shield_fast_columns=shield_fast_columns, stall_hold=stall_hold)


def _student_params(*rules):
    """A random student with ``rules`` (``_student``'s arguments) whose decisions cover every kind (drive, STOP,
    probe) on the test inputs."""
    st = _student(*rules)
    net = to_numpy(st.init(jax.random.PRNGKey(3)))
    net["layers"][-1]["b"][:4] -= 0.3          # some states with max q <= 0: STOP
    net["layers"][-1]["b"][4] = st.eps         # the gate straddles eps
    norm = st.fit_norm(synthetic_inputs(LAY, 256, seed=5))
    return st, net, norm


@pytest.fixture(scope="module")
def recorded(native_env):
    """Raw inputs recorded from the env: reset on every terrain, then drives towards the obstacles and
    probes (occlusion behind edges and failed probes make them NaN-heavy)."""
    env = native_env.env
    b = len(env.bank)
    sense = jax.jit(jax.vmap(env.sense))
    st = native_env.vreset(jax.random.split(jax.random.PRNGKey(0), b))
    xs = [np.asarray(sense(st.pipeline_state))]
    for a in (0, 0, 0, 0, 0, 0, FIRST_PROBE + 7, FIRST_PROBE + 12, 3):
        st = native_env.vstep(st, jnp.full(b, a, jnp.int32))
        xs.append(np.asarray(sense(st.pipeline_state)))
    return np.concatenate(xs)


# One exported student a rule chain, each written in the oldest policy format that holds it (/1 to /10): each rule
# alone or on the rules it needs, each format's fullest chain, and every rule the default acts with in one. (The
# module's time is its compilations, not its students: 22 and 15 of them ran in 122 s and 126 s,
# docs/reproducibility.md.) The argument order is _student's.
HD = SIM.terrain.hazard_drop
VARIANTS = {
    "rule": (None, False),                                                                                  # /1
    "rule+veto": (HD, False),                                                                               # /2
    "rule+shield": (None, True),                                                                            # /3
    "rule+veto+shield": (HD, True),                                                                         # /3
    "rule+veto+shield@13": (HD, True, 13),                                                                  # /3
    "rule+veto+shield@13far": (HD, True, 13, "furthest"),                                                    # /3
    "vveto+rule": (None, False, None, "nearest", 0.25),                                                     # /4
    "vveto+rule+veto+shield@13far": (HD, True, 13, "furthest", 0.25),                                       # /4
    "vrise+rule": (None, False, None, "nearest", None, 0.1),                                                # /5
    "vveto-rise+rule+veto+shield@13far": (HD, True, 13, "furthest", 0.25, 0.1),                              # /5
    "stall+rule": (None, False, None, "nearest", None, None, STALL_SPEED),                                  # /6
    "vveto+stall+rule": (None, False, None, "nearest", 0.25, None, STALL_SPEED),                            # /6
    "vveto-rise+stall+rule+veto+shield@13far": (HD, True, 13, "furthest", 0.25, 0.1, STALL_SPEED),           # /6
    "acting+rule": (None, False, None, "nearest", None, None, None, ILU),                                   # /7
    "contact+vveto+rule+veto": (HD, False, None, "nearest", 0.25, None, None, None, CONTACT),               # /7
    "acting+contact+vveto-rise+stall+rule+veto+shield@13far":                                               # /7
        (HD, True, 13, "furthest", 0.25, 0.1, STALL_SPEED, IVU, CONTACT),
    "stall-escapeL+rule": (None, False, None, "nearest", None, None, STALL_SPEED, None, None, L),           # /8
    "acting+contact+vveto-rise+stall-escapeU+rule+veto+shield@13far":                                       # /8
        (HD, True, 13, "furthest", 0.25, 0.1, STALL_SPEED, IVU, CONTACT, U),
    "rule+veto+shield@13far+fast-wide":                                                                     # /9
        (HD, True, 13, "furthest", None, None, None, None, None, None, FAST, None, LAY.wide_columns),
    "rule+veto+shield@13far+fast-wide+outer":                                                               # /9
        (HD, True, 13, "furthest", None, None, None, None, None, None, FAST, LAY.outer_columns, LAY.wide_columns),
    "stall-escapeL-hold+rule":                                                                              # /10
        (None, False, None, "nearest", None, None, STALL_SPEED, None, None, L, None, None, None, HOLD),
    "acting+contact+vveto-rise+stall-escapeU-hold+rule+veto+shield@13far":                                  # /10
        (HD, True, 13, "furthest", 0.25, 0.1, STALL_SPEED, IVU, CONTACT, U, None, None, None, HOLD),
    # every rule the default acts with (I, V and U acting, so that the V veto has V to leave out)
    DEFAULT_CHAIN: (HD, True, 13, "furthest", 0.25, 0.1, STALL_SPEED, IVU, CONTACT, U, FAST, None,           # /10
                    LAY.wide_columns, HOLD),
}


@pytest.fixture(scope="module", params=list(VARIANTS.values()), ids=list(VARIANTS))
def exported(tmp_path_factory, recorded, request):
    """An exported random student with one of the rule chains of ``VARIANTS``: the rule alone; the hazard veto
    after it; the track shield after it (its window from line 11 or 13, probing its nearest cell or its furthest);
    the V veto on the rule's choice with its drop, its rise, or both; the stall rule, its escape (L or U)
    and its hold; the acting configurations and the vetoes' heights from the lowest contact; and the shield's fast
    window above 0.4 m/s on every column but the centre's, with the shield on the track columns (the default's) or
    the outer ones. A student without a rule has a record without its keys, as one distilled before it."""
    st, net, norm = _student_params(*request.param)
    ck = tmp_path_factory.mktemp("student")
    rec = {"job": "distill", "sensing": to_dict(SIM.sensing), "teacher": {"run": "checkpoints/none", "seed": 0},
           "student": {"hidden": list(st.hidden), "eps": st.eps, "veto_drop": st.veto_drop, "shield": st.shield,
                       "shield_line": st.shield_line, "shield_probe": st.shield_probe,
                       "v_veto_drop": st.v_veto_drop, "v_veto_rise": st.v_veto_rise}}
    if st.stall_speed is not None:
        rec["student"].update(stall_speed=st.stall_speed, stall_current=st.stall_current)
    if st.acting_configs is not None or st.contact is not None or st.stall_escape is not None:
        rec["student"].update(acting_record(st))
    if st.shield_fast is not None:
        rec["student"]["shield_fast"] = st.shield_fast
    if st.stall_hold is not None:
        rec["student"]["stall_hold"] = st.stall_hold
    if st.shield_columns is not None:
        rec["student"]["shield_columns"] = list(st.shield_columns)
    if st.shield_fast_columns is not None:
        rec["student"]["shield_fast_columns"] = list(st.shield_fast_columns)
    save_student(ck, net, norm, rec)
    np.savez(ck / "recorded_inputs.npz", x=recorded)
    out = tmp_path_factory.mktemp("export")
    pytest.importorskip("onnx", reason="onnx not installed (pip install -e '.[test]')")
    res = export(ck, out, log=lambda m: None)
    return {"student": st, "net": net, "norm": norm, "dir": out, "ckpt": ck, "result": res}


def _stall_inputs(exported) -> dict:
    """Raw inputs on which the stall rule fires ("stalled": every DEM cell from under the body centre to the
    arm's reach known and level, so that neither veto nor the shield acts; v_real 0 of a commanded 0.3 m/s;
    the left main track at 2 N m, over the stall current; driving in the configuration the network ranks
    first among the acting configurations, with a second one worth driving in; the flippers level, so that the
    ground reads level from the lowest contact too), and the same with one of its conditions off: an arm cell
    unknown, moving at the commanded speed, both main currents under the stall current."""
    pol = Policy.load(exported["dir"])
    x = synthetic_inputs(LAY, 256, seed=23)
    ahead = slice(*AHEAD_CELLS)
    x[:, ahead] = np.random.default_rng(0).uniform(-0.05, 0.05, x[:, ahead].shape)
    x[:, ANGLES] = 0.0
    x[:, LAY.failed_slice] = 0.0
    x[:, V_REAL], x[:, V_CMD], x[:, MAIN_CURRENTS[0]], x[:, MAIN_CURRENTS[1]] = 0.0, 0.3, 2.0, 0.5
    fired = []
    for c in range(4):
        xc = x.copy()
        xc[:, CONFIG_ONEHOT] = np.eye(4, dtype=np.float32)[c]
        q = _acting_q(pol, pol.forward(xc)["q_configs"])
        fired.append(xc[(q.argmax(1) == c) & (np.sort(q, 1)[:, -2] > 0)])
    fired = np.concatenate(fired)
    unknown, moving, idle = fired.copy(), fired.copy(), fired.copy()
    unknown[:, ARM_CELLS[0] + 7] = np.nan
    moving[:, V_REAL] = 0.3
    idle[:, MAIN_CURRENTS[0]] = 1.0
    return {"stalled": fired, "stalled_unknown_cell": unknown, "stalled_moving": moving,
            "stalled_not_pushing": idle}


def _acting_q(pol, q):
    """q_configs [N, 4] with the configurations the policy does not act in at -inf."""
    return q if pol.acting is None else np.where(pol.acting, q, -np.inf)


def _inputs(recorded, exported):
    x = synthetic_inputs(LAY, 256, seed=11)
    all_nan = x[:8].copy()
    all_nan[:, :LAY.n_dem] = np.nan                                   # nothing known at all
    hold = exported["student"].stall_hold or HOLD
    return {"random": x, "all_unknown": all_nan, "recorded": recorded, "posed": posed_inputs(LAY, 64, seed=31),
            "stalled_in_each": stalled_inputs(LAY, 64, seed=51), "fast": fast_inputs(LAY, 128, seed=71),
            "held": held_inputs(LAY, 120, seed=57, hold=hold), **_stall_inputs(exported)}


def _lift(st, x):
    """The lowest contact's depth [N] (m) by hand, in float32 (0 without the contact)."""
    if st.contact is None:
        return np.zeros(len(x), np.float32)
    down = np.sin(x[:, ANGLES]) * np.float32([1, 1, -1, -1])
    reach = down[:, :, None] * np.float32(st.contact.roller_s) + np.float32(st.contact.roller_excess)
    return np.maximum(reach.max((1, 2)), np.float32(0))


def _jax(exported, x):
    st = exported["student"]
    q, g, qc, m = st.heads(exported["net"], exported["norm"], jnp.asarray(x))
    heads_q = q
    raw = np.asarray(decide(q, g, qc, m, st.eps))
    if st.acting_configs is not None:   # the acting configurations by hand: the others out of the choice
        q = jnp.where(jnp.isin(jnp.arange(4), jnp.asarray(st.acting_configs)), q, -jnp.inf)
    free = np.asarray(decide(q, g, qc, m, st.eps))
    rule = free
    low = high = np.zeros(len(x), bool)
    if st.v_veto:       # the V veto by hand: V out of the choice over a known deep or high cell ahead
        h = x[:, slice(*AHEAD_CELLS)] + _lift(st, x)[:, None]
        with np.errstate(invalid="ignore"):
            if st.v_veto_drop is not None:
                low = np.any(h < -st.v_veto_drop, axis=1)
            if st.v_veto_rise is not None:
                high = np.any(h > st.v_veto_rise, axis=1)
        deep = low | high
        q = jnp.where(jnp.asarray(deep)[:, None] & (jnp.arange(4) == 1), -jnp.inf, q)
        rule = np.asarray(decide(q, g, qc, m, st.eps))
    v_rule = rule
    escape_rule, held = rule, np.zeros(len(x), bool)
    if st.stall_speed is not None:   # the stall rule by hand: the configuration being driven out of the choice
        q_own = np.asarray(q)
        stalled = ((x[:, V_REAL] < np.float32(st.stall_speed) * x[:, V_CMD])
                   & (x[:, MAIN_CURRENTS].max(1) > np.float32(st.stall_current))
                   & ~np.isnan(x[:, slice(*ARM_CELLS)]).any(1))
        q = jnp.where(jnp.asarray(stalled[:, None] & (x[:, CONFIG_ONEHOT] > 0.5)), -jnp.inf, q)
        if st.stall_escape is not None:   # its escape by hand: elsewhere, a drive in it at the best value left
            e, qn = st.stall_escape, np.asarray(q)
            go = stalled & (x[:, CONFIG_ONEHOT][:, e] <= 0.5) & np.isfinite(qn[:, e])
            q = jnp.asarray(np.where(go[:, None] & (np.arange(4) != e), -np.inf,
                                     np.where(go[:, None], qn.max(1, keepdims=True), qn)), jnp.float32)
        escape_rule = np.asarray(decide(q, g, qc, m, st.eps))
        if st.stall_hold is not None:    # its hold by hand: in the escape, every arm cell known and slow, a drive
            e, qn = st.stall_escape, np.asarray(q)   # in it at the best of the values left and its own before
            held = ((x[:, CONFIG_ONEHOT][:, e] > 0.5) & ~np.isnan(x[:, slice(*ARM_CELLS)]).any(1)
                    & (x[:, V_REAL] < np.float32(st.stall_hold) * x[:, V_CMD]))
            best = np.maximum(qn.max(1), q_own[:, e])
            q = jnp.asarray(np.where(held[:, None], np.where(np.arange(4) == e, best[:, None], -np.inf), qn),
                            jnp.float32)
        rule = np.asarray(decide(q, g, qc, m, st.eps))
    action = np.asarray(st.act(exported["net"], exported["norm"], jnp.asarray(x)))
    return {"q_configs": np.asarray(heads_q), "gate": np.asarray(g), "q_cells": np.asarray(qc),
            "probe_mask": np.asarray(m), "action": action, "raw_action": raw,
            "rule_action": rule, "v_action": v_rule, "free_action": free, "rise_only": high & ~low,
            "escape_action": escape_rule, "held": held}


def _err(a, b):
    return max(float(np.max(np.abs(np.asarray(a[k], np.float64) - b[k]))) for k in ("q_configs", "gate", "q_cells"))


def test_recorded_inputs_are_nan_heavy(recorded):
    dem = recorded[:, :LAY.n_dem]
    n_unknown = np.isnan(dem).sum(1)
    assert (n_unknown >= 25).sum() >= 5 and (n_unknown == 0).any()      # NaN-heavy ones, and fully known ones
    assert (recorded[:, LAY.failed_slice] > 0).any()                    # a failed probe
    assert not np.isnan(recorded[:, LAY.n_dem:]).any()  # flags and proprioception never NaN


def test_numpy_runtime_matches_jax(exported, recorded):
    pol = Policy.load(exported["dir"])
    kinds = set()
    for name, x in _inputs(recorded, exported).items():
        ref = _jax(exported, x)
        got = pol.forward(x)
        assert _err(got, ref) <= TOL, name
        np.testing.assert_array_equal(got["action"], ref["action"], err_msg=name)
        np.testing.assert_array_equal(got["probe_mask"], ref["probe_mask"], err_msg=name)
        a, rule, v_rule, st = ref["action"], ref["rule_action"], ref["v_action"], exported["student"]
        kinds |= {"drive" if v < STOP else "stop" if v == STOP else "probe" for v in a}
        restricted = ref["free_action"] != ref["raw_action"]   # the acting configurations changed the choice:
        acting = st.acting_configs or ()                       # only off one they leave out
        assert st.acting_configs is not None or not restricted.any(), name
        assert (~np.isin(ref["raw_action"][restricted], acting) & (ref["raw_action"][restricted] < STOP)).all(), name
        assert np.isin(ref["free_action"][restricted], acting + (STOP,)).all(), name
        kinds |= {"restricted"} if restricted.any() else set()
        v_out = v_rule != ref["free_action"]               # the V veto changed the rule's choice: only off V
        assert (ref["free_action"][v_out] == 1).all() and (v_rule[v_out] != 1).all(), name
        kinds |= {"v_vetoed"} if v_out.any() else set()
        s_out = rule != v_rule           # the stall rule changed it: only off the configuration being driven, or
        driven = x[:, CONFIG_ONEHOT].argmax(1)        # into its escape
        escaped = s_out & (rule == (-1 if st.stall_escape is None else st.stall_escape))
        assert (v_rule[s_out & ~escaped] == driven[s_out & ~escaped]).all(), name
        assert (rule[s_out & ~ref["held"]] != driven[s_out & ~ref["held"]]).all(), name   # held: in the escape
        assert st.stall_speed is not None or not s_out.any()
        kinds |= {"stalled"} if s_out.any() else set()
        kinds |= {"escaped"} if (escaped & (v_rule != driven)).any() else set()   # the escape alone changed it
        kinds |= {"held"} if (rule != ref["escape_action"]).any() else set()       # the hold changed it
        assert ref["held"][rule != ref["escape_action"]].all(), name                 # only where it holds
        kinds |= {"v_vetoed_by_rise"} if (v_out & ref["rise_only"]).any() else set()   # no deep cell: the rise's
        vetoed = (rule < STOP) & (a == STOP)
        shielded = (rule < STOP) & (a >= FIRST_PROBE)
        kinds |= ({"vetoed"} if vetoed.any() else set()) | ({"shielded"} if shielded.any() else set())
        assert st.veto_drop is not None or not vetoed.any()
        np.testing.assert_array_equal(a[~(vetoed | shielded)], rule[~(vetoed | shielded)], err_msg=name)
        # the shield, checked by hand: a drive is turned into a probe of a blind track column's nearest cell,
        # or its furthest (the first such column: the left track's, column 2), and a drive that stays has no
        # blind column; at speed, with the fast window, a column is blind with any of its last two lines'
        # cells probeable, and the furthest of them is probed
        cells = TRACK_CELLS[st.shield_line, st.shield_probe] if st.shield_columns is None else OUTER_CELLS
        fast_cells = FAST_CELLS if st.shield_fast_columns is None else WIDE_FAST_CELLS
        blind = np.stack([ref["probe_mask"][:, list(c)].all(1) for c in cells], 1)     # [N, 2]
        want = np.where(blind[:, 0], cells[0][0], cells[1][0]) + FIRST_PROBE
        fast = (np.zeros(len(x), bool) if st.shield_fast is None
                else x[:, V_CMD] > np.float32(st.shield_fast + FAST_SPEED_MARGIN))
        far = np.stack([ref["probe_mask"][:, list(c)] for c in fast_cells], 1)         # [N, columns, 2 lines]
        col = far.any(2).argmax(1)
        use = fast & far.any(2).any(1)                                                 # the fast window as well
        blind = blind.any(1) | use                                                      # [N]: some column blind
        want = np.where(use, np.asarray(fast_cells)[col, far[np.arange(len(x)), col].argmax(1)] + FIRST_PROBE, want)
        kinds |= {"shielded_fast"} if (shielded & fast).any() else set()
        assert st.shield or not shielded.any()
        if st.shield:
            np.testing.assert_array_equal(a[shielded], want[shielded], err_msg=name)
            assert not blind[a < STOP].any() and blind[shielded].all(), name
    # every branch of the rule (and of the veto and the shield, when on) is exercised
    st = exported["student"]
    assert kinds == ({"drive", "stop", "probe"} | ({"vetoed"} if st.veto_drop is not None else set())
                     | ({"shielded"} if st.shield else set()) | ({"v_vetoed"} if st.v_veto else set())
                     | ({"shielded_fast"} if st.shield_fast is not None else set())
                     | ({"v_vetoed_by_rise"} if st.v_veto_rise is not None else set())
                     | ({"stalled"} if st.stall_speed is not None else set())
                     | ({"escaped"} if st.stall_escape is not None else set())
                     | ({"held"} if st.stall_hold is not None else set())
                     | ({"restricted"} if st.acting_configs is not None else set()))
    assert pol.veto_drop == st.veto_drop and (pol.shield_cells is not None) == st.shield
    assert (pol.stall is not None) == (st.stall_speed is not None) and pol.stall_escape == st.stall_escape
    assert pol.stall_hold == (None if st.stall_hold is None else np.float32(st.stall_hold))
    assert (pol.acting is None) == (st.acting_configs is None) and (pol.contact is None) == (st.contact is None)
    assert (pol.v_veto is not None) == st.v_veto
    assert pol.v_veto is None or pol.v_veto[2:] == (st.v_veto_drop, None if st.v_veto_rise is None
                                                    else np.float32(st.v_veto_rise))


def test_onnxruntime_matches_jax_and_numpy(exported, recorded):
    pytest.importorskip("onnxruntime", reason="onnxruntime not installed (pip install -e '.[test]')")
    from jaxtrav.distill.export import onnx_session
    sess = onnx_session(exported["dir"] / "policy.onnx")
    names = [o.name for o in sess.get_outputs()]
    assert names == ["q_configs", "gate", "q_cells", "probe_mask", "action"]
    pol = Policy.load(exported["dir"])
    for name, x in _inputs(recorded, exported).items():
        ref = _jax(exported, x)
        got = dict(zip(names, sess.run(None, {"sense": x})))
        assert _err(got, ref) <= TOL, name
        assert _err(got, pol.forward(x)) <= TOL, name
        np.testing.assert_array_equal(got["action"], ref["action"], err_msg=name)
        np.testing.assert_array_equal(got["probe_mask"], ref["probe_mask"], err_msg=name)
        one = dict(zip(names, sess.run(None, {"sense": x[:1]})))      # single sample, as on the robot
        assert int(one["action"][0]) == pol.decide(x[0]).action
    assert exported["result"]["parity"]["onnxruntime"]["same_actions"]


def test_export_files_and_metadata(exported):
    d = exported["dir"]
    for f in ("policy.onnx", "policy.npz", "policy.json", "policy_test_vectors.npz"):
        assert (d / f).exists(), f
    meta = json.loads((d / "policy.json").read_text())
    names = meta["input"]["names"]
    assert len(names) == LAY.n_inputs == 143
    assert names[0] == "dem_h_l01_c1" and names[99] == "dem_h_l20_c5" and names[100] == "arm_failed_l11_c1"
    assert tuple(names[-18:]) == PROPRIO_NAMES        # the same proprioception, in the env's order
    assert meta["rule"]["eps"] == pytest.approx(exported["student"].eps)
    assert meta["rule"]["veto_drop"] == exported["student"].veto_drop
    # a policy with the veto is format /2, which a runtime that predates the veto refuses; without it, /1;
    # with the track shield, /3; with the V veto, /4; with the V veto's rise, /5; with the stall rule, /6; with
    # the acting configurations or the vetoes' heights from the lowest contact, /7; with the stall escape, /8;
    # with the shield's fast window, /9; with the stall escape's hold, /10
    st = exported["student"]
    acting = st.acting_configs is not None or st.contact is not None
    escape = st.stall_escape is not None
    assert meta["format"] == ("jaxtrav-policy/10" if st.stall_hold is not None
                              else "jaxtrav-policy/9" if st.shield_fast is not None
                              else "jaxtrav-policy/8" if escape else "jaxtrav-policy/7" if acting
                              else "jaxtrav-policy/6" if st.stall_speed is not None
                              else "jaxtrav-policy/5" if st.v_veto_rise is not None else "jaxtrav-policy/4" if st.v_veto
                              else "jaxtrav-policy/3" if st.shield
                              else "jaxtrav-policy/1" if st.veto_drop is None else "jaxtrav-policy/2")
    v_veto = meta["rule"]["v_veto"]
    assert (v_veto is None) == (not st.v_veto)
    assert v_veto is None or (v_veto["configuration"] == "V" and v_veto["drop"] == st.v_veto_drop
                              and v_veto.get("rise") == st.v_veto_rise
                              and v_veto["dem_index"] == list(AHEAD_CELLS) and v_veto["lines"] == [8, 15])
    stall = meta["rule"]["stall"]
    assert (stall is None) == (st.stall_speed is None)
    assert stall is None or (stall["speed_fraction"] == STALL_SPEED and stall["current"] == STALL_CURRENT
                             and [names[stall[k]] for k in ("v_real_index", "v_cmd_index")] == ["v_real", "v_cmd"]
                             and [names[k] for k in stall["current_indices"]] == ["cur_main_l", "cur_main_r"]
                             and [names[k] for k in stall["config_indices"]] == ["config_I", "config_V", "config_L",
                                                                                 "config_U"]
                             and stall["dem_index"] == list(ARM_CELLS)
                             and stall.get("escape") == (None if not escape else "IVLU"[st.stall_escape])
                             and stall.get("hold") == st.stall_hold)
    assert stall is None or escape or "escape" not in stall          # /6 and /7 as they were
    assert stall is None or st.stall_hold is not None or "hold" not in stall    # /6 to /9 as they were
    assert meta["rule"]["acting_configs"] == (None if st.acting_configs is None
                                              else ["IVLU"[i] for i in st.acting_configs])
    ref = meta["rule"]["veto_reference"]
    assert ref == (None if not (acting or escape) else {"plane": "tracks"} if st.contact is None else {
        "plane": "contact", "roller_s": list(CONTACT.roller_s), "roller_excess": list(CONTACT.roller_excess),
        "signs": [1, 1, -1, -1], "angle_indices": list(range(ANGLES.start, ANGLES.stop)), "what": ref["what"]})
    assert [names[k] for k in angle_indices(LAY)] == ["angle_front_left", "angle_front_right", "angle_rear_left",
                                                     "angle_rear_right"]
    shield = meta["rule"]["shield"]
    assert (shield is None) == (not st.shield)
    outer = st.shield_columns is not None
    assert shield is None or (shield["cells"] == [list(c) for c in (OUTER_CELLS if outer else
                                                                    TRACK_CELLS[st.shield_line, st.shield_probe])]
                              and shield["columns"] == ([1, 5] if outer else [2, 4])
                              and shield["first_line"] == (st.shield_line or 11)
                              and shield["probe"] == st.shield_probe)
    assert shield is None or (("fast" not in shield) if st.shield_fast is None else (
        shield["fast"]["speed"] == pytest.approx(0.401, abs=1e-12) and names[shield["fast"]["v_cmd_index"]] == "v_cmd"
        and shield["fast"]["cells"] == [list(c) for c in (FAST_CELLS if st.shield_fast_columns is None
                                                          else WIDE_FAST_CELLS)]))
    assert meta["configurations"] == ["I", "V", "L", "U"]
    assert meta["actions"][:5] == ["drive_I", "drive_V", "drive_L", "drive_U", "STOP"]
    assert meta["actions"][FIRST_PROBE] == "probe_l11_c1" and len(meta["cells"]) == 25
    assert meta["cells"][7] == {"index": 7, "name": "l12_c3", "line": 12, "col": 3, "dem_index": 57, "action": 12}
    assert meta["source_checkpoint"] == str(exported["ckpt"]) and meta["jaxtrav_version"]
    assert len(meta["normalisation"]["shift"]) == 143
    assert Policy.load(d).check_test_vectors()["ok"]
    assert meta["network"]["params"] == exported["student"].n_params() == Policy.load(d).n_params
    assert meta["trained_under"]["draw"] == "nominal"


def test_export_cli(exported, tmp_path):
    pytest.importorskip("onnxruntime", reason="onnxruntime not installed (pip install -e '.[test]')")
    out = tmp_path / "cli"
    assert export_main(["--checkpoint", str(exported["ckpt"]), "--out", str(out)]) == 0
    assert (out / "policy.onnx").exists() and (out / "policy.json").exists()
    assert export_main(["--checkpoint", str(tmp_path / "missing"), "--out", str(out)]) == 2


def test_onnx_graph_is_valid_and_small(exported):
    import onnx
    m = build_onnx(exported["student"], exported["net"], exported["norm"])
    onnx.checker.check_model(m, full_check=True)
    st = exported["student"]
    # 17 nodes for the stall rule and 10 for its escape, 1 for the acting configurations, 9 for the lowest contact,
    # 1 a veto, 12 for the shield's fast window and 10 for the escape's hold
    assert len(m.graph.node) < (70 + 20 * (st.stall_speed is not None) + 12 * (st.stall_escape is not None)
                                + 14 * (st.stall_hold is not None)
                                + 15 * (st.acting_configs is not None or st.contact is not None)
                                + 15 * (st.shield_fast is not None))


def test_decide_one_sample(exported, recorded):
    pol, st = Policy.load(exported["dir"]), exported["student"]
    xs = np.concatenate([recorded, synthetic_inputs(LAY, 256, seed=11), stalled_inputs(LAY, 64, seed=51),
                         fast_inputs(LAY, 64, seed=73), held_inputs(LAY, 80, seed=77, hold=st.stall_hold or HOLD),
                         *_stall_inputs(exported).values()])
    ref = _jax(exported, xs)
    seen = set()
    for x, a_rule, a_v, a_free in zip(xs, ref["rule_action"], ref["v_action"], ref["free_action"]):
        d = pol.decide(x)
        seen |= {"vetoed"} if d.vetoed else {"shielded"} if d.shielded else set()
        seen |= {"v_vetoed"} if d.v_vetoed else set()
        seen |= {"stalled"} if d.stalled else set()
        assert d.v_vetoed == (a_free == 1 and a_v != 1)     # a V-vetoed choice says so, shielded too
        assert d.stalled == (a_v < STOP and a_rule != a_v)  # and one the stall rule (or its escape) changed
        assert d.name == pol.actions[d.action] and d.action == int(pol.forward(x)["action"][0])
        assert d.vetoed == (a_rule < STOP and d.action == STOP)   # a vetoed drive says so
        assert d.shielded == (a_rule < STOP and d.kind == "probe")  # and a shielded one
        if d.kind == "probe":
            assert d.probe_cell == d.action - FIRST_PROBE and d.probe_mask[d.probe_cell]
            assert d.name == f"probe_{d.probe_cell_name}"
        elif d.kind == "drive":
            assert d.configuration == "IVLU"[d.action] and d.q_configs.max() > 0
        else:
            assert d.action == STOP
    # the single-sample path's veto and shield branches are exercised where they exist
    assert seen == (({"vetoed"} if st.veto_drop is not None else set()) | ({"shielded"} if st.shield else set())
                    | ({"v_vetoed"} if st.v_veto else set()) | ({"stalled"} if st.stall_speed is not None else set()))
    assert pol.decide(recorded[0].astype(np.float64)).action == pol.decide(recorded[0]).action


def test_the_stall_rule_drives_in_the_second_best_configuration_or_its_escape(exported):
    """Where the robot is stalled on sensed ground the JAX student, the numpy runtime and onnxruntime all
    drive in the second best configuration (or, with a stall escape, in it, unless stalled in it), where the
    student without the rule drives on in the one it is stalled in, and each decision says so; with an arm cell
    unknown, at speed, or with the main tracks under the stall current, the rule leaves the decision alone."""
    st, net, norm = exported["student"], exported["net"], exported["norm"]
    if st.stall_speed is None:
        pytest.skip("the student has no stall rule")
    pytest.importorskip("onnxruntime", reason="onnxruntime not installed (pip install -e '.[test]')")
    from jaxtrav.distill.export import onnx_session
    sess, pol = onnx_session(exported["dir"] / "policy.onnx"), Policy.load(exported["dir"])
    without = dataclasses.replace(st, stall_speed=None, stall_escape=None, stall_hold=None)
    sets = _stall_inputs(exported)
    assert len(sets["stalled"]) >= 8
    for name, x in sets.items():
        a = np.asarray(st.act(net, norm, jnp.asarray(x)))
        a_without = np.asarray(without.act(net, norm, jnp.asarray(x)))
        np.testing.assert_array_equal(pol.forward(x)["action"], a, err_msg=name)
        np.testing.assert_array_equal(sess.run(["action"], {"sense": x})[0], a, err_msg=name)
        stalled = [pol.decide(xi).stalled for xi in x]
        if name == "stalled":
            driven = x[:, CONFIG_ONEHOT].argmax(1)
            np.testing.assert_array_equal(a_without, driven)
            q = _acting_q(pol, pol.forward(x)["q_configs"])
            want = np.where(np.arange(4) == driven[:, None], -np.inf, q).argmax(1)
            if st.stall_escape is not None:
                e = st.stall_escape
                want = np.where(driven != e, e, want)
            if st.stall_hold is not None:      # stalled in the escape, slow on known ground: it holds the escape
                want = np.where(driven == e, e, want)
            np.testing.assert_array_equal(a, want)
            assert stalled == list(driven != e) if st.stall_hold is not None else all(stalled)   # held: unchanged
        else:
            np.testing.assert_array_equal(a, a_without, err_msg=name)
            assert not any(stalled), name


def test_the_stall_escape_decides_alike_in_every_runtime(exported):
    """Stalled in each configuration in turn (:func:`jaxtrav.distill.testvec.stalled_inputs`: level ground, nothing
    probeable, so that neither veto nor the shield acts), the JAX student, the numpy runtime (batch and single
    sample) and onnxruntime (where installed) decide alike: a drive goes in the escape from the other
    configurations, where the same student driving the best other one chooses otherwise in some rows; stalled in
    the escape, or stopping, they decide as that student; at speed as without the stall rule. Each single decision
    the stall rule changed, the escape included, says so."""
    st, net, norm = exported["student"], exported["net"], exported["norm"]
    if st.stall_escape is None:
        pytest.skip("the student has no stall escape")
    import importlib.util
    pol, e = Policy.load(exported["dir"]), st.stall_escape
    x = stalled_inputs(LAY, 256, seed=53)
    moving = x.copy()
    moving[:, V_REAL] = 0.3                                   # at the commanded speed: not stalled
    act = lambda s, x: np.asarray(s.act(net, norm, jnp.asarray(x)))
    best = dataclasses.replace(st, stall_escape=None, stall_hold=None)
    unstalled = dataclasses.replace(st, stall_speed=None, stall_escape=None, stall_hold=None)
    sess = None
    if importlib.util.find_spec("onnxruntime") is not None:
        from jaxtrav.distill.export import onnx_session
        sess = onnx_session(exported["dir"] / "policy.onnx")
    np.testing.assert_array_equal(act(st, moving), act(unstalled, moving))       # at speed: no stall rule
    for name, xs, want in (("stalled", x, act(st, x)), ("moving", moving, act(unstalled, moving))):
        np.testing.assert_array_equal(pol.forward(xs)["action"], want, err_msg=name)
        np.testing.assert_array_equal([pol.decide(xi).action for xi in xs], want, err_msg=name)
        if sess is not None:
            np.testing.assert_array_equal(sess.run(["action"], {"sense": xs})[0], want, err_msg=name)
    a, a_best, a_free = act(st, x), act(best, x), act(unstalled, x)
    driven = x[:, CONFIG_ONEHOT].argmax(1)
    assert set(driven) == {0, 1, 2, 3} and not (a >= FIRST_PROBE).any()
    at_e = driven == e
    if st.stall_hold is None:
        np.testing.assert_array_equal(a[at_e], a_best[at_e])                  # stalled in the escape
    else:                         # held there, slow on known ground: a drive in it where the rule without a stall drives
        np.testing.assert_array_equal(a[at_e], np.where(a_free[at_e] < STOP, e, a_free[at_e]))
    away = ~at_e & (a_best < STOP)
    assert away.sum() >= 32 and (a[away] == e).all()                          # elsewhere a drive goes there
    stop = ~at_e & (a_best == STOP)
    np.testing.assert_array_equal(a[stop], a_best[stop])                      # and a stop stays a stop
    assert (a != a_best).sum() >= 8                                           # not where the best other one is
    np.testing.assert_array_equal([pol.decide(xi).stalled for xi in x], (a_free < STOP) & (a != a_free))


def test_the_acting_configurations_and_the_lowest_contact_decide_alike_in_every_runtime(exported):
    """Where the network ranks first a configuration the acting rule leaves out, the JAX student, the numpy
    runtime (batch and single sample) and onnxruntime never drive in it; in U (posed inputs: the lowest contact
    0.139 m below the tracks) a known arm cell 0.50 m down is a hazard at drop 0.45 from the tracks' plane, not
    from the lowest contact, and 0.30 m down leaves V out at drop 0.25 from the tracks only: the three decide
    alike, and otherwise than the same student measuring from the tracks."""
    st, net, norm = exported["student"], exported["net"], exported["norm"]
    if st.acting_configs is None and st.contact is None:
        pytest.skip("the student chooses among all four configurations, its vetoes from the tracks' plane")
    pytest.importorskip("onnxruntime", reason="onnxruntime not installed (pip install -e '.[test]')")
    from jaxtrav.distill.export import onnx_session
    sess, pol = onnx_session(exported["dir"] / "policy.onnx"), Policy.load(exported["dir"])
    n = 384                            # posed: a third of them 0.50 m down, two thirds 0.30 m down
    x = np.concatenate([posed_inputs(LAY, n, seed=37, steps=(-0.50, -0.30, -0.30)),
                        synthetic_inputs(LAY, 256, seed=41)])
    act = lambda s: np.asarray(s.act(net, norm, jnp.asarray(x)))
    a = act(st)
    np.testing.assert_array_equal(pol.forward(x)["action"], a)
    np.testing.assert_array_equal(sess.run(["action"], {"sense": x})[0], a)
    np.testing.assert_array_equal([pol.decide(xi).action for xi in x], a)
    if st.acting_configs is not None:
        left_out = [c for c in range(4) if c not in st.acting_configs]
        a_all = act(dataclasses.replace(st, acting_configs=None))
        assert np.isin(a_all, left_out).sum() >= 8 and not np.isin(a, left_out).any()
    if st.contact is not None:
        np.testing.assert_allclose(_lift(st, x[:n]), 0.139, atol=1e-3)           # U's flipper tips
        assert (x[:n, ANGLES] == np.float32(U_ANGLES)).all()
        a_tracks = act(dataclasses.replace(st, contact=None))[:n]
        a = a[:n]
        step = x[np.arange(n), ARM_CELLS[0] + np.arange(n) % LAY.n_arm]         # posed_inputs' known step
        deep, mid = step == np.float32(-0.50), step == np.float32(-0.30)
        assert deep.sum() == n // 3 and mid.sum() == 2 * n // 3 and not (a >= FIRST_PROBE).any()   # nothing to probe
        if st.veto_drop is not None:       # 0.50 m down: a hazard from the tracks, 0.36 m from the contact
            assert (a_tracks[deep] == STOP).all() and (a[deep] < STOP).sum() >= 8
        if st.v_veto_rise is None:         # 0.30 m down: V out from the tracks, 0.16 m from the contact
            assert (a_tracks[mid] != 1).all() and (a[mid] == 1).sum() >= 3
        else:                              # level ground 0.139 m above the contact: V out at a rise of 0.1
            assert (a != 1).all()


@pytest.mark.parametrize("acting,contact,rise", [(ILU, None, None), (None, CONTACT, 0.1), (ILU, CONTACT, None),
                                                (IVU, CONTACT, 0.1)],
                         ids=["acting", "contact+rise", "acting+contact", "acting-L+contact+rise"])
def test_the_student_and_the_agent_act_alike_with_the_acting_configurations_and_the_contact(acting, contact, rise):
    """The acting rule on the raw input x (student) and on the observation made from it (agent), with the
    acting configurations, the vetoes' heights from the lowest contact or both, with the V veto's drop (and
    rise), the stall rule and the hazard veto: the same actions on the same heads, and each new rule changes
    some of them."""
    from jaxtrav.agents.qat import Agent
    from jaxtrav.sensing.observation import current_unit, to_observation
    x = np.concatenate([synthetic_inputs(LAY, 256, seed=43),
                        posed_inputs(LAY, 192, seed=47, steps=(-0.05, -0.30, -0.50))])   # in U, each veto or none
    rng = np.random.default_rng(2)
    heads = (jnp.asarray(rng.normal(0.3, 1.0, (len(x), 4)), jnp.float32),
             jnp.asarray(rng.normal(0.0, 0.5, len(x)), jnp.float32),
             jnp.asarray(rng.normal(size=(len(x), LAY.n_arm)), jnp.float32), LAY.input_probe_mask(jnp.asarray(x)))
    rules = {"veto_drop": 0.45, "v_veto_drop": 0.25, "v_veto_rise": rise, "stall_speed": STALL_SPEED}
    agent = Agent.make(SIM.sensing, **rules, stall_current=STALL_CURRENT / current_unit(SIM), acting_configs=acting,
                       contact=contact)
    student = Student(LAY, (8,), **rules, stall_current=STALL_CURRENT, acting_configs=acting, contact=contact)
    on_x = np.asarray(student.acting(*heads, jnp.asarray(x)))
    on_obs = np.asarray(agent.acting(*heads, to_observation(SIM, jnp.asarray(x))))
    np.testing.assert_array_equal(on_x, on_obs)
    without = lambda **k: np.asarray(dataclasses.replace(student, **k).acting(*heads, jnp.asarray(x)))
    if acting is not None:
        assert (without(acting_configs=None) != on_x).sum() >= 8
    if contact is not None:
        assert (without(contact=None) != on_x).sum() >= 8


@pytest.mark.parametrize("acting", [None, ILU], ids=["all", "acting"])
def test_the_student_and_the_agent_act_alike_with_the_stall_escape(acting):
    """The acting rule with the stall escape U on the raw input x (student) and on the observation made from it
    (agent), stalled in each configuration and not (synthetic inputs), with the V veto, the stall rule and the
    hazard veto: the same actions on the same heads, otherwise than without the escape in some rows. On values
    ranking V, L, I, U: stalled in I, V or L both drive U, stalled in U the best other one, and not stalled the
    best one, as without the escape."""
    from jaxtrav.agents.qat import Agent
    from jaxtrav.sensing.observation import current_unit, to_observation
    x = np.concatenate([stalled_inputs(LAY, 64, seed=59), synthetic_inputs(LAY, 256, seed=61)])
    rng = np.random.default_rng(4)
    heads = (jnp.asarray(rng.normal(0.3, 1.0, (len(x), 4)), jnp.float32),
             jnp.asarray(rng.normal(0.0, 0.5, len(x)), jnp.float32),
             jnp.asarray(rng.normal(size=(len(x), LAY.n_arm)), jnp.float32), LAY.input_probe_mask(jnp.asarray(x)))
    rules = {"veto_drop": 0.45, "v_veto_drop": 0.25, "stall_speed": STALL_SPEED, "acting_configs": acting,
             "stall_escape": U}
    agent = Agent.make(SIM.sensing, **rules, stall_current=STALL_CURRENT / current_unit(SIM))
    student = Student(LAY, (8,), **rules, stall_current=STALL_CURRENT)
    on_x = np.asarray(student.acting(*heads, jnp.asarray(x)))
    np.testing.assert_array_equal(on_x, np.asarray(agent.acting(*heads, to_observation(SIM, jnp.asarray(x)))))
    best = dataclasses.replace(student, stall_escape=None)
    assert (np.asarray(best.acting(*heads, jnp.asarray(x))) != on_x).sum() >= 8
    xs = stalled_inputs(LAY, 8, seed=67)                                    # in I, V, L, U, I, V, L, U
    moving = xs.copy()
    moving[:, V_REAL] = 0.3
    q = jnp.tile(jnp.asarray([[0.5, 0.9, 0.8, 0.1]], jnp.float32), (8, 1))
    fixed = (q, jnp.full(8, -9.0), jnp.zeros((8, LAY.n_arm)), jnp.zeros((8, LAY.n_arm), bool))
    top = 1 if acting is None else 2                                       # V, or L with V left out
    stuck_in_u = 1 if acting is None else 2                                # the best other one than U
    for s in (student, agent):
        xo = jnp.asarray(xs) if s is student else to_observation(SIM, jnp.asarray(xs))
        mo = jnp.asarray(moving) if s is student else to_observation(SIM, jnp.asarray(moving))
        np.testing.assert_array_equal(np.asarray(s.acting(*fixed, xo)), [U, U, U, stuck_in_u] * 2)
        np.testing.assert_array_equal(np.asarray(s.acting(*fixed, mo)), [top] * 8)
        no_escape = dataclasses.replace(s, stall_escape=None)
        second = {None: [1, 2, 1, 1], ILU: [2, 2, 0, 2]}[acting]             # stalled in I, V, L, U
        np.testing.assert_array_equal(np.asarray(no_escape.acting(*fixed, xo)), second * 2)
    for bad in ({"stall_escape": 4}, {"stall_escape": 1, "acting_configs": ILU}, {"stall_speed": None}):
        with pytest.raises(ValueError, match="stall_escape"):
            Student(LAY, (8,), **{**rules, **bad}, stall_current=STALL_CURRENT)


def test_a_policy_json_without_a_veto_entry_has_no_veto(exported, tmp_path):
    """policy.json of format /1 (before the veto and the shield) loads, with neither; an unknown format is
    refused, and so is a shield under a format without one; likewise the V veto (formats /4 to /7), the
    stall rule (formats /6 and /7, with or without the V veto), and the acting configurations and the vetoes'
    plane (format /7), each also refused malformed."""
    import shutil
    d = tmp_path / "old"
    shutil.copytree(exported["dir"], d)
    meta = json.loads((d / "policy.json").read_text())
    meta["rule"].pop("veto_drop")
    meta["rule"].pop("shield")
    meta["rule"].pop("v_veto")
    meta["rule"].pop("stall")
    meta["rule"].pop("acting_configs")
    meta["rule"].pop("veto_reference")
    meta["format"] = "jaxtrav-policy/1"
    (d / "policy.json").write_text(json.dumps(meta))
    old = Policy.load(d)
    assert old.veto_drop is None and old.shield_cells is None and old.v_veto is None
    meta["format"] = "jaxtrav-policy/11"
    (d / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFormatError, match="format"):
        Policy.load(d)
    meta["format"] = "jaxtrav-policy/2"                 # a shield under a format that has none: refused
    meta["rule"]["shield"] = {"cells": [list(c) for c in TRACK_CELLS[None, "nearest"]]}
    (d / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFormatError, match="disagree"):
        Policy.load(d)
    meta["format"], meta["rule"]["shield"] = "jaxtrav-policy/3", None    # and format /3 without one
    (d / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFormatError, match="disagree"):
        Policy.load(d)
    for bad in (True, {}, {"cells": [[1, 6], [3]]}, {"cells": [[1, 99]]}, {"cells": [[1.7, 6]]},
                {"cells": [[True, 6]]}, {"cells": []}):
        meta["rule"]["shield"] = bad                     # malformed cells: a format error naming them
        (d / "policy.json").write_text(json.dumps(meta))
        with pytest.raises(PolicyFormatError, match="rule.shield.cells"):
            Policy.load(d)
    meta["rule"]["shield"] = {"cells": [list(c) for c in TRACK_CELLS[None, "nearest"]]}
    (d / "policy.json").write_text(json.dumps(meta))
    assert Policy.load(d).shield_cells.tolist() == [list(c) for c in TRACK_CELLS[None, "nearest"]]
    good = {"configuration": "V", "drop": 0.25, "dem_index": list(AHEAD_CELLS)}
    meta["rule"]["v_veto"] = good                        # a V veto under format /3: refused
    (d / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFormatError, match="disagree"):
        Policy.load(d)
    meta["format"] = "jaxtrav-policy/4"                  # under /4 it loads, the shield with it
    (d / "policy.json").write_text(json.dumps(meta))
    v = Policy.load(d)
    assert v.v_veto[0] == 1 and v.v_veto[1] == slice(*AHEAD_CELLS) and v.shield_cells is not None
    for bad in ({**good, "configuration": "X"}, {**good, "dem_index": [35, 999]}, {**good, "drop": -1},
                {**good, "drop": True}, {**good, "dem_index": [35.0, 75]}, "V"):
        meta["rule"]["v_veto"] = bad                     # malformed: a format error naming it
        (d / "policy.json").write_text(json.dumps(meta))
        with pytest.raises(PolicyFormatError, match="rule.v_veto must be"):
            Policy.load(d)
    meta["rule"]["v_veto"] = {**good, "rise": 0.1}       # a rise under /4, which a /4 runtime would not
    (d / "policy.json").write_text(json.dumps(meta))     # read: refused
    with pytest.raises(PolicyFormatError, match="rule.v_veto must be.*no rise"):
        Policy.load(d)
    meta["format"] = "jaxtrav-policy/5"                  # under /5 it loads, with the drop or without it
    for v_veto, want in (({**good, "rise": 0.1}, (np.float32(0.25), np.float32(0.1))),
                         ({**good, "drop": None, "rise": 0.1}, (None, np.float32(0.1)))):
        meta["rule"]["v_veto"] = v_veto
        (d / "policy.json").write_text(json.dumps(meta))
        assert Policy.load(d).v_veto[2:] == want
    for bad in (good, {**good, "rise": None}, {**good, "rise": -0.1}, {**good, "rise": True},
                {**good, "drop": -1, "rise": 0.1}, {**good, "drop": True, "rise": 0.1}):
        meta["rule"]["v_veto"] = bad                     # /5 without a rise, or a malformed one: refused
        (d / "policy.json").write_text(json.dumps(meta))
        with pytest.raises(PolicyFormatError, match="rule.v_veto must be.*rise: m > 0"):
            Policy.load(d)
    meta["rule"]["v_veto"] = None                        # and formats /4 and /5 without one
    for fmt in ("jaxtrav-policy/4", "jaxtrav-policy/5"):
        meta["format"] = fmt
        (d / "policy.json").write_text(json.dumps(meta))
        with pytest.raises(PolicyFormatError, match="disagree"):
            Policy.load(d)
    stall = {"speed_fraction": STALL_SPEED, "current": STALL_CURRENT, **stall_indices(LAY)}
    meta["format"], meta["rule"]["v_veto"] = "jaxtrav-policy/5", {**good, "rise": 0.1}
    meta["rule"]["stall"] = stall                        # the stall rule under /5: refused
    (d / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFormatError, match="disagree"):
        Policy.load(d)
    meta["format"] = "jaxtrav-policy/6"                  # under /6 it loads, with any V veto or none
    for v_veto, want in (({**good, "rise": 0.1}, (np.float32(0.25), np.float32(0.1))), (good, (np.float32(0.25), None)),
                         ({**good, "drop": None, "rise": 0.1}, (None, np.float32(0.1))), (None, None)):
        meta["rule"]["v_veto"] = v_veto
        (d / "policy.json").write_text(json.dumps(meta))
        p = Policy.load(d)
        assert (p.v_veto if p.v_veto is None else p.v_veto[2:]) == want and p.shield_cells is not None
        assert p.stall[:4] == (np.float32(STALL_SPEED), np.float32(STALL_CURRENT), V_REAL, V_CMD)
        assert p.stall[4].tolist() == MAIN_CURRENTS and p.stall[5].tolist() == list(range(135, 139))
        assert p.stall[6] == slice(*ARM_CELLS)
    meta["rule"]["v_veto"] = {**good, "drop": None}      # a V veto with neither bound: refused
    (d / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFormatError, match="rule.v_veto must be.*not both null"):
        Policy.load(d)
    meta["rule"]["v_veto"] = None
    for bad in ({**stall, "speed_fraction": 0}, {**stall, "speed_fraction": 1.5}, {**stall, "speed_fraction": True},
                {**stall, "current": 0}, {**stall, "v_real_index": 3}, {**stall, "v_cmd_index": 143},
                {**stall, "current_indices": [129]}, {**stall, "config_indices": [135, 136, 137]},
                {**stall, "config_indices": [135.0, 136, 137, 138]}, {**stall, "dem_index": [50, 999]},
                {k: v for k, v in stall.items() if k != "current"}, [0.1]):
        meta["rule"]["stall"] = bad                      # malformed: a format error naming it
        (d / "policy.json").write_text(json.dumps(meta))
        with pytest.raises(PolicyFormatError, match="rule.stall must be"):
            Policy.load(d)
    meta["rule"]["stall"] = None                         # and /6 without one
    (d / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFormatError, match="disagree"):
        Policy.load(d)
    contact = {"plane": "contact", "roller_s": list(CONTACT.roller_s), "roller_excess": list(CONTACT.roller_excess),
               "signs": [1, 1, -1, -1], "angle_indices": list(range(ANGLES.start, ANGLES.stop))}
    meta["rule"]["stall"] = stall
    for key, value in (("acting_configs", ["I", "L", "U"]), ("veto_reference", contact)):
        meta["rule"][key] = value                        # either under /6: refused
        (d / "policy.json").write_text(json.dumps(meta))
        with pytest.raises(PolicyFormatError, match="disagree"):
            Policy.load(d)
        meta["rule"][key] = None
    meta["format"] = "jaxtrav-policy/7"                  # under /7 they load, the stall rule optional
    for acting, ref, stall_rule, want in ((["I", "L", "U"], {"plane": "tracks"}, stall, [True, False, True, True]),
                                          (None, contact, None, None), (["U", "I"], contact, stall,
                                                                        [True, False, False, True])):
        meta["rule"].update(acting_configs=acting, veto_reference=ref, stall=stall_rule)
        (d / "policy.json").write_text(json.dumps(meta))
        p = Policy.load(d)
        assert (p.acting if p.acting is None else p.acting.tolist()) == want
        assert (p.contact is None) == (ref["plane"] == "tracks") and (p.stall is None) == (stall_rule is None)
        if p.contact is not None:
            assert p.contact[0].tolist() == list(range(ANGLES.start, ANGLES.stop))
            np.testing.assert_array_equal(p.contact[2], np.float32(CONTACT.roller_s))
    for acting, ref in ((None, None), (["I"], None), (None, {"plane": "tracks"})):
        meta["rule"].update(acting_configs=acting, veto_reference=ref)    # /7 without either rule, or without
        (d / "policy.json").write_text(json.dumps(meta))                  # its plane: refused
        with pytest.raises(PolicyFormatError, match="disagree"):
            Policy.load(d)
    meta["rule"]["veto_reference"] = contact
    for bad in ([], ["I", "I"], ["X"], "I", [0, 2]):
        meta["rule"]["acting_configs"] = bad             # malformed: a format error naming it
        (d / "policy.json").write_text(json.dumps(meta))
        with pytest.raises(PolicyFormatError, match="rule.acting_configs must be"):
            Policy.load(d)
    meta["rule"]["acting_configs"] = None
    for bad in ({**contact, "plane": "ground"}, {**contact, "roller_s": []}, {**contact, "roller_s": [0.1, True, 0.2]},
                {**contact, "roller_excess": [0.0]}, {**contact, "signs": [1, 1, -1]},
                {**contact, "signs": [1, 1, 2, -1]},
                {**contact, "angle_indices": [3, 4, 5, 6]}, {**contact, "angle_indices": [139.0, 140, 141, 142]},
                {k: v for k, v in contact.items() if k != "roller_excess"}, "contact"):
        meta["rule"]["veto_reference"] = bad
        (d / "policy.json").write_text(json.dumps(meta))
        with pytest.raises(PolicyFormatError, match="rule.veto_reference must be"):
            Policy.load(d)


def test_a_policy_json_of_format_8_names_its_stall_escape(exported, tmp_path):
    """Format /8 loads with rule.stall.escape one of the acting configurations (acting_configs null or not, from
    either plane); /8 without it (absent or null) or naming another, /8 without the stall rule or the vetoes' plane,
    and an escape under /6 or /7 are refused, naming the field."""
    import copy
    import shutil
    if exported["student"].stall_escape is None or exported["student"].stall_hold is not None:
        pytest.skip("the student has no stall escape, or holds it (format /10, checked elsewhere)")
    d = tmp_path / "escape"
    shutil.copytree(exported["dir"], d)
    meta = json.loads((d / "policy.json").read_text())
    assert meta["format"] == "jaxtrav-policy/8"

    def load(fmt, stall="keep", **rule):
        m = copy.deepcopy(meta)
        m["format"] = fmt
        m["rule"].update(rule)
        if stall != "keep":
            m["rule"]["stall"] = stall
        (d / "policy.json").write_text(json.dumps(m))
        return Policy.load(d)

    stall = {k: v for k, v in meta["rule"]["stall"].items() if k != "escape"}
    contact = meta["rule"]["veto_reference"]
    for acting, escape, ref, want in ((None, "V", {"plane": "tracks"}, 1), (["I", "L", "U"], "I", contact, 0),
                                      (["U", "L"], "L", {"plane": "tracks"}, 2)):
        assert load("jaxtrav-policy/8", {**stall, "escape": escape}, acting_configs=acting,
                    veto_reference=ref).stall_escape == want
    for bad in (stall, {**stall, "escape": None}, {**stall, "escape": "X"}, {**stall, "escape": "best"},
                {**stall, "escape": 3}, {**stall, "escape": ["U"]}):
        with pytest.raises(PolicyFormatError, match="rule.stall.escape must be"):
            load("jaxtrav-policy/8", bad)
    with pytest.raises(PolicyFormatError, match=r"rule.stall.escape must be one of the acting configurations \['I', "
                                                r"'L', 'U'\]"):
        load("jaxtrav-policy/8", {**stall, "escape": "V"}, acting_configs=["I", "L", "U"])
    with pytest.raises(PolicyFormatError, match="rule.stall None disagree"):          # /8 without the stall rule
        load("jaxtrav-policy/8", None)
    with pytest.raises(PolicyFormatError, match="rule.veto_reference None disagree"):  # nor its plane
        load("jaxtrav-policy/8", {**stall, "escape": "U"}, acting_configs=None, veto_reference=None)
    for fmt, rule in (("jaxtrav-policy/7", {"acting_configs": ["I", "V", "L", "U"]}),
                      ("jaxtrav-policy/6", {"acting_configs": None, "veto_reference": None})):
        for escape in ("U", "best"):
            with pytest.raises(PolicyFormatError, match=f"rule.stall.escape '{escape}' under format '{fmt}'"):
                load(fmt, {**stall, "escape": escape}, **rule)
        assert load(fmt, {**stall, "escape": None}, **rule).stall_escape is None   # null: the best other one
        assert load(fmt, stall, **rule).stall_escape is None                       # as /6 and /7 always were


def test_the_fast_shield_decides_alike_in_every_runtime(exported):
    """On the same ground at 0.45 m/s commanded (and 0.402, just over the fast window's margin) the JAX student, the
    numpy runtime (batch and single sample) and onnxruntime (where installed) shield with the fast window (the
    arm's last lines, any probeable cell): otherwise than the same student without it in some rows, each of them
    a probe of a fast cell that says it is shielded; at 0.40 m/s (and 0.4005, inside the margin) as that student."""
    st, net, norm = exported["student"], exported["net"], exported["norm"]
    if st.shield_fast is None:
        pytest.skip("the student has no fast window")
    import importlib.util
    pol = Policy.load(exported["dir"])
    sess = None
    if importlib.util.find_spec("onnxruntime") is not None:
        from jaxtrav.distill.export import onnx_session
        sess = onnx_session(exported["dir"] / "policy.onnx")
    act = lambda s, x: np.asarray(s.act(net, norm, jnp.asarray(x)))
    usual = dataclasses.replace(st, shield_fast=None, shield_fast_columns=None)
    base = fast_inputs(LAY, 256, seed=79)
    for speed, at in ((0.45, True), (0.402, True), (0.40, False), (0.4005, False)):
        x = base.copy()
        x[:, V_CMD] = speed
        a, a_usual = act(st, x), act(usual, x)
        np.testing.assert_array_equal(pol.forward(x)["action"], a, err_msg=speed)
        decisions = [pol.decide(xi) for xi in x]
        np.testing.assert_array_equal([d.action for d in decisions], a, err_msg=speed)
        if sess is not None:
            np.testing.assert_array_equal(sess.run(["action"], {"sense": x})[0], a, err_msg=speed)
        changed = a != a_usual
        if not at:
            assert not changed.any(), speed
            continue
        assert changed.sum() >= 8, speed
        fast_cells = FAST_CELLS if st.shield_fast_columns is None else WIDE_FAST_CELLS
        assert np.isin(a[changed], np.asarray(fast_cells).ravel() + FIRST_PROBE).all(), speed
        assert all(decisions[i].shielded for i in np.nonzero(changed)[0]), speed


def test_a_policy_json_of_format_9_reads_the_shields_fast_window(exported, tmp_path):
    """Format /9 loads rule.shield.fast (its speed, where v_cmd is, its cells column by column), every other rule
    optional (the stall rule's escape too); the same policy.json without it, under the format of its other rules
    (/3: the veto and the shield), loads and acts as the student without the fast window. /9 without the shield or
    without the fast window, the fast window under /3 or /8, and a malformed one are refused, naming the field."""
    import copy
    import shutil
    st, net, norm = exported["student"], exported["net"], exported["norm"]
    if st.shield_fast is None or st.shield_columns is not None or st.stall_hold is not None:
        pytest.skip("the student has no fast window, its shield is on the outer columns, or it holds its stall escape "
                    "(format /10; checked elsewhere)")
    d = tmp_path / "fast"
    shutil.copytree(exported["dir"], d)
    meta = json.loads((d / "policy.json").read_text())
    assert meta["format"] == "jaxtrav-policy/9"
    keep, absent = object(), object()

    def load(fmt, fast=keep, **rule):
        m = copy.deepcopy(meta)
        m["format"] = fmt
        m["rule"].update(rule)
        if fast is absent:
            m["rule"]["shield"].pop("fast")
        elif fast is not keep:
            m["rule"]["shield"]["fast"] = fast
        (d / "policy.json").write_text(json.dumps(m))
        return Policy.load(d)

    new = load("jaxtrav-policy/9")
    speed, v_cmd, cells = new.shield_fast
    want = FAST_CELLS if st.shield_fast_columns is None else WIDE_FAST_CELLS
    assert (speed, v_cmd, cells.tolist()) == (np.float32(0.401), V_CMD, [k for c in want for k in c])
    x = fast_inputs(LAY, 256, seed=83)
    a_fast = np.asarray(st.act(net, norm, jnp.asarray(x)))
    a_usual = np.asarray(dataclasses.replace(st, shield_fast=None, shield_fast_columns=None).act(net, norm, jnp.asarray(x)))
    assert (a_fast != a_usual).sum() >= 8
    np.testing.assert_array_equal(new.forward(x)["action"], a_fast)
    for fast in (absent, None):                          # before the fast window: as the usual shield
        old = load("jaxtrav-policy/3", fast)
        assert old.shield_fast is None and old.shield_cells.tolist() == [list(c) for c in TRACK_CELLS[13, "furthest"]]
        np.testing.assert_array_equal(old.forward(x)["action"], a_usual)
        np.testing.assert_array_equal([old.decide(xi).action for xi in x[:32]], a_usual[:32])
    for fmt in ("jaxtrav-policy/3", "jaxtrav-policy/8"):
        with pytest.raises(PolicyFormatError, match=f"rule.shield.fast .* under format '{fmt}', which has none"):
            load(fmt)
    with pytest.raises(PolicyFormatError, match="rule.shield None disagree"):
        load("jaxtrav-policy/9", shield=None)
    f = meta["rule"]["shield"]["fast"]
    for bad in (absent, None, {**f, "speed": 0}, {**f, "speed": True}, {**f, "speed": "0.401"}, {**f, "v_cmd_index": 3},
                {**f, "v_cmd_index": LAY.n_inputs}, {**f, "v_cmd_index": float(V_CMD)}, {**f, "cells": []},
                {**f, "cells": [[21], [23, 18]]}, {**f, "cells": [[25, 16], [23, 18]]},
                {**f, "cells": [[21.0, 16], [23, 18]]}, {k: v for k, v in f.items() if k != "speed"}, [0.401]):
        with pytest.raises(PolicyFormatError, match="rule.shield.fast must be"):
            load("jaxtrav-policy/9", bad)
    stall = {"speed_fraction": STALL_SPEED, "current": STALL_CURRENT, **stall_indices(LAY)}
    assert load("jaxtrav-policy/9", stall=stall).stall_escape is None         # /9: the escape optional
    assert load("jaxtrav-policy/9", stall={**stall, "escape": "U"}).stall_escape == U
    with pytest.raises(PolicyFormatError, match="rule.stall.escape must be"):
        load("jaxtrav-policy/9", stall={**stall, "escape": "X"})
    p = load("jaxtrav-policy/9", acting_configs=["I", "L", "U"], veto_reference=None)
    assert p.acting.tolist() == [True, False, True, True] and p.contact is None


def test_the_stall_hold_decides_alike_in_every_runtime(exported):
    """Slow on level known ground in each configuration, stalled or not (:func:`jaxtrav.distill.testvec.held_inputs`),
    the JAX student, the numpy runtime (batch and single sample) and onnxruntime (where installed) hold the escape
    alike: in it and under the hold's speed a drive goes there, where the same student without the hold chooses
    otherwise in some rows (stalled in it, or slow in it with another configuration ranked first); elsewhere, and
    at or over the hold's speed, they decide as that student."""
    st, net, norm = exported["student"], exported["net"], exported["norm"]
    if st.stall_hold is None:
        pytest.skip("the student does not hold its stall escape")
    import importlib.util
    pol, e = Policy.load(exported["dir"]), st.stall_escape
    x = held_inputs(LAY, 400, seed=87, hold=st.stall_hold)
    act = lambda s: np.asarray(s.act(net, norm, jnp.asarray(x)))
    a, a_unheld = act(st), act(dataclasses.replace(st, stall_hold=None))
    np.testing.assert_array_equal(pol.forward(x)["action"], a)
    np.testing.assert_array_equal([pol.decide(xi).action for xi in x], a)
    if importlib.util.find_spec("onnxruntime") is not None:
        from jaxtrav.distill.export import onnx_session
        np.testing.assert_array_equal(onnx_session(exported["dir"] / "policy.onnx").run(["action"], {"sense": x})[0], a)
    slow = (np.arange(len(x)) // 4) % 5 < 3                     # held_inputs' first three speeds: under the hold's
    held = slow & (x[:, CONFIG_ONEHOT].argmax(1) == e)
    np.testing.assert_array_equal(a[~held], a_unheld[~held])
    assert np.isin(a[held], (e, STOP)).all() and (a[held] != a_unheld[held]).sum() >= 8
    np.testing.assert_array_equal(_jax(exported, x)["rule_action"], a)        # the rule by hand, hold and all


def test_a_policy_json_of_format_10_reads_the_stall_hold(exported, tmp_path):
    """Format /10 loads rule.stall.hold (a fraction of the commanded speed) with the stall rule and its escape, every
    other rule optional (the shield and its fast window too); the same policy.json without it, under the format of its
    other rules (/8, or /9 with the fast window), loads and acts as the student without the hold. /10 without the
    hold, the stall rule or its escape, a malformed hold, and a hold under that older format are refused, naming the
    field."""
    import copy
    import shutil
    st, net, norm = exported["student"], exported["net"], exported["norm"]
    if st.stall_hold is None:
        pytest.skip("the student does not hold its stall escape")
    d = tmp_path / "hold"
    shutil.copytree(exported["dir"], d)
    meta = json.loads((d / "policy.json").read_text())
    assert meta["format"] == "jaxtrav-policy/10" and meta["rule"]["stall"]["hold"] == HOLD
    absent = object()

    def load(fmt, hold=HOLD, **rule):
        m = copy.deepcopy(meta)
        m["format"] = fmt
        m["rule"].update(rule)
        if hold is absent:
            m["rule"]["stall"].pop("hold")
        elif m["rule"]["stall"] is not None:
            m["rule"]["stall"]["hold"] = hold
        (d / "policy.json").write_text(json.dumps(m))
        return Policy.load(d)

    x = held_inputs(LAY, 200, seed=89, hold=HOLD)
    a_held = np.asarray(st.act(net, norm, jnp.asarray(x)))
    a_unheld = np.asarray(dataclasses.replace(st, stall_hold=None).act(net, norm, jnp.asarray(x)))
    assert (a_held != a_unheld).sum() >= 8
    new = load("jaxtrav-policy/10")
    assert new.stall_hold == np.float32(HOLD) and new.stall_escape == st.stall_escape
    np.testing.assert_array_equal(new.forward(x)["action"], a_held)
    assert load("jaxtrav-policy/10", 1).stall_hold == 1.0
    before = "jaxtrav-policy/9" if st.shield_fast is not None else "jaxtrav-policy/8"   # the format of its other rules
    for hold in (absent, None):                          # before the hold: as the student without it
        old = load(before, hold)
        assert old.stall_hold is None and old.stall_escape == st.stall_escape
        np.testing.assert_array_equal(old.forward(x)["action"], a_unheld)
        np.testing.assert_array_equal([old.decide(xi).action for xi in x[:40]], a_unheld[:40])
    with pytest.raises(PolicyFormatError, match=f"rule.stall.hold 0.5 under format '{before}', which has none"):
        load(before)
    for bad in (absent, None, 0, 1.5, -0.5, True, "0.5", [0.5]):
        with pytest.raises(PolicyFormatError, match="rule.stall.hold must be"):
            load("jaxtrav-policy/10", bad)
    with pytest.raises(PolicyFormatError, match="rule.stall None disagree"):
        load("jaxtrav-policy/10", stall=None)
    no_escape = {k: v for k, v in meta["rule"]["stall"].items() if k != "escape"}
    with pytest.raises(PolicyFormatError, match="rule.stall.escape must be"):
        load("jaxtrav-policy/10", stall=no_escape)
    p = load("jaxtrav-policy/10", shield=None, acting_configs=None, veto_reference=None, veto_drop=None, v_veto=None)
    assert p.shield_cells is None and p.acting is None and p.contact is None and p.stall_hold == np.float32(HOLD)
    if st.shield_fast is not None:       # the shield without its fast window (absent or null): the usual shield's
        usual = dataclasses.replace(st, shield_fast=None, shield_fast_columns=None)
        xf = fast_inputs(LAY, 256, seed=91)
        a_usual = np.asarray(usual.act(net, norm, jnp.asarray(xf)))
        assert (a_usual != np.asarray(st.act(net, norm, jnp.asarray(xf)))).sum() >= 8
        for shield in ({k: v for k, v in meta["rule"]["shield"].items() if k != "fast"},
                       {**meta["rule"]["shield"], "fast": None}):
            p = load("jaxtrav-policy/10", shield=shield)
            assert p.shield_fast is None and p.shield_cells is not None and p.stall_hold == np.float32(HOLD)
            np.testing.assert_array_equal(p.forward(xf)["action"], a_usual)


def test_the_student_and_the_agent_read_the_same_hazards():
    """The veto's test on the raw input x (student, runtime) and on the observation made from it (agent)."""
    from jaxtrav.agents.qat import Agent, known_hazard
    from jaxtrav.sensing.observation import to_observation
    x = synthetic_inputs(LAY, 256, seed=13)
    h = x[:, LAY.arm_dem_slice]
    on_x = np.asarray(known_hazard(jnp.asarray(h), ~np.isnan(h), x[:, LAY.failed_slice] >= 0.5, 0.45))
    on_obs = np.asarray(Agent.make(SIM.sensing).hazard(to_observation(SIM, jnp.asarray(x)), 0.45))
    np.testing.assert_array_equal(on_x, on_obs)
    assert 0 < on_x.sum() < len(x)


@pytest.mark.parametrize("drop,rise", [(0.25, None), (0.25, 0.1), (None, 0.1)])
def test_the_student_and_the_agent_leave_v_out_over_the_same_steps(drop, rise):
    """The V veto's test on the raw input x (student, runtime) and on the observation made from it (agent):
    the same choice, and V left out of it in some rows."""
    from jaxtrav.agents.qat import Agent
    from jaxtrav.sensing.observation import to_observation
    x = synthetic_inputs(LAY, 256, seed=19)
    q = jnp.asarray(np.random.default_rng(0).normal(size=(len(x), 4)), jnp.float32)
    agent = Agent.make(SIM.sensing, v_veto_drop=drop, v_veto_rise=rise)
    on_obs = np.asarray(agent.choosable(q, to_observation(SIM, jnp.asarray(x))))
    from jaxtrav.agents.qat import without_v
    on_x = np.asarray(without_v(q, LAY.input_step_ahead(jnp.asarray(x), drop, rise)))
    np.testing.assert_array_equal(on_x, on_obs)
    out = np.isinf(on_x[:, 1])
    assert 0 < out.sum() < len(x) and not np.isinf(np.delete(on_x, 1, axis=1)).any()


@pytest.mark.parametrize("line,probe,fast", [(None, "nearest", None), (12, "nearest", None), (14, "nearest", None),
                                             (13, "furthest", None), (None, "nearest", FAST), (13, "furthest", FAST)])
def test_the_student_and_the_agent_shield_the_same_drives(line, probe, fast):
    """The track shield on the raw input x (student, runtime) and on the observation made from it (agent),
    after the veto, its window from the arm's first line or further out, with its fast window above 0.4 m/s or
    without: the same actions, and some drives are shielded; the fast window changes some of them (at 0.45 m/s
    commanded), none at 0.40 m/s."""
    from jaxtrav.agents.qat import Agent
    from jaxtrav.sensing.observation import to_observation
    x = np.concatenate([synthetic_inputs(LAY, 256, seed=17), fast_inputs(LAY, 128, seed=19)])
    x[128:256, LAY.failed_slice] = 0.0                                     # half the synthetic rows without a hazard:
    x[128:256, LAY.arm_dem_slice] = np.clip(x[128:256, LAY.arm_dem_slice], -0.1, 0.1)   # only shallow or unknown
    drives = jnp.asarray(np.arange(len(x)) % 4, jnp.int32)                 # every row a drive
    agent = Agent.make(SIM.sensing, veto_drop=0.45, shield=True, shield_line=line, shield_probe=probe,
                       shield_fast=fast)
    student = Student(LAY, (8,), veto_drop=0.45, shield=True, shield_line=line, shield_probe=probe, shield_fast=fast)
    on_x = np.asarray(student.filtered(drives, jnp.asarray(x)))
    on_obs = np.asarray(agent.filtered(drives, to_observation(SIM, jnp.asarray(x))))
    np.testing.assert_array_equal(on_x, on_obs)
    assert (on_x >= FIRST_PROBE).any() and (on_x < STOP).any() and (on_x == STOP).any()
    usual = np.asarray(dataclasses.replace(student, shield_fast=None).filtered(drives, jnp.asarray(x)))
    at_speed = x[:, V_CMD] > 0.42
    assert (usual[~at_speed] == on_x[~at_speed]).all()
    assert ((usual != on_x).sum() >= 8) == (fast is not None)


def test_the_export_writes_the_format_of_the_newest_rule_it_holds():
    """policy.json's format is the newest its rules need: the fast window over the stall escape and every older rule
    is /9, a chain no exported student above has (checked without exporting)."""
    from jaxtrav.distill.export import policy_meta
    st = _student(HD, True, 13, "furthest", 0.25, 0.1, STALL_SPEED, IVU, CONTACT, U, FAST, None, LAY.wide_columns)
    assert policy_meta(st, st.default_norm(), {}, "x")["format"] == "jaxtrav-policy/9"


def test_wrong_inputs_give_clear_errors(exported):
    pol = Policy.load(exported["dir"])
    x = synthetic_inputs(LAY, 1, seed=0)[0]
    with pytest.raises(TypeError, match="numpy.ndarray"):
        pol.decide(list(x))
    with pytest.raises(TypeError, match="float32"):
        pol.decide(x.astype(np.int32))
    with pytest.raises(ValueError, match=r"\(143,\) or \(N, 143\).*got \(142,\)"):
        pol.decide(x[:-1])
    with pytest.raises(ValueError, match="143"):
        pol.forward(np.zeros((2, 3, 143), np.float32))
    with pytest.raises(ValueError, match="one sample"):
        pol.decide(np.stack([x, x]))
    bad = x.copy()
    bad[LAY.proprio_slice.start] = np.nan
    with pytest.raises(ValueError, match="outside the DEM heights.*pitch"):
        pol.decide(bad)
    bad = x.copy()
    bad[3] = np.inf
    with pytest.raises(ValueError, match="infinite DEM height"):
        pol.decide(bad)


def test_runtime_imports_neither_jax_nor_flax(exported):
    code = ("import sys, numpy as np\n"
            "from jaxtrav.deploy import Policy\n"
            f"p = Policy.load({str(exported['dir'])!r})\n"
            "r = p.check_test_vectors()\n"
            "x = np.load(p.source + '/policy_test_vectors.npz')['x'][0]\n"
            "d = p.decide(x)\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'flax'))\n"
            "print(r['ok'], d.name, bad)\n"
            "assert r['ok'] and not bad, bad\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0, out.stderr + out.stdout


def test_bench_deploy_prints_one_json_line(exported, request):
    pytest.importorskip("onnxruntime", reason="onnxruntime not installed (pip install -e '.[test]')")
    if request.node.callspec.id not in BENCH_CASES:     # a subprocess each; the parity tests cover every rule
        pytest.skip("bench deploy runs on the rule alone and the default's rules")
    out = subprocess.run([sys.executable, "-m", "jaxtrav.bench", "deploy", "--policy", str(exported["dir"]),
                          "--calls", "20", "--repeats", "1"], capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["onnx_us"] > 0 and res["numpy_us"] > 0 and res["same_decisions"] and not res["jax_imported"]


def test_bench_deploy_fresh_student_is_a_loadable_student_run(tmp_path):
    """Without --policy, ``bench deploy`` exports an untrained student it writes first: a run directory that
    the student loader reads (its record has no teacher config)."""
    from jaxtrav.bench.deploy import _fresh_student
    from jaxtrav.distill.dagger import load_student
    _fresh_student(str(tmp_path / "student"))
    st, net, norm, rec = load_student(tmp_path / "student")
    assert rec["teacher"]["run"] is None and st.n_params() > 0 and set(norm) and net


def test_parity_bounds_the_error_relative_to_the_outputs_size():
    """The export's parity check: a few float32 ulps of outputs that reach the tens (2e-5 where one Q value is
    40) pass, the same error where every output is under 1 fails, and so does a different action."""
    from jaxtrav.distill.export import PARITY_TOL, _compare
    ref = {"q_configs": np.array([[40.0, 0.5, 1.0, 2.0], [0.2, 0.5, 0.1, 0.3]]), "gate": np.array([0.3, 0.3]),
           "q_cells": np.zeros((2, 25)), "probe_mask": np.zeros((2, 25), bool), "action": np.array([0, 1])}
    near = dict(ref, q_configs=ref["q_configs"] + np.array([[0, 2e-5, 0, 0], [0, 0, 0, 0]]))
    off = dict(ref, q_configs=ref["q_configs"] + np.array([[0, 0, 0, 0], [0, 2e-5, 0, 0]]))
    assert _compare(near, ref)["max_rel_err"] <= PARITY_TOL < _compare(near, ref)["max_abs_err"]
    assert _compare(off, ref)["max_rel_err"] > PARITY_TOL
    assert not _compare(dict(ref, action=np.array([0, 2])), ref)["same_actions"]
