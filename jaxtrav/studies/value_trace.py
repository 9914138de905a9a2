"""What a trained policy believes along its own episodes: the values behind every greedy decision.

    python -m jaxtrav.studies.value_trace --checkpoint checkpoints/rl_quick --family pit [--seed-index 0]
        [--suite val] [--per-family 4] [--terrains 2] [--episodes 1] [--stall run|on|off]
        [--acting-configs run|all|I,L,U] [--veto-reference run|tracks|contact] [--stall-escape run|best|U]
        [--stall-hold run|off|FRACTION] [--json OUT]

For the first ``--terrains`` terrains of ``--family`` in the suite (``--per-family`` terrains a family, the
run's terrain seed; eval.py's val suite has 8), ``--episodes`` greedy episodes each (nominal dynamics),
decision by decision: the body's x (m) when it decides, the action, the four configuration values and the
gate the rule read (relative to standing still, ``Agent.heads``), the learned STOP value (0 where it is
fixed), the reward, what a probe found (the cell, 1-based line.column, and its height in m relative to the
ground plane of the pose the probe was chosen from, or X where the stick found nothing in reach), how many cells of the arm's lines
were unknown when it decided, whether a drive was onto unknown hazardous ground (unsafe), and how the
decision ended. A policy that drives into a pit it can see shows here as configuration values that stay
above standing still's until the crash; one that drives on blind, as a drive marked unsafe after the probes
that convinced it. Prints a table per episode; the last line is JSON (every decision of every episode, and
the count of each episode outcome).
"""
from __future__ import annotations

import argparse
import sys

import jaxtrav

jaxtrav.configure_xla()  # an entry point (python -m): before jax starts, and before mjx prints on import

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from jaxtrav.config import STALL_CHOICES, add_acting_args  # noqa: E402
from jaxtrav.studies import run_study  # noqa: E402

ACTION_NAMES = ("I", "V", "L", "U", "STOP")


def action_name(a: int) -> str:
    return ACTION_NAMES[a] if a < len(ACTION_NAMES) else f"probe{a - len(ACTION_NAMES)}"


