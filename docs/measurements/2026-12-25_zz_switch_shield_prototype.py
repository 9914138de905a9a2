"""Prototype (val only) of candidate (zz), the switch shield: the default's acting rule, and where its action drives a
configuration other than the one being driven (a flipper switch) while a DEM column under a flipper contact line
(the outer columns, 0-based 0 and 4) has both cells of the shield's window (lines 13-14, where the front flippers'
tips land) probeable, the drive becomes a probe of that column's furthest cell. Acting only; the networks are
unchanged. It patches ``jaxtrav.studies.gate_eps.eps_policy`` (the policy both studies act with) and runs the
studies as their command lines do, so its numbers are read exactly as the default's.

    python 2026-12-25_zz_switch_shield_prototype.py [--into-u | --u-veto] gate_eps|crash_draws STUDY_ARGS...

With ``--into-u`` (candidate (zz2)) only a switch into U, the configuration that lowers the front flippers onto the
ground ahead and lifts the body onto them, is shielded; without it (candidate (zz)) every switch is. With
``--u-veto`` (candidate (zz3)) nothing is probed: U is left out of the rule's choice (its value at -inf before the
rule, as the V veto does) while the robot is not in U and an outer column's window is unknown, so the rule drives on
in the best other configuration, or stops.

e.g. ``gate_eps --checkpoint checkpoints/rl_quick_s5_mm --eps 0.25 --suite val --val-families all --per-family 16
--dynamics nominal`` plus the default's acting flags."""
import sys

import jaxtrav
jaxtrav.configure_xla()
import jax.numpy as jnp

from jaxtrav.agents.qat import N_CONFIGS
from jaxtrav.config import CONFIG_NAMES
from jaxtrav.env.traverse import FIRST_PROBE
from jaxtrav.studies import crash_draws, gate_eps

default_policy = gate_eps.eps_policy
mode = sys.argv[1] if sys.argv[1] in ("--into-u", "--u-veto") else None
into_u, u_veto = mode == "--into-u", mode == "--u-veto"
args = sys.argv[2:] if mode else sys.argv[1:]
U = CONFIG_NAMES.index("U")


def u_veto_policy(agent, drop, shield_line=None, shield_probe="nearest"):
    """gate_eps.eps_policy with U left out of the rule's choice where the robot is not in U and an outer column's
    shield window is all probeable."""
    from jaxtrav.agents.qat import decide, shield_drives, veto_drives
    lay = agent.layout

    def pol(p, obs, state, key):
        q, g, qc, m = agent.heads(p["net"], obs)
        q = agent.choosable(q, obs)
        outer, _ = lay.blind_cells(lay.probe_mask(obs), lay.outer_columns, first_line=shield_line,
                                   probe=shield_probe)
        not_u = jnp.argmax(lay.config_onehot(obs), axis=-1) != U
        q = jnp.where((p["shield"] & outer & not_u)[..., None] & (jnp.arange(N_CONFIGS) == U), -jnp.inf, q)
        act = decide(q, g, qc, m, p["eps"])
        act = jnp.where(p["veto"], veto_drives(act, agent.hazard(obs, drop)), act)
        blind, cell = lay.blind_ahead(obs, agent.shield_columns, first_line=shield_line, probe=shield_probe,
                                      fast_speed=agent.shield_fast, fast_columns=agent.shield_fast_columns)
        return jnp.where(p["shield"], shield_drives(act, blind, cell), act)
    return pol


def switch_shield_policy(agent, drop, shield_line=None, shield_probe="nearest"):
    pol = default_policy(agent, drop, shield_line, shield_probe)
    lay = agent.layout

    def switch_pol(p, obs, state, key):
        act = pol(p, obs, state, key)
        current = jnp.argmax(lay.config_onehot(obs), axis=-1)
        switch = (act < N_CONFIGS) & (act != current)
        if into_u:
            switch = switch & (act == U)
        blind, cell = lay.blind_cells(lay.probe_mask(obs), lay.outer_columns, first_line=shield_line,
                                      probe=shield_probe)
        return jnp.where(p["shield"] & switch & blind, FIRST_PROBE + cell, act).astype(jnp.int32)
    return switch_pol


gate_eps.eps_policy = u_veto_policy if u_veto else switch_shield_policy
study = {"gate_eps": gate_eps, "crash_draws": crash_draws}[args[0]]
what = ("(zz3): U not chosen over an unknown outer window" if u_veto else
        "(zz2): the switch shield on the outer columns, switches into U only" if into_u else
        "(zz): the switch shield on the outer columns")
print(f"candidate {what} (prototype, docs/measurements/2026-12-25_zz_switch_shield_prototype.py)", flush=True)
sys.exit(study.main(args[1:]))
