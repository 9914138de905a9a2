"""Diagnostic, val only, not a candidate: the default's acting rule with the track shield's blind test changed from
"every window cell of a track column unknown" to "any window cell of a track column unknown" (the furthest unknown
one is probed), patched into ObsSpec.blind_cells for this process only. Usage: STUDY ARGS..., where STUDY is
gate_eps or crash_draws and ARGS are that study's command-line flags."""
import sys

import jaxtrav
jaxtrav.configure_xla()
import jax.numpy as jnp

from jaxtrav.sensing import observation
from jaxtrav.sensing.observation import SHIELD_LINES


def blind_cells_any(self, can, columns=None, lines=SHIELD_LINES, first_line=None, probe="nearest"):
    idx = jnp.asarray(self.shield_cells(columns, lines, first_line, probe), jnp.int32)   # [C, lines]
    m = can[..., idx]                                                      # [..., C, lines]
    col_blind = jnp.any(m, axis=-1)                                        # [..., C]
    first = jnp.argmax(col_blind, axis=-1)                                 # [...]
    row = jnp.take_along_axis(m, first[..., None, None], axis=-2)[..., 0, :]   # [..., lines]
    k = jnp.argmax(row, axis=-1)                                           # first unknown cell in probe order
    return jnp.any(col_blind, axis=-1), idx[first, k]


observation.ObsSpec.blind_cells = blind_cells_any
study, args = sys.argv[1], sys.argv[2:]
if study == "gate_eps":
    from jaxtrav.studies.gate_eps import main
elif study == "crash_draws":
    from jaxtrav.studies.crash_draws import main
else:
    raise SystemExit(f"unknown study {study!r}")
sys.exit(main(args))