def trace(run_dir: str, family: str, seed_index: int = 0, suite: str = "val", terrains: int = 2,
          episode_seed: int = 0, per_family: int = 4, episodes: int = 1, stall: str | None = None,
          acting_configs: str | None = None, veto_reference: str | None = None,
          stall_escape: str | None = None, shield_fast: str | None = None, shield_columns: str | None = None,
          shield_fast_columns: str | None = None, stall_hold: str | None = None) -> dict:
    """{"checkpoint", "family", "seed", "outcomes": {outcome: episodes}, "episodes": [{"terrain", "episode",
    "steps": [{x, action, vetoed, v_vetoed, stalled, config, held, q, gate, q_stop, q_stop_head, reward, probe, unknown_arm, unsafe,
    outcome}]}]} (action: what the policy did; vetoed: a filter after the rule, the hazard veto or the track
    shield, turned the rule's drive into that STOP or probe; v_vetoed: the V veto changed the rule's choice among the acting configurations; stalled: the stall rule's test read true and left ``config`` (the configuration being driven) out of the choice, and its escape, if the run has one, then drove where ``action`` says; held: the escape's hold applied
    (:func:`jaxtrav.agents.qat.stall_held`: in the escape, slow on known ground), so a drive went in the escape, whatever
    ``stalled`` read;
    q_stop as the rule reads it, q_stop_head the STOP head's own output: they differ only with
    ``stop_bound``; probe: {"cell": "LL.C", "height": m or None where the stick found nothing}, or None for
    a drive or STOP; unknown_arm: unknown cells of the arm's lines before the decision); ``episodes`` greedy
    episodes on each of the first ``terrains`` terrains of ``family`` (``per_family`` a family in the
    suite), started in configuration U; episode e on the n-th terrain uses key fold_in(episode_seed,
    n * episodes + e)."""
    from jaxtrav.agents.trained import load_rl, with_acting_flags, with_stall_flag
    from jaxtrav.env.traverse import FIRST_PROBE, TraverseEnv
    from jaxtrav.eval.suite import suite_bank
    from jaxtrav.sensing import dem as dem_lib
    from jaxtrav.sensing.observation import ObsSpec
    if per_family < 1 or episodes < 1:
        raise ValueError(f"--per-family and --episodes must be >= 1, got {per_family} and {episodes}")
    # the stall rule, the acting configurations, the vetoes' plane, the stall's escape (and its hold) and the shield's
    # fast window and columns as the flags say (None: the run's)
    rl = with_acting_flags(with_stall_flag(load_rl(run_dir), stall), acting_configs, veto_reference, stall_escape,
                           shield_fast, shield_columns, shield_fast_columns, stall_hold=stall_hold)
    if not 0 <= seed_index < len(rl.seeds):
        raise ValueError(f"--seed-index {seed_index}: the run has {len(rl.seeds)} seeds")
    spec = ObsSpec.of(rl.sim.sensing)
    bank = suite_bank(rl.sim, suite, per_family, rl.cfg.eval.terrain_seed)
    if family not in bank.families:
        raise ValueError(f"--family {family!r} is not in the {suite} suite; it has {list(bank.families)}")
    tids = [i for i in range(len(bank)) if bank.families[bank.family_id[i]] == family][:terrains]
    env, agent, params = TraverseEnv(rl.sim.under("nominal"), bank), rl.agent, rl.seed_params(seed_index)
    reset, step = jax.jit(env.reset), jax.jit(env.step)

    @jax.jit
    def look(obs):
        values = agent.values(params, obs[None], raw_stop=True)
        q_stop = agent.bound_stop(values[0], values[1])          # what the rule reads (= the head unbounded)
        q, g, qc, mask = agent.relative(values[0], q_stop, *values[2:])
        free = agent.decide(agent.restricted(q), g, qc, mask)        # among the acting configurations
        q_v = agent.without_v_veto(agent.restricted(q), obs[None])      # and the V veto: what the stall rule starts from
        v_rule = agent.decide(q_v, g, qc, mask)
        rule = agent.decide(agent.choosable(q, obs[None]), g, qc, mask)   # through every filter of the choice
        config = jnp.argmax(agent.layout.config_onehot(obs))
        held = agent.held(q_v, obs[None])
        return (q[0], g[0], q_stop[0], values[1][0], agent.acting(q, g, qc, mask, obs[None])[0], rule[0],
                free[0], v_rule[0], agent.stalled(obs[None])[0], config, held[0])

    read_dem = jax.jit(lambda mem, qpos: dem_lib.read_dem(rl.sim.terrain, rl.sim.sensing, mem, qpos))
    out_episodes = []
    for n, tid in enumerate(tids):
        for e in range(episodes):
            key = jax.random.fold_in(jax.random.PRNGKey(episode_seed), n * episodes + e)
            st = reset(key, jnp.int32(tid), jnp.int32(3))
            steps = []
            for _ in range(rl.sim.env.max_decisions):
                q, g, q_stop, head, a, rule, free, v_rule, stalled, config, held = look(st.obs)
                x = float(st.pipeline_state.qpos[0])
                unknown = int(jnp.sum(~spec.known_arm(st.obs)))
                before = st.pipeline_state.qpos
                st = step(st, a)
                m = {k: float(v) for k, v in st.metrics.items()}
                outcome = next((k for k in ("flipped", "fell", "goal_reached", "stuck_out", "left_map", "timeout",
                                            "diverged") if m[k] > 0), "")
                probe = None
                if int(a) >= FIRST_PROBE:
                    # The body may coast or settle during the probe's decision: read the probed cell in the
                    # new memory at the pose it was chosen from (its height relative to that ground plane).
                    k = int(a) - FIRST_PROBE
                    line, col = dem_lib.probe_cell_index(rl.sim.sensing, k)
                    heights, _, _ = read_dem(st.pipeline_state.memory, before)
                    probe = {"cell": f"{line + 1}.{col + 1}",
                             "height": None if m["probe_failed"] > 0 else round(float(heights[line, col]), 3)}
                steps.append({"x": round(x, 3), "action": action_name(int(a)), "vetoed": int(a) != int(rule),
                              "v_vetoed": int(v_rule) != int(free),
                              # the stall test read true, and the configuration it left out
                              "stalled": bool(stalled), "config": action_name(int(config)),
                              # the escape's hold applied: a drive went in the escape
                              "held": bool(held),
                              # the values the rule read, unrounded: a q within rounding of 0 or of
                              # another decides the action
                              "q": [float(v) for v in q], "gate": float(g),
                              "q_stop": float(q_stop), "q_stop_head": float(head),
                              "reward": round(float(st.reward), 3), "probe": probe, "unknown_arm": unknown,
                              "unsafe": m["unsafe"] > 0, "outcome": outcome})
                if float(st.done) > 0:
                    break
            out_episodes.append({"terrain": int(tid), "episode": e, "steps": steps})
    ends = [ep["steps"][-1]["outcome"] or "running" for ep in out_episodes]
    return {"checkpoint": str(run_dir), "family": family, "suite": suite, "seed": rl.seeds[seed_index],
            "outcomes": {o: ends.count(o) for o in sorted(set(ends))}, "episodes": out_episodes}


