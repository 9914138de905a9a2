"""Physics first: scripted fixed and switching configurations under physics time steps, on eval.py's val
episodes with every val-only family; per family, crashes and launches (peak body angular speed > 3 rad/s).

    python -m jaxtrav.studies.physics_switching [--config configs/quick.yaml | --checkpoint checkpoints/RUN]
        [--suite val] [--dynamics shifted] [--per-family 48] [--episodes-per-terrain 3] [--seed 12345]
        [--timesteps 0.02,0.01] [--policies I,L,U,IL,IILL,LU] [--set key=value ...] [--json OUT]

Why: under dynamics outside the training ranges, a flipper switch between I and L at a 0.02 s physics step
launches the robot off ground that every fixed configuration crosses (a contact artefact of the coarse step,
not a tip-over), and a learner that alternates I and L is charged for it (docs/results.md, candidate (tt)).
This reruns that measurement on any sim and time step, with no learner.

A policy is a string of configuration letters (I, V, L, U), cycled one letter a decision (0.5 s): ``I`` drives
I throughout, ``IL`` alternates I and L every decision, ``IILL`` every two decisions. No policy probes or
stops, so decision t of an episode is at episode time t * decision_dt. Each time step (s; it replaces both
``sim.physics.timestep`` and ``sim.physics.eval_timestep``, so the suite steps at it) rebuilds the env; every
policy at one time step shares one compiled rollout on the same episodes (eval.py's suite, episode key and start
configurations). The sim is the config's ``sim`` (default: the quick
config, what ``python train.py`` trains) or a run's own (``--checkpoint``), with the default reward scales
(:func:`jaxtrav.baseline.closed_loop.closed_loop_sim`) and every val-only family in the val split.

A *crash* is an episode that ended flipped over or fallen; a *launch* episode is one with some decision whose
peak body angular speed (rad/s, the env's ``metrics["reward/ang_rate"] / -env.reward.ang_rate``) exceeds
:data:`LAUNCH_RAD_S`. Prints a table (one row per time step x policy); the last line is JSON: per time step and
policy, the passable episodes, the success rate on passable ground with its bootstrap interval (stratified by
family), crashes on passable and on impassable ground, passable launch episodes, and per family the crashes
and launch episodes (over all of the family's episodes).
"""
from __future__ import annotations

import argparse
import sys

import jaxtrav

jaxtrav.configure_xla()  # an entry point (python -m): before jax starts, and before mjx prints on import

from jaxtrav.config import CONFIG_NAMES  # noqa: E402  (action i drives configuration CONFIG_NAMES[i])
from jaxtrav.studies import config_or_run_sim, run_study  # noqa: E402

LAUNCH_RAD_S = 3.0                                   # rad/s: peak body angular speed of a launch
DEFAULT_TIMESTEPS = (0.02, 0.01)
DEFAULT_POLICIES = ("I", "L", "U", "IL", "IILL", "LU")


def check_policies(policies) -> tuple:
    """``policies`` as a tuple of strings of the letters I, V, L, U; else ValueError naming --policies."""
    policies = tuple(policies)
    bad = [p for p in policies if not p or any(c not in CONFIG_NAMES for c in p)]
    if bad or not policies:
        raise ValueError(f"--policies: {bad if bad else 'none'}; a policy is a string of the configuration "
                         f"letters {', '.join(CONFIG_NAMES)} (one a decision, cycled), e.g. I or IL")
    return policies


def with_timestep(sim, timestep: float):
    """``sim`` with ``physics.timestep`` and ``physics.eval_timestep`` = ``timestep`` (s), so that the suite steps
    at it, validated by the sim's own validation (which names the key: in (0, 0.02] s, a whole number of steps a
    decision, whole-step delays)."""
    import dataclasses
    from jaxtrav.config import ConfigError
    out = dataclasses.replace(sim, physics=dataclasses.replace(sim.physics, timestep=float(timestep),
                                                               eval_timestep=float(timestep)))
    try:
        out.validate("sim")
    except ConfigError as e:
        raise ConfigError(f"--timesteps {timestep:g}: {e}") from None
    return out


