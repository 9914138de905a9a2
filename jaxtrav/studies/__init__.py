"""Studies that run the whole stack to answer one question each (the top layer, beside ``bench/``):
``backend_agreement`` (MJX and native MuJoCo are one simulator), ``policy_transfer`` (a policy trained on
one backend, evaluated on the other), ``value_trace`` (the values behind a policy's greedy decisions),
``gate_eps`` (a trained run's greedy rule at other thresholds eps on its gate), ``probe_budget`` (what the
time limit leaves for probing: scripted probers from safe by construction to one probe per 0.2 m),
``crash_draws`` (every crash of a run's greedy policy, with the dynamics it was drawn under) and
``physics_switching`` (scripted fixed and switching configurations under physics time steps: where a flipper
switch launches the robot)."""
from __future__ import annotations

import json
import sys
from typing import Callable


def config_or_run_sim(config: str | None, checkpoint: str | None, overrides: list[str]):
    """(sim, its source) for a study that runs no learner: a run's saved sim (``checkpoint``; ``--set`` then
    fails) or an rl config's with its ``overrides`` (``config``)."""
    if checkpoint:
        from jaxtrav.agents.trained import load_rl
        if overrides:
            raise ValueError("--set applies to --config, not to a run's saved sim (--checkpoint)")
        return load_rl(checkpoint).sim, checkpoint
    from jaxtrav.agents.runner import RLConfig
    from jaxtrav.config import load
    return load(RLConfig, config, overrides).sim, config


def run_study(study: Callable[[], dict], json_path: str | None, text: Callable[[dict], str] | None = None) -> int:
    """An entry point's body: run ``study``; on a bad run directory or argument print the error and return 2;
    else print ``text(result)`` (if given), then the result as the last line (JSON), also written to
    ``json_path``; return 0."""
    from jaxtrav.runs import RunError
    try:
        res = study()
    except (RunError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if text is not None:
        print(text(res))
    line = json.dumps(res)
    print(line)
    if json_path:
        with open(json_path, "w") as f:
            f.write(line + "\n")
    return 0
