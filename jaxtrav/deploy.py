"""numpy-only runtime of an exported student (``python -m jaxtrav.distill.export``): no jax, no flax.

    from jaxtrav.deploy import Policy
    policy = Policy.load("DIR")                 # DIR/policy.npz + DIR/policy.json
    d = policy.decide(x)                        # x: float32 [n_inputs] in policy.input_names order
    d.action, d.name, d.gate, d.q_configs, d.probe_cell, d.probe_cell_name
    out = policy.forward(X)                     # X: [N, n_inputs]: dict of arrays (q_configs, gate, q_cells,
                                                # probe_mask, action)

The input is the raw sensed vector of ``jaxtrav.distill.sense`` (policy.json lists every feature, its unit
and where NaN is allowed): DEM heights with NaN for unknown cells, the arm's failed-probe flags,
proprioception. float32 is expected; float64 is accepted and cast. Anything else fails with a clear error:
another dtype (TypeError), another shape (ValueError), NaN outside the DEM heights or an infinity
(ValueError, naming the features), unless ``check=False``.

The computation is ``jaxtrav.distill.student`` (and the ONNX graph) step by step, in float32:
    v = where(isnan(x), 0, (clip(x, clip_low, clip_high) - shift) / scale); unknown = isnan(x[:n_dem])
    out = MLP(concat(v, unknown)); then the rule with eps (probe / drive / STOP), choosing among the configurations
    ``rule.acting_configs`` (null or absent: all) that, if policy.json's rule has a ``v_veto``, leaves out
    ``v_veto.configuration`` (V) while a known height of the cells ``v_veto.dem_index`` lies more than
    ``v_veto.drop`` m below the tracks or more than ``v_veto.rise`` m above them (each null: no bound that way),
    and, if it has a ``stall``, then leaves out the configuration being driven (``x[stall.config_indices] > 0.5``)
    while the robot is stalled on sensed ground: ``x[stall.v_real_index] < stall.speed_fraction *
    x[stall.v_cmd_index]``, the larger of ``x[stall.current_indices]`` (the main tracks, N m) above
    ``stall.current`` and every height of ``stall.dem_index`` (the arm cells) known; with ``stall.escape`` (a
    configuration's name e, required in format /8, optional in /9; formats /6 and /7 have none and drive the best
    other one), where it fires, the robot is not in e (``x[stall.config_indices[e]] <= 0.5``) and e is still in the
    choice, every other configuration leaves the choice and e takes the best value left (a drive goes in e; the
    decision to drive or stop is unchanged); with ``stall.hold`` too (a fraction of the commanded speed, format /10),
    where the robot is in e (``x[stall.config_indices[e]] > 0.5``), every height of ``stall.dem_index`` is known and
    ``x[stall.v_real_index] < stall.hold * x[stall.v_cmd_index]``, every other configuration leaves the choice and e
    takes the larger of the best value left and its own value before the stall rule (a drive goes in e; the decision
    to drive or stop is the one with e in the choice); then, if policy.json's rule has a ``veto_drop``, the hazard veto: a
    drive becomes STOP while an arm cell is flagged failed or known more than veto_drop m below the tracks (a
    hand-written filter, not learned); then, if it has a ``shield``, the track shield: a drive becomes a probe of a
    track column's first listed arm cell while all of its cells are probeable (``rule.shield.cells``: per track
    column, in the order the shield probes them, ``rule.shield.probe``; the first such column's); with
    ``rule.shield.fast`` (format /9), where the commanded speed ``x[fast.v_cmd_index]`` is above ``fast.speed`` (m/s)
    the shield reads ``fast.cells`` as well (the arm's last lines, per column it reads, furthest first): a column of
    them is blind while any of its cells is probeable, and where one is, the drive becomes a probe of the first
    probeable cell of the first such column (else as above). With ``rule.veto_reference``'s plane "contact" both vetoes compare every known height plus the
    lowest contact's depth below the tracks' plane, from the input's flipper angles: ``lift = max(0, max over
    flippers k and rollers j of signs[k] * sin(x[angle_indices[k]]) * roller_s[j] + roller_excess[j])`` m (its plane
    "tracks", null or absent: lift 0).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np

# A runtime refuses a newer format instead of dropping the filter it adds.
FORMAT_NO_VETO = "jaxtrav-policy/1"  # the rule alone
FORMAT = "jaxtrav-policy/2"          # the rule, then the hazard veto (rule.veto_drop)
FORMAT_SHIELD = "jaxtrav-policy/3"   # the rule, the veto if rule.veto_drop is set, then the track shield (rule.shield)
FORMAT_V_VETO = "jaxtrav-policy/4"   # as /3 (the shield optional), the rule's choice through the V veto (rule.v_veto)
FORMAT_V_RISE = "jaxtrav-policy/5"   # as /4, the V veto with a rise (rule.v_veto.rise; its drop may be null)
FORMAT_STALL = "jaxtrav-policy/6"    # as /5 (the V veto optional, its drop or its rise null), then the stall rule
                                     # on the rule's choice (rule.stall)
FORMAT_ACTING = "jaxtrav-policy/7"   # as /6 (the stall rule optional), the rule's choice only among
                                     # rule.acting_configs first, and the vetoes' heights from rule.veto_reference
FORMAT_STALL_ESCAPE = "jaxtrav-policy/8"   # as /7 (acting_configs null or not, either plane), with the stall
                                           # rule and where it drives (rule.stall.escape)
FORMAT_SHIELD_FAST = "jaxtrav-policy/9"    # as /8 (every rule optional but the shield, the stall's escape too),
                                           # with the shield's fast window at speed (rule.shield.fast)
FORMAT_STALL_HOLD = "jaxtrav-policy/10"    # as /9 (every rule optional, the shield and its fast window too), with
                                           # the stall rule, its escape and the escape's hold (rule.stall.hold)
FORMATS = (FORMAT_NO_VETO, FORMAT, FORMAT_SHIELD, FORMAT_V_VETO, FORMAT_V_RISE, FORMAT_STALL, FORMAT_ACTING,
           FORMAT_STALL_ESCAPE, FORMAT_SHIELD_FAST, FORMAT_STALL_HOLD)


def formats_from(fmt: str) -> tuple:
    """``fmt`` and every later format: those that may carry the part ``fmt`` added."""
    return FORMATS[FORMATS.index(fmt):]


class PolicyFormatError(ValueError):
    """policy.npz / policy.json missing, inconsistent or of another format."""


class Decision(NamedTuple):
    """One decision. ``action`` is the env's action index (0..3 drive I, V, L, U; 4 STOP; 5 + k probe arm
    cell k)."""
    action: int
    name: str                    # "drive_L", "STOP", "probe_l12_c3"
    kind: str                    # "drive", "stop" or "probe"
    configuration: str | None    # the configuration driven in (kind "drive")
    probe_cell: int | None       # arm cell index k (kind "probe")
    probe_cell_name: str | None  # "lLL_cC"
    gate: float
    q_configs: np.ndarray        # [4]
    q_cells: np.ndarray          # [n_arm]
    probe_mask: np.ndarray       # [n_arm] bool: probeable cells
    vetoed: bool = False         # the rule would have driven; the hazard veto made it STOP
    shielded: bool = False       # the rule would have driven; the track shield made it this probe
    v_vetoed: bool = False       # the rule would have driven in V; the V veto left it out of the choice
    stalled: bool = False        # the rule would have driven otherwise: the stall rule left the configuration it
                                 # is stalled in out of the choice, or drove in its escape (or held it)


class Policy:
    """An exported student: weights, normalisation and the rule."""

    def __init__(self, arrays: dict, meta: dict, source: str = ""):
        if meta.get("format") not in FORMATS:
            raise PolicyFormatError(f"{source}: policy.json format {meta.get('format')!r}, expected one of {FORMATS}")
        self.meta = meta
        self.source = source
        inp = meta["input"]
        self.input_names = list(inp["names"])
        self.n_inputs = len(self.input_names)
        b = inp["blocks"]
        self.n_dem = b["dem_heights"][1] - b["dem_heights"][0]
        self.failed = slice(*b["arm_failed"])
        self.arm = slice(*meta["rule"]["arm_cells_dem_index"])
        self.n_arm = self.arm.stop - self.arm.start
        self.eps = np.float32(meta["rule"]["eps"])
        veto = meta["rule"].get("veto_drop")         # absent or null: no veto
        self.veto_drop = None if veto is None else np.float32(veto)
        shield = meta["rule"].get("shield")          # absent or null: no shield
        if (meta["format"] in (FORMAT_SHIELD, FORMAT_SHIELD_FAST) and shield is None) or (
                shield is not None and meta["format"] not in formats_from(FORMAT_SHIELD)):
            raise PolicyFormatError(f"{source}: format {meta['format']!r} and rule.shield {shield!r} disagree")
        self.shield_cells = None if shield is None else self._shield_cells(shield, source)   # [C, lines]
        # (float32 speed, v_cmd index, the fast cells flat [C * lines]: column by column, furthest first), or None
        self.shield_fast = None if shield is None else self._shield_fast(shield.get("fast"), meta["format"], source)
        self.actions = list(meta["actions"])
        self.configurations = list(meta["configurations"])
        v_veto = meta["rule"].get("v_veto")          # absent or null: no V veto
        if (meta["format"] in (FORMAT_V_VETO, FORMAT_V_RISE) and v_veto is None) or (
                v_veto is not None and meta["format"] not in formats_from(FORMAT_V_VETO)):
            raise PolicyFormatError(f"{source}: format {meta['format']!r} and rule.v_veto {v_veto!r} disagree")
        # (config, dem slice, drop or None, rise or None)
        self.v_veto = None if v_veto is None else self._v_veto(v_veto, meta["format"], source)
        stall = meta["rule"].get("stall")            # absent or null: no stall rule
        if (meta["format"] in (FORMAT_STALL, FORMAT_STALL_ESCAPE, FORMAT_STALL_HOLD) and stall is None) or (
                stall is not None and meta["format"] not in formats_from(FORMAT_STALL)):
            raise PolicyFormatError(f"{source}: format {meta['format']!r} and rule.stall {stall!r} disagree")
        # (float32 speed fraction, float32 current, v_real index, v_cmd index, current indices, config indices,
        # dem slice)
        self.stall = None if stall is None else self._stall(stall, source)
        acting = meta["rule"].get("acting_configs")  # absent or null: all configurations
        reference = meta["rule"].get("veto_reference")   # absent or null: the tracks' plane
        plane = reference.get("plane") if isinstance(reference, dict) else reference
        agree = (reference is not None and (acting is not None or plane != "tracks")   # /7: one of them at least
                 if meta["format"] == FORMAT_ACTING else reference is not None   # /8: its plane, the escape its own
                 if meta["format"] == FORMAT_STALL_ESCAPE else True             # /9, /10: either, or neither
                 if meta["format"] in (FORMAT_SHIELD_FAST, FORMAT_STALL_HOLD) else acting is None and reference is None)
        if not agree:
            raise PolicyFormatError(f"{source}: format {meta['format']!r} and rule.acting_configs {acting!r}, "
                                    f"rule.veto_reference {reference!r} disagree")
        self.acting = None if acting is None else self._acting(acting, source)     # bool [n_conf]
        # the configuration index a stall drives, or None: the best other one
        self.stall_escape = None if stall is None else self._escape(stall.get("escape"), meta["format"], source)
        # the float32 speed fraction under which a drive in the escape holds, or None: no hold
        self.stall_hold = None if stall is None else self._hold(stall.get("hold"), meta["format"], source)
        # (angle indices [4], float32 signs [4], roller_s [rollers], roller_excess [rollers]), or None: lift 0
        self.contact = None if reference is None else self._contact(reference, source)
        self.cell_names = [c["name"] for c in meta["cells"]]
        self.n_conf = len(self.configurations)
        try:
            n_layers = len([k for k in arrays if k.startswith("layer") and k.endswith(".weight")])
            self.weights = [np.ascontiguousarray(arrays[f"layer{i}.weight"], np.float32) for i in range(n_layers)]
            self.biases = [np.ascontiguousarray(arrays[f"layer{i}.bias"], np.float32) for i in range(n_layers)]
            norm = {k: np.ascontiguousarray(arrays[f"norm.{k}"], np.float32)
                    for k in ("clip_low", "clip_high", "shift", "scale")}
        except KeyError as e:
            raise PolicyFormatError(f"{source}: policy.npz lacks {e.args[0]!r}") from None
        self.clip_low, self.clip_high, self.shift, self.scale = (norm[k] for k in ("clip_low", "clip_high", "shift",
                                                                                   "scale"))
        sizes = [self.n_inputs + self.n_dem] + [w.shape[1] for w in self.weights]
        if any(v.shape != (self.n_inputs,) for v in norm.values()):
            raise PolicyFormatError(f"{source}: normalisation vectors must have {self.n_inputs} entries")
        for i, (w, bb) in enumerate(zip(self.weights, self.biases)):
            if w.shape != (sizes[i], sizes[i + 1]) or bb.shape != (sizes[i + 1],):
                raise PolicyFormatError(f"{source}: layer{i} has shape {w.shape}/{bb.shape}, expected "
                                        f"({sizes[i]}, {sizes[i + 1]})/({sizes[i + 1]},)")
        if sizes[-1] != self.n_conf + 1 + self.n_arm:
            raise PolicyFormatError(f"{source}: output size {sizes[-1]}, expected {self.n_conf + 1 + self.n_arm}")
        self._strict = np.ones(self.n_inputs, bool)
        self._strict[:self.n_dem] = False          # NaN allowed only in the DEM heights
        self._strict_names = np.array(self.input_names)[self._strict]

    def _shield_cells(self, shield, source: str) -> np.ndarray:
        """rule.shield's cells as int64 [C, lines], or a PolicyFormatError: a non-empty rectangle of integer
        arm indices (not bools) below n_arm."""
        cells = shield.get("cells") if isinstance(shield, dict) else None
        rows = cells if isinstance(cells, list) and cells and all(isinstance(r, list) and r for r in cells) else None
        ok = (rows is not None and len({len(r) for r in rows}) == 1
              and all(type(k) is int and 0 <= k < self.n_arm for r in rows for k in r))
        if not ok:
            raise PolicyFormatError(f"{source}: rule.shield.cells must be [columns][lines] integer arm indices "
                                    f"below {self.n_arm}, got {cells!r}")
        return np.asarray(rows, np.int64)

    def _shield_fast(self, fast, fmt: str, source: str) -> tuple | None:
        """rule.shield.fast as (float32 speed, v_cmd index, the cells flat [C * lines] int64: column by column,
        furthest first), None where the format has none (it must then be absent or null) or, under /10, where it is,
        or a PolicyFormatError: under /9 (and /10, if given) a speed in m/s > 0, the input index of the commanded
        speed in the proprioception and a non-empty rectangle of integer arm indices below n_arm."""
        if fmt == FORMAT_STALL_HOLD and fast is None:     # /10: the fast window optional
            return None
        if fmt not in formats_from(FORMAT_SHIELD_FAST):
            if fast is not None:
                raise PolicyFormatError(f"{source}: rule.shield.fast {fast!r} under format {fmt!r}, which has none "
                                        f"(format {FORMAT_SHIELD_FAST!r} does)")
            return None
        ok = isinstance(fast, dict)
        speed, v_cmd, cells = (fast.get(k) for k in ("speed", "v_cmd_index", "cells")) if ok else (None,) * 3
        rows = cells if isinstance(cells, list) and cells and all(isinstance(r, list) and r for r in cells) else None
        ok = (isinstance(speed, (int, float)) and not isinstance(speed, bool) and speed > 0
              and type(v_cmd) is int and self.n_dem + self.n_arm <= v_cmd < self.n_inputs
              and rows is not None and len({len(r) for r in rows}) == 1
              and all(type(k) is int and 0 <= k < self.n_arm for r in rows for k in r))
        if not ok:
            raise PolicyFormatError(f"{source}: rule.shield.fast must be {{speed: m/s > 0, v_cmd_index: the input "
                                    f"index of the commanded speed in the proprioception, cells: [columns][lines] "
                                    f"integer arm indices below {self.n_arm}}} under format {fmt!r}, got {fast!r}")
        return np.float32(speed), v_cmd, np.asarray(rows, np.int64).reshape(-1)

    def _v_veto(self, v_veto, fmt: str, source: str) -> tuple:
        """rule.v_veto as (configuration index, DEM slice, float32 drop or None, float32 rise or None), or a
        PolicyFormatError. Format /4 has a drop and no rise; /5 a rise and a drop or null; /6 a drop or a rise,
        the other may be null."""
        ok = isinstance(v_veto, dict)
        keys = ("configuration", "dem_index", "drop", "rise")
        conf, cells, drop, rise = (v_veto.get(k) for k in keys) if ok else (None,) * 4
        height = lambda h: isinstance(h, (int, float)) and not isinstance(h, bool) and h > 0
        either = (drop is not None or rise is not None) and all(h is None or height(h) for h in (drop, rise))
        bounded = {FORMAT_V_VETO: height(drop) and rise is None,     # from /6 on: either bound, or both
                   FORMAT_V_RISE: height(rise) and (drop is None or height(drop))}.get(fmt, either)
        ok = (conf in self.configurations and isinstance(cells, list) and len(cells) == 2
              and all(type(k) is int for k in cells) and 0 <= cells[0] < cells[1] <= self.n_dem and bounded)
        if not ok:
            bounds = {FORMAT_V_VETO: "drop: m > 0, no rise", FORMAT_V_RISE: "rise: m > 0, drop: m > 0 or null"}.get(
                fmt, "drop and rise: m > 0 or null, not both null")
            raise PolicyFormatError(f"{source}: rule.v_veto must be {{configuration: one of {self.configurations}, "
                                    f"dem_index: [start, stop] inside the {self.n_dem} DEM heights, {bounds}}}, "
                                    f"got {v_veto!r}")
        return (self.configurations.index(conf), slice(*cells), None if drop is None else np.float32(drop),
                None if rise is None else np.float32(rise))

    def _stall(self, stall, source: str) -> tuple:
        """rule.stall as (float32 speed fraction, float32 current, v_real index, v_cmd index, current indices
        [2], config indices [one a configuration], DEM slice), or a PolicyFormatError: a fraction in (0, 1], a
        current > 0, integer indices into the proprioception and a DEM slice."""
        ok = isinstance(stall, dict)
        keys = ("speed_fraction", "current", "v_real_index", "v_cmd_index", "current_indices", "config_indices",
                "dem_index")
        speed, current, v_real, v_cmd, cur, conf, cells = (stall.get(k) for k in keys) if ok else (None,) * 7
        number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
        index = lambda k: type(k) is int and self.n_dem + self.n_arm <= k < self.n_inputs
        indices = lambda v, n: isinstance(v, list) and len(v) == n and all(index(k) for k in v)
        n_conf = len(self.configurations)
        ok = (number(speed) and 0 < speed <= 1 and number(current) and current > 0 and index(v_real)
              and index(v_cmd) and indices(cur, 2) and indices(conf, n_conf) and isinstance(cells, list)
              and len(cells) == 2 and all(type(k) is int for k in cells) and 0 <= cells[0] < cells[1] <= self.n_dem)
        if not ok:
            raise PolicyFormatError(f"{source}: rule.stall must be {{speed_fraction: in (0, 1], current: N m > 0, "
                                    f"v_real_index, v_cmd_index: input indices of the proprioception, "
                                    f"current_indices: 2 of them, config_indices: {n_conf} of them, dem_index: "
                                    f"[start, stop] inside the {self.n_dem} DEM heights}}, got {stall!r}")
        return (np.float32(speed), np.float32(current), v_real, v_cmd, np.asarray(cur, np.int64),
                np.asarray(conf, np.int64), slice(*cells))

    def _escape(self, escape, fmt: str, source: str) -> int | None:
        """rule.stall.escape as a configuration index (None under the formats before /8, where it must be absent
        or null, and under /9 where it is), or a PolicyFormatError: under /8 and /10 (and /9, if given) the name of
        one of the configurations the rule chooses among."""
        if fmt == FORMAT_SHIELD_FAST and escape is None:    # /9: the stall rule's escape optional
            return None
        if fmt not in formats_from(FORMAT_STALL_ESCAPE):
            if escape is not None:
                raise PolicyFormatError(f"{source}: rule.stall.escape {escape!r} under format {fmt!r}, which has none "
                                        f"(format {FORMAT_STALL_ESCAPE!r} does)")
            return None
        choosable = [c for i, c in enumerate(self.configurations) if self.acting is None or self.acting[i]]
        if not (isinstance(escape, str) and escape in choosable):
            raise PolicyFormatError(f"{source}: rule.stall.escape must be one of the acting configurations "
                                    f"{choosable} under format {fmt!r}, got {escape!r}")
        return self.configurations.index(escape)

    def _hold(self, hold, fmt: str, source: str):
        """rule.stall.hold as a float32 fraction of the commanded speed (None under the formats before /10, where it
        must be absent or null), or a PolicyFormatError: under /10 a fraction in (0, 1] (the escape is there, as
        :meth:`_escape` requires)."""
        if fmt != FORMAT_STALL_HOLD:
            if hold is not None:
                raise PolicyFormatError(f"{source}: rule.stall.hold {hold!r} under format {fmt!r}, which has none "
                                        f"(format {FORMAT_STALL_HOLD!r} does)")
            return None
        if not (isinstance(hold, (int, float)) and not isinstance(hold, bool) and 0 < hold <= 1):
            raise PolicyFormatError(f"{source}: rule.stall.hold must be a fraction of the commanded speed in (0, 1] "
                                    f"under format {fmt!r}, got {hold!r}")
        return np.float32(hold)

    def _acting(self, acting, source: str) -> np.ndarray:
        """rule.acting_configs as bool [n_conf] (which configurations the rule chooses among), or a
        PolicyFormatError: distinct names of the configurations, at least one."""
        ok = (isinstance(acting, list) and acting and all(isinstance(c, str) and c in self.configurations
                                                          for c in acting) and len(set(acting)) == len(acting))
        if not ok:
            raise PolicyFormatError(f"{source}: rule.acting_configs must be null or distinct names of "
                                    f"{self.configurations}, at least one, got {acting!r}")
        return np.asarray([c in acting for c in self.configurations])

    def _contact(self, reference, source: str) -> tuple | None:
        """rule.veto_reference as None (plane "tracks") or (angle indices [4], float32 signs [4], roller_s
        [rollers], roller_excess [rollers]) (plane "contact"), or a PolicyFormatError."""
        plane = reference.get("plane") if isinstance(reference, dict) else None
        if plane == "tracks":
            return None
        keys = ("angle_indices", "signs", "roller_s", "roller_excess")
        angles, signs, s, e = (reference.get(k) for k in keys) if plane == "contact" else (None,) * 4
        number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
        numbers = lambda v: isinstance(v, list) and v and all(number(k) for k in v)
        ok = (isinstance(angles, list) and len(angles) == 4
              and all(type(k) is int and self.n_dem + self.n_arm <= k < self.n_inputs for k in angles)
              and isinstance(signs, list) and len(signs) == 4 and all(number(k) and k in (1, -1) for k in signs)
              and numbers(s) and numbers(e) and len(s) == len(e))
        if not ok:
            raise PolicyFormatError(f"{source}: rule.veto_reference must be {{plane: \"tracks\"}} or {{plane: "
                                    f"\"contact\", angle_indices: 4 input indices of the proprioception, signs: 4 of "
                                    f"1 or -1, roller_s, roller_excess: m, one each a roller}}, got {reference!r}")
        return (np.asarray(angles, np.int64), np.asarray(signs, np.float32), np.asarray(s, np.float32),
                np.asarray(e, np.float32))

    @classmethod
    def load(cls, path) -> Policy:
        """From a directory holding policy.npz and policy.json (or the path of either file)."""
        path = Path(path)
        d = path if path.is_dir() else path.parent
        npz, js = d / "policy.npz", d / "policy.json"
        for f in (npz, js):
            if not f.exists():
                raise PolicyFormatError(f"{f} not found (export with: python -m jaxtrav.distill.export)")
        meta = json.loads(js.read_text())
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        return cls(arrays, meta, str(d))

    @property
    def n_params(self) -> int:
        return int(sum(w.size + b.size for w, b in zip(self.weights, self.biases)))

    # ------------------------------------------------------------------------------------------ checks
    def _as_input(self, x) -> np.ndarray:
        """x as float32 [N, n], or a TypeError / ValueError that says what is expected."""
        if not isinstance(x, np.ndarray):
            raise TypeError(f"input must be a numpy.ndarray of float32 with shape ({self.n_inputs},) or "
                            f"(N, {self.n_inputs}), got {type(x).__name__}")
        if x.dtype != np.float32:
            if x.dtype != np.float64:
                raise TypeError(f"input dtype must be float32 (or float64), got {x.dtype}")
            x = x.astype(np.float32)
        if x.ndim not in (1, 2) or x.shape[-1] != self.n_inputs:
            raise ValueError(f"input shape must be ({self.n_inputs},) or (N, {self.n_inputs}) "
                             f"(dem heights {self.n_dem}, arm failed flags {self.n_arm}, proprio "
                             f"{self.n_inputs - self.n_dem - self.n_arm}; names in policy.json), got {x.shape}")
        return x[None] if x.ndim == 1 else x

    def _invalid(self, x, nan) -> None:
        """Raise the ValueError for NaN outside the DEM heights or an infinity anywhere (called only when a
        cheap check found one)."""
        bad = nan[:, self.n_dem:] | np.isinf(x[:, self.n_dem:])
        if bad.any():
            names = sorted(set(self._strict_names[np.nonzero(bad)[1]]))
            raise ValueError(f"input has NaN or inf outside the DEM heights (only an unknown DEM cell may be "
                             f"NaN): {', '.join(names[:8])}{' ...' if len(names) > 8 else ''}")
        if np.isinf(x[:, :self.n_dem]).any():
            raise ValueError("input has an infinite DEM height (unknown cells are NaN, not inf)")
        raise ValueError("input has a value too large to process (the finite sum overflows float32)")

    # ------------------------------------------------------------------------------------------ compute
    def _net(self, x, nan):
        """x [..., n] with its NaN mask -> network outputs [..., 30]: normalise in place into one buffer
        (values, NaN -> 0, then the unknown mask), then the MLP. Serves the batch and the 1-D path."""
        n = self.n_inputs
        z = np.empty(x.shape[:-1] + (n + self.n_dem,), np.float32)
        v = z[..., :n]
        np.maximum(x, self.clip_low, out=v)
        np.minimum(v, self.clip_high, out=v)
        np.subtract(v, self.shift, out=v)
        np.divide(v, self.scale, out=v)
        np.copyto(v, 0.0, where=nan)
        z[..., n:] = nan[..., :self.n_dem]
        h = z
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = h @ w
            h += b
            if i < last:
                np.maximum(h, 0.0, out=h)
        return h

    def forward(self, x, check: bool = True) -> dict:
        """x [n] or [N, n] -> {"q_configs" [N, 4], "gate" [N], "q_cells" [N, n_arm], "probe_mask" [N, n_arm],
        "action" [N] int64} (always batched). ``check``: reject NaN outside the DEM heights and infinities."""
        x = self._as_input(x)
        nan = np.isnan(x)
        if check and (nan[:, self.n_dem:].any() or not np.isfinite(np.sum(x, where=~nan))):
            self._invalid(x, nan)
        h = self._net(x, nan)
        nc = self.n_conf
        q, gate, qc = h[:, :nc], h[:, nc], h[:, nc + 1:]
        mask = nan[:, self.arm] & (x[:, self.failed] < 0.5)
        probe = (gate >= self.eps) & mask.any(axis=1)
        cell = np.argmax(np.where(mask, qc, -np.inf), axis=1)
        lift = self._lift(x)
        qd = q if self.acting is None else np.where(self.acting, q, np.float32(-np.inf))
        qd = qd if self.v_veto is None else self._without_v(qd, x, lift)
        qd = qd if self.stall is None else self._stall_rule(qd, x)
        drive = np.where(qd.max(axis=1) > 0, np.argmax(qd, axis=1), nc)
        if self.veto_drop is not None:
            drive = np.where(self._hazard(x[:, self.arm], x[:, self.failed], lift), nc, drive)
        action = np.where(probe, nc + 1 + cell, drive).astype(np.int64)
        if self.shield_cells is not None:
            blind, shield_cell = self._blind(mask, x)
            action = np.where((action < nc) & blind, nc + 1 + shield_cell, action)
        return {"q_configs": q, "gate": gate, "q_cells": qc, "probe_mask": mask, "action": action}

    def _blind(self, mask, x):
        """The shield's test on the probe mask [..., n_arm] of x [..., n] -> (blind [...]: all of some track
        column's cells are probeable, cell [...]: the first listed cell of the first such column); with
        rule.shield.fast, where x's commanded speed is above its speed: any of some column's fast cells is
        probeable, cell: the first probeable one of them (column by column, furthest first)."""
        col_blind = np.all(mask[..., self.shield_cells], axis=-1)              # [..., C]
        blind, cell = col_blind.any(axis=-1), self.shield_cells[np.argmax(col_blind, axis=-1), 0]
        if self.shield_fast is None:
            return blind, cell
        speed, v_cmd, flat = self.shield_fast
        # the first probeable cell in column-by-column order lies in the first column with one
        far = mask[..., flat]                                                  # [..., C * lines]
        use = (x[..., v_cmd] > speed) & far.any(axis=-1)
        return blind | use, np.where(use, flat[np.argmax(far, axis=-1)], cell)

    def _lift(self, x):
        """[...] float32 m >= 0 added to the known heights of x [..., n] before the vetoes compare them: the lowest
        contact's depth below the tracks' plane from x's flipper angles (rule.veto_reference), or None (plane
        "tracks": nothing added)."""
        if self.contact is None:
            return None
        angles, signs, s, e = self.contact
        reach = (np.sin(x[..., angles]) * signs)[..., None] * s + e          # [..., 4, rollers]
        return np.maximum(np.max(reach, axis=(-2, -1)), np.float32(0.0))

    def _without_v(self, q, x, lift=None):
        """q_configs [..., n_conf] with the V veto's configuration at -inf where a known height of its cells
        in x [..., n] (plus ``lift`` [...], if any) lies below -drop or above rise (NaN, unknown, compares
        False)."""
        conf, cells, drop, rise = self.v_veto
        h = x[..., cells] if lift is None else x[..., cells] + lift[..., None]
        with np.errstate(invalid="ignore"):
            off = np.zeros(h.shape, bool)
            if drop is not None:
                off |= h < -drop
            if rise is not None:
                off |= h > rise
            deep = np.any(off, axis=-1)
        q = q.copy()
        q[..., conf] = np.where(deep, np.float32(-np.inf), q[..., conf])
        return q

    def _stall_rule(self, q, x):
        """q_configs [..., n_conf] through the stall rule on x [..., n] (:meth:`_without_stalled`), then its escape
        if rule.stall has one (:meth:`_stall_escape_to`), then the escape's hold if it has one (:meth:`_stall_hold_to`,
        reading the escape's value in ``q`` as the stall rule found it)."""
        stalled = self._stalled(x)
        out = self._without_stalled(q, x, stalled)
        out = out if self.stall_escape is None else self._stall_escape_to(out, x, stalled)
        return out if self.stall_hold is None else self._stall_hold_to(out, q, x)

    def _stalled(self, x):
        """[...] bool: the stall rule's test on x [..., n]: the robot is stalled on sensed ground, slower than the
        speed fraction of the commanded speed, a main track's current above the stall current, and every height
        of its DEM cells (the arm's) known."""
        speed, current, v_real, v_cmd, cur, _, cells = self.stall
        return ((x[..., v_real] < speed * x[..., v_cmd]) & (np.max(x[..., cur], axis=-1) > current)
                & ~np.isnan(x[..., cells]).any(axis=-1))

    def _without_stalled(self, q, x, stalled):
        """q_configs [..., n_conf] with the configuration being driven (one-hot in x [..., n]) at -inf where
        ``stalled`` [...] (:meth:`_stalled`)."""
        conf = self.stall[5]
        return np.where(stalled[..., None] & (x[..., conf] > 0.5), np.float32(-np.inf), q)

    def _stall_escape_to(self, q, x, stalled):
        """q_configs [..., n_conf] (after :meth:`_without_stalled`) with the escape configuration at their best
        value and the others at -inf where ``stalled`` [...], the robot is not in the escape (its one-hot in
        x [..., n] at most 0.5) and the escape is still in the choice (finite): a drive goes there, the decision
        to drive or stop is unchanged."""
        e = self.stall_escape
        go = stalled & (x[..., self.stall[5][e]] <= 0.5) & np.isfinite(q[..., e])
        only = np.where(np.arange(self.n_conf) == e, np.max(q, axis=-1, keepdims=True), np.float32(-np.inf))
        return np.where(go[..., None], only, q)

    def _stall_hold_to(self, q, q_own, x):
        """q_configs [..., n_conf] (after :meth:`_stall_escape_to`) with the escape configuration at the larger of
        their best value and its own in q_own [..., n_conf] (before the stall rule) and the others at -inf where the
        robot is in the escape (its one-hot in x [..., n] above 0.5), every height of the stall rule's DEM cells is
        known, the last decision's speed is under the hold times the commanded one and the escape was choosable
        before the stall rule (finite in q_own): a drive goes there, the decision to drive or stop the one with the
        escape in the choice."""
        e = self.stall_escape
        _, _, v_real, v_cmd, _, conf, cells = self.stall
        held = ((x[..., conf[e]] > 0.5) & ~np.isnan(x[..., cells]).any(axis=-1)
                & (x[..., v_real] < self.stall_hold * x[..., v_cmd]) & np.isfinite(q_own[..., e]))
        best = np.maximum(np.max(q, axis=-1, keepdims=True), q_own[..., e:e + 1])
        only = np.where(np.arange(self.n_conf) == e, best, np.float32(-np.inf))
        return np.where(held[..., None], only, q)

    def _hazard(self, heights, failed, lift=None):
        """The veto's test on arm heights [..., n_arm] (NaN unknown; plus ``lift`` [...], if any) and failed
        flags [..., n_arm]."""
        heights = heights if lift is None else heights + lift[..., None]
        with np.errstate(invalid="ignore"):
            return np.any((failed >= 0.5) | (heights < -self.veto_drop), axis=-1)

    def decide(self, x, check: bool = True) -> Decision:
        """One sample x [n] (or [1, n]) -> its Decision. The same computation as :meth:`forward`, on 1-D
        arrays (the single-sample path the robot runs)."""
        x = self._as_input(x)
        if x.shape[0] != 1:
            raise ValueError(f"decide takes one sample ({self.n_inputs},); use forward for a batch of {x.shape[0]}")
        x = x[0]
        nan = np.isnan(x)
        if check and (nan[self.n_dem:].any() or not np.isfinite(np.sum(x, where=~nan))):
            self._invalid(x[None], nan[None])
        h = self._net(x, nan)
        nc = self.n_conf
        q, gate, qc = h[:nc], float(h[nc]), h[nc + 1:]
        mask = nan[self.arm] & (x[self.failed] < 0.5)
        def probe(k: int, shielded: bool = False, v_vetoed: bool = False, stalled: bool = False) -> Decision:
            a = nc + 1 + k
            return Decision(a, self.actions[a], "probe", None, k, self.cell_names[k], gate, q, qc, mask,
                            shielded=shielded, v_vetoed=v_vetoed, stalled=stalled)
        if gate >= self.eps and mask.any():
            return probe(int(np.argmax(np.where(mask, qc, -np.inf))))
        lift = self._lift(x)
        qa = q if self.acting is None else np.where(self.acting, q, np.float32(-np.inf))
        qv = qa if self.v_veto is None else self._without_v(qa, x, lift)
        qd = qv if self.stall is None else self._stall_rule(qv, x)
        c = int(np.argmax(qd))
        free = int(np.argmax(qa))                          # the rule's drive without the V veto
        v_vetoed = bool(qa[free] > 0 and qv[free] != qa[free])
        unstalled = int(np.argmax(qv))                     # the rule's drive without the stall rule: it changed
        stalled = bool(qv[unstalled] > 0 and qd[unstalled] != qv[unstalled])   # the choice iff it moved that value
        vetoed = bool(qd[c] > 0 and self.veto_drop is not None and self._hazard(x[self.arm], x[self.failed], lift))
        if qd[c] <= 0 or vetoed:
            return Decision(nc, self.actions[nc], "stop", None, None, None, gate, q, qc, mask, vetoed,
                            v_vetoed=v_vetoed, stalled=stalled)
        blind, cell = self._blind(mask, x) if self.shield_cells is not None else (False, 0)
        if blind:
            return probe(int(cell), shielded=True, v_vetoed=v_vetoed, stalled=stalled)
        return Decision(c, self.actions[c], "drive", self.configurations[c], None, None, gate, q, qc, mask,
                        v_vetoed=v_vetoed, stalled=stalled)

    __call__ = decide

    def check_test_vectors(self, path=None, atol: float = 1e-5) -> dict:
        """Run policy_test_vectors.npz (written by the export) and compare: {"max_abs_err", "same_actions", "n"}."""
        path = Path(path) if path else Path(self.source) / "policy_test_vectors.npz"
        with np.load(path) as z:
            ref = {k: z[k] for k in z.files}
        got = self.forward(ref["x"], check=False)
        err = max(float(np.max(np.abs(got[k].astype(np.float64) - ref[k]))) for k in ("q_configs", "gate", "q_cells"))
        return {"max_abs_err": err, "same_actions": bool(np.array_equal(got["action"], ref["action"])),
                "ok": bool(err <= atol and np.array_equal(got["action"], ref["action"])), "n": len(ref["x"])}