def measure(sim, suite: str = "val", per_family: int = 48, episodes_per_terrain: int = 3, seed: int = 12345,
            dynamics: str = "shifted", timesteps=DEFAULT_TIMESTEPS, policies=DEFAULT_POLICIES,
            n_steps: int | None = None, source: str = "") -> dict:
    """{"source", "suite", "dynamics", "episodes", "per_family", "launch_rad_s", "timesteps": {str(dt): {policy:
    {"passable_episodes", "success_rate", "success_ci", "crashes_passable", "crashes_impassable",
    "launch_episodes_passable", "per_family": {family: {"episodes", "crashes", "launch_episodes"}}}}}}: counts
    are episodes of the suite (``episodes`` = terrains x ``episodes_per_terrain``, the same at every time step);
    ``success_rate`` and its 95 % interval ``success_ci`` are over the passable episodes (None if there are
    none). Bad ``policies`` or ``timesteps`` fail (ValueError) before anything is built."""
    import jax.numpy as jnp
    import numpy as np
    from jaxtrav.baseline.closed_loop import closed_loop_sim
    from jaxtrav.compare.report import episode_draws
    from jaxtrav.eval.metrics import bootstrap_ci
    from jaxtrav.eval.rollout import Rollouts
    from jaxtrav.eval.suite import suite_env
    from jaxtrav.studies.gate_eps import val_families_arg, with_val_families
    policies = check_policies(policies)
    try:
        timesteps = tuple(float(t) for t in timesteps)
    except (TypeError, ValueError):
        raise ValueError(f"--timesteps: {list(timesteps)!r} are not numbers (s)") from None
    if not timesteps:
        raise ValueError("--timesteps: none given")
    base = with_val_families(closed_loop_sim(sim), val_families_arg("all"))
    sims = {dt: with_timestep(base, dt) for dt in timesteps}          # every one checked before any is built
    scale = float(base.env.reward.ang_rate)
    if scale <= 0:
        raise ValueError(f"env.reward.ang_rate is {scale}: the peak angular speed cannot be read back")
    decision_dt = float(base.env.decision_dt)
    width = max(len(p) for p in policies)
    # One ParamPolicyFn for every policy (one compilation a time step): the letters as action ids padded to a
    # common width, and the cycle's length; decision t drives letter t % length.
    tables = {p: {"seq": jnp.asarray([CONFIG_NAMES.index(c) for c in p] + [0] * (width - len(p)), jnp.int32),
                  "n": jnp.int32(len(p))} for p in policies}

    def cycle(params, obs, state, key):
        t = jnp.round(state.pipeline_state.time / decision_dt).astype(jnp.int32)      # decision index [B]
        return params["seq"][t % params["n"]]

    out, episodes = {}, None
    for dt, s in sims.items():
        env = suite_env(s, suite, per_family, seed, dynamics=dynamics)
        tids, drawn, k_run = episode_draws(env, episodes_per_terrain, seed)
        episodes = len(tids)
        passable = np.asarray(env.bank.passable, bool)[tids]
        fam = np.asarray(env.bank.family_id)[tids]
        rollouts = Rollouts(env)
        rows = {}
        for p in policies:
            m, alive = rollouts.run(cycle, k_run, tids, drawn, n_steps, params=tables[p])
            a = np.asarray(alive, np.float64)
            ended = {k: (np.asarray(m[k], np.float64) * a).sum(0) > 0 for k in ("success", "flipped", "fell")}
            crash = ended["flipped"] | ended["fell"]
            peak = -np.asarray(m["reward/ang_rate"], np.float64) / scale * a                  # rad/s [T, B]
            launch = (peak > LAUNCH_RAD_S).any(0)
            n_pass = int(passable.sum())
            rows[p] = {"passable_episodes": n_pass,
                       "success_rate": float(ended["success"][passable].mean()) if n_pass else None,
                       "success_ci": bootstrap_ci(ended["success"][passable], fam[passable]),
                       "crashes_passable": int((crash & passable).sum()),
                       "crashes_impassable": int((crash & ~passable).sum()),
                       "launch_episodes_passable": int((launch & passable).sum()),
                       "per_family": {name: {"episodes": int((fam == i).sum()),
                                             "crashes": int(crash[fam == i].sum()),
                                             "launch_episodes": int(launch[fam == i].sum())}
                                      for i, name in enumerate(env.bank.families) if (fam == i).any()}}
        out[str(dt)] = rows
        del rollouts, env                                              # free this time step's compilation
    return {"source": source, "suite": suite, "dynamics": dynamics, "episodes": episodes, "per_family": per_family,
            "launch_rad_s": LAUNCH_RAD_S, "timesteps": out}


