"""Prototype (val only) of candidate (aaa), the stall escape held on slow known ground: the default's acting rule,
and where the robot is in the stall escape's configuration (U), every arm cell is known and the last decision's
speed is under ``HOLD`` (0.5) times the commanded one, a drive goes in U (the rule's decision to drive or stop is
unchanged, even where the stall rule would leave U). Acting only; the networks are unchanged. It patches
``jaxtrav.agents.qat.Agent.choosable`` (the configuration values every acting path chooses from) and runs the study
as its command line does, so its numbers are read exactly as the default's.

    python 2026-12-25b_aaa_escape_hold_prototype.py gate_eps|crash_draws STUDY_ARGS...

e.g. ``gate_eps --checkpoint checkpoints/rl_quick_s5_mm --eps 0.25 --suite val --val-families all --per-family 16
--dynamics nominal`` plus the default's acting flags (``--stall-escape U`` among them)."""
import sys

import jaxtrav
jaxtrav.configure_xla()
import jax.numpy as jnp

from jaxtrav.agents import qat
from jaxtrav.sensing import observation
from jaxtrav.studies import crash_draws, gate_eps

HOLD = 0.5
default_choosable = qat.Agent.choosable


def held_choosable(self, q_configs, obs):
    """Agent.choosable, then the hold: U at the best value of the choice and the others out where it holds."""
    q = default_choosable(self, q_configs, obs)
    if self.stall_speed is None or self.stall_escape is None:
        return q
    p = self.layout.proprio(obs)
    e = self.stall_escape
    hold = ((self.layout.config_onehot(obs)[..., e] > 0.5) & jnp.all(self.layout.known_arm(obs), axis=-1)
            & (p[..., observation._V_REAL] < HOLD * p[..., observation._V_CMD]))
    # The best value among the configurations (U's own even where the stall rule put it at -inf), so that the
    # rule's decision to drive or stop is the one it would make with U choosable.
    best = jnp.maximum(jnp.max(q, axis=-1, keepdims=True), jnp.asarray(q_configs)[..., e:e + 1])
    only = jnp.where(jnp.arange(q.shape[-1]) == e, best, -jnp.inf)
    return jnp.where(hold[..., None], only, q)


qat.Agent.choosable = held_choosable
study = {"gate_eps": gate_eps, "crash_draws": crash_draws}[sys.argv[1]]
sys.exit(study.main(sys.argv[2:]))