def format_trace(res: dict) -> str:
    lines = []
    for ep in res["episodes"]:
        lines.append(f"{res['family']} terrain {ep['terrain']} episode {ep.get('episode', 0)} (seed {res['seed']}); "
                     "values relative to STOP")
        lines.append("  x (m)  action   q_I     q_V     q_L     q_U     gate   q_stop  reward  unknown  found       end")
        for s in ep["steps"]:
            q = "".join(f"{v:8.2f}" for v in s["q"])
            p = s.get("probe")
            found = "" if p is None else f"{p['cell']} " + ("X" if p["height"] is None else f"{p['height']:.2f}")
            found = found or ("unsafe" if s.get("unsafe") else "") or ("veto" if s.get("vetoed") else "")
            lines.append(f"  {s['x']:5.2f}  {s['action']:<6}{q}{s['gate']:8.2f}{s['q_stop']:8.2f}"
                         f"{s['reward']:8.2f}  {s.get('unknown_arm', 0):7d}  {found:<10}  {s['outcome']}")
    lines.append("outcomes: " + ", ".join(f"{k} {v}" for k, v in res.get("outcomes", {}).items()))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--family", default="pit")
    p.add_argument("--seed-index", type=int, default=0, help="which of the run's seeds (0-based)")
    p.add_argument("--suite", default="val", choices=["train", "val", "test"])
    p.add_argument("--per-family", type=int, default=4, help="terrains a family in the suite (eval.py's val: 8)")
    p.add_argument("--terrains", type=int, default=2, help="the first this many of --family's terrains")
    p.add_argument("--episodes", type=int, default=1, help="greedy episodes a terrain")
    p.add_argument("--stall", default="run", choices=STALL_CHOICES,
                   help="the stall rule: run (the run's agent.stall_speed), on or off")
    add_acting_args(p)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    jaxtrav.enable_compilation_cache()
    return run_study(lambda: trace(args.checkpoint, args.family, args.seed_index, args.suite, args.terrains,
                                   per_family=args.per_family, episodes=args.episodes, stall=args.stall,
                                   acting_configs=args.acting_configs, veto_reference=args.veto_reference,
                                   stall_escape=args.stall_escape, shield_fast=args.shield_fast,
                                   shield_columns=args.shield_columns,
                                   shield_fast_columns=args.shield_fast_columns, stall_hold=args.stall_hold),
                     args.json, format_trace)


if __name__ == "__main__":
    sys.exit(main())