def format_switching(res: dict) -> str:
    lines = [f"{res['source']}: {res['suite']} suite, {res['dynamics']} dynamics, {res['episodes']} episodes "
             f"({res['per_family']} terrains a family); launch: peak |w| > {res['launch_rad_s']:g} rad/s",
             "| dt (s) | policy | passable episodes | passable success % [95 % CI] | crashes passable | "
             "crashes impassable | passable launches | families with crashes / launches |",
             "|---|---|---|---|---|---|---|---|"]
    for dt, rows in res["timesteps"].items():
        for p, r in rows.items():
            lo, hi = r["success_ci"]
            ok = "-" if r["success_rate"] is None else f"{100 * r['success_rate']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"
            fams = " ".join(f"{f} {v['crashes']}/{v['launch_episodes']}" for f, v in r["per_family"].items()
                            if v["crashes"] or v["launch_episodes"]) or "-"
            lines.append(f"| {dt} | {p} | {r['passable_episodes']} | {ok} | {r['crashes_passable']} | "
                         f"{r['crashes_impassable']} | {r['launch_episodes_passable']} | {fams} |")
    return "\n".join(lines)


def _floats(text: str) -> tuple:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"--timesteps: {text!r} is not a comma-separated list of seconds") from None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    src = p.add_mutually_exclusive_group()
    src.add_argument("--config", default="configs/quick.yaml", help="an rl config; its sim is used")
    src.add_argument("--checkpoint", default=None, help="a run directory; its saved sim is used")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a --config key")
    p.add_argument("--suite", default="val", choices=["train", "val", "test"])
    p.add_argument("--dynamics", default="shifted", choices=["nominal", "shifted"])
    p.add_argument("--per-family", type=int, default=48)
    p.add_argument("--episodes-per-terrain", type=int, default=3)
    p.add_argument("--seed", type=int, default=12345, help="terrain suite and episode key (eval.py's default)")
    p.add_argument("--timesteps", default=",".join(f"{t:g}" for t in DEFAULT_TIMESTEPS),
                   help="comma-separated physics time steps (s), each replacing sim.physics.timestep and eval_timestep")
    p.add_argument("--policies", default=",".join(DEFAULT_POLICIES),
                   help="comma-separated strings of I, V, L, U, one letter a decision, cycled (IL: alternate)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    policies = tuple(x.strip() for x in args.policies.split(",") if x.strip())
    jaxtrav.enable_compilation_cache()

    def study():
        timesteps = _floats(args.timesteps)
        check_policies(policies)                                     # before the sim loads
        sim, source = config_or_run_sim(args.config, args.checkpoint, args.set)
        return measure(sim, args.suite, args.per_family, args.episodes_per_terrain, args.seed, args.dynamics,
                       timesteps, policies, source=source)
    return run_study(study, args.json, format_switching)


if __name__ == "__main__":
    sys.exit(main())
