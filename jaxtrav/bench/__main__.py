"""Benchmarks, measured side by side in one run, and studies.
``python -m jaxtrav.bench {sim,frontier,deploy,hazards,steps,seeds,dynamics,train,rollout}``.

sim       env decisions/s at batch 64, 256, 1024 for the MJX and native backends, and raw
          ``mujoco.rollout`` (2 threads) on the same MJCF, states and controls; the last line is one JSON
          object (mjx_physics_steps_per_s, native_physics_steps_per_s, ratio, decisions_per_s at batch 256,
          native_backend_decisions_per_s, native_backend_vs_raw, ...).
frontier  model variants (rollers, time step, solver iterations, MJX contact cap): native and MJX
          decisions/s at batch 256 and the behaviour matrix pass/fail on each backend; prints a table.
deploy    single-sample latency of an exported student, onnxruntime and numpy on one thread
          (``jaxtrav/bench/deploy.py``; one JSON line with onnx_us, numpy_us).
hazards   from what length a full-width pit (or a hole) defeats every fixed configuration: the check behind
          the terrain ranges (``jaxtrav/bench/hazards.py``; one JSON line).
steps     from what height a visible step down (or up) defeats each fixed configuration, from each start,
          under nominal or drawn dynamics: the physics behind the V veto (``jaxtrav/bench/steps.py``; one
          JSON line).
dynamics  training s/iteration of a config nominal and under domain randomisation, alternated in one run
          (``jaxtrav/bench/dynamics.py``; one JSON line with the ratio).
train     a config's training s/iteration and the share of it in MuJoCo's calls (``jaxtrav/bench/train.py``;
          one JSON line with the share and the budget it implies).
rollout   an evaluation's episodes with every slot stepped to the limit and with finished ones skipped,
          alternated in one run (``jaxtrav/bench/rollout.py``; one JSON line with the speedup).
seeds     a learner over N seeds (default: the quick config, 5 seeds) on val and on the test suite, against
          the tree and the fixed configurations (``jaxtrav/bench/seeds.py``; one JSON line).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jaxtrav

jaxtrav.configure_xla()  # the XLA CPU flag against the scheduler hang, before jax starts

import jax  # noqa: E402
import numpy as np

from jaxtrav.config import DemoConfig, SimConfig
from jaxtrav.env.traverse import AutoReset, TraverseEnv
from jaxtrav.terrain import make_bank


def _with(cfg: SimConfig, **kw) -> SimConfig:
    """SimConfig with dotted overrides, e.g. _with(cfg, **{"physics.backend": "mjx"})."""
    for key, value in kw.items():
        section, field = key.split(".")
        cfg = dataclasses.replace(cfg, **{section: dataclasses.replace(getattr(cfg, section), **{field: value})})
    cfg.validate()
    return cfg


def time_env(env: TraverseEnv, batch: int, decisions: int, seed: int = 0, warmup: int = 2) -> dict:
    """Decisions/s of the batched auto-reset env driving random configurations (compile excluded)."""
    ar = AutoReset(env, batch)
    reset, step = jax.jit(ar.reset), jax.jit(ar.step)
    key = jax.random.PRNGKey(seed)
    state = reset(key)
    def act(k):
        return jax.random.randint(k, (batch,), 0, 4)
    for i in range(warmup):
        state = step(state, act(jax.random.fold_in(key, i)))
    jax.block_until_ready(state.obs)
    t0 = time.perf_counter()
    for i in range(decisions):
        state = step(state, act(jax.random.fold_in(key, 100 + i)))
    jax.block_until_ready(state.obs)
    wall = time.perf_counter() - t0
    dps = batch * decisions / wall
    return {"batch": batch, "decisions_per_s": dps, "physics_steps_per_s": dps * env.physics.substeps,
            "state": state}


def time_native_vs_raw(native_env: TraverseEnv, batch: int, decisions: int, seed: int = 0) -> dict:
    """The native env's decisions/s, and plain ``mujoco.rollout`` replaying exactly the physics calls that
    run made (same per-slot models, states and controls), timed in the same process."""
    phys = native_env.physics
    calls = []
    host = [0.0]
    original = phys._host_decide

    def recording(*args):
        t0 = time.perf_counter()
        out = original(*args)
        host[0] += time.perf_counter() - t0
        calls.append(tuple(np.array(a) for a in args))
        return out
    phys._host_decide = recording
    try:
        r = time_env(native_env, batch, decisions, seed)
    finally:
        phys._host_decide = original
    calls = calls[-decisions:]                          # the timed ones (warm-up calls come first)
    raw = 0.0
    for tid, qpos, qvel, ctrl, lim in calls:
        original(tid, qpos, qvel, ctrl, lim)            # puts the slot models in that call's terrains
        b = qpos.shape[0]
        st0 = np.zeros((b, phys.nstate))
        st0[:, phys._i_qpos:phys._i_qpos + qpos.shape[1]] = qpos
        st0[:, phys._i_qvel:phys._i_qvel + qvel.shape[1]] = qvel
        t0 = time.perf_counter()
        phys._rollout.rollout(phys._slot_models(b), phys._datas, st0, np.asarray(ctrl, np.float64),
                              initial_warmstart=np.zeros((b, qvel.shape[1])))
        raw += time.perf_counter() - t0
    steps = batch * decisions * phys.substeps
    r.pop("state")
    return dict(r, raw_rollout_steps_per_s=steps / raw, vs_raw=r["physics_steps_per_s"] / (steps / raw),
                host_fraction_of_wall=host[0])


def bench_sim(args) -> dict:
    cfg = SimConfig()
    bank = make_bank(cfg.terrain, "train", 4, 0)
    out: dict = {"machine_cores": os.cpu_count(), "substeps_per_decision": cfg.substeps}
    native = TraverseEnv(_with(cfg, **{"physics.backend": "native"}), bank)
    mjx = TraverseEnv(_with(cfg, **{"physics.backend": "mjx"}), bank)
    for b in args.batches:
        r = time_native_vs_raw(native, b, args.decisions)
        r.pop("host_fraction_of_wall")
        out[f"native_b{b}"] = r
        print(f"native batch {b}: {r['decisions_per_s']:.0f} decisions/s = {r['physics_steps_per_s']:.0f} physics "
              f"steps/s; raw mujoco.rollout replaying the same calls: {r['raw_rollout_steps_per_s']:.0f} steps/s "
              f"({r['vs_raw']:.2f} of raw)", flush=True)
    for b in args.batches:
        if b > args.mjx_max_batch:
            continue
        r = time_env(mjx, b, max(2, args.decisions // 4))
        r.pop("state")
        out[f"mjx_b{b}"] = {"decisions_per_s": r["decisions_per_s"], "physics_steps_per_s": r["physics_steps_per_s"]}
        print(f"mjx batch {b}: {r['decisions_per_s']:.1f} decisions/s, {r['physics_steps_per_s']:.0f} steps/s", flush=True)
    ref = 256 if 256 in args.batches else args.batches[0]
    mjx_sps = out.get(f"mjx_b{ref}", {}).get("physics_steps_per_s", float("nan"))
    raw = out[f"native_b{ref}"]["raw_rollout_steps_per_s"]
    out.update(mjx_physics_steps_per_s=mjx_sps, native_physics_steps_per_s=raw, ratio=mjx_sps / raw,
               decisions_per_s=out.get(f"mjx_b{ref}", {}).get("decisions_per_s", float("nan")),
               native_backend_decisions_per_s=out[f"native_b{ref}"]["decisions_per_s"],
               native_backend_vs_raw=out[f"native_b{ref}"]["vs_raw"], reference_batch=ref)
    return out


VARIANTS = {
    # name: overrides of the default SimConfig (dotted keys)
    "default: 6+3 rollers (r 0.05), dt 0.02, 6 it": {},
    "5+3 rollers (r 0.06)": {"robot.main_rollers": 5, "robot.main_roller_radius": 0.06},
    "4+2 rollers (r 0.06)": {"robot.main_rollers": 4, "robot.flipper_rollers": 2, "robot.main_roller_radius": 0.06},
    "6+2 rollers": {"robot.flipper_rollers": 2},
    "6+3, 4 iterations": {"physics.iterations": 4, "physics.ls_iterations": 4},
    "6+3, dt 0.01": {"physics.timestep": 0.01},
    "6+3, box chassis": {"robot.chassis_collision": "box"},
}


def bench_frontier(args) -> dict:
    from jaxtrav.eval import behaviour
    rows = []
    for name, over in VARIANTS.items():
        if args.only and name not in args.only:
            continue
        row = {"variant": name}
        for backend in args.backends:
            if backend == "mjx" and row.get("native_matrix_pass") is False and not args.mjx_always:
                continue                   # MJX is slow on CPU: only variants that pass natively
            sim = _with(SimConfig(), **{"physics.backend": backend, **over})
            if backend == "mjx":
                sim = _with(sim, **{"env.max_decisions": args.mjx_decisions})
            cfg = DemoConfig(sim=sim, episodes_per_cell=1)
            bank, names = behaviour.build_bank(dataclasses.replace(
                cfg, sim=_with(sim, **{"terrain.families": ("flat",)})))
            env = TraverseEnv(sim, bank)
            res = behaviour.run_matrix(cfg, env, bank, names)
            speed = time_env(env, 256, 4 if backend == "native" else 2)
            row[f"{backend}_decisions_per_s"] = speed["decisions_per_s"]
            row[f"{backend}_matrix_pass"] = all(res["checks"].values())
            row[f"{backend}_failed"] = [k for k, v in res["checks"].items() if not v]
            print(json.dumps(row), flush=True)
        rows.append(row)
    print("\n| variant | " + " | ".join(f"{b} decisions/s | {b} matrix" for b in args.backends) + " |")
    print("|---|" + "---|---|" * len(args.backends))
    for r in rows:
        cells = []
        for b in args.backends:
            if f"{b}_decisions_per_s" in r:
                cells += [f"{r[f'{b}_decisions_per_s']:.0f}",
                          "pass" if r[f"{b}_matrix_pass"] else "FAIL: " + "; ".join(r[f"{b}_failed"])]
            else:
                cells += ["not run", "not run (fails natively)"]
        print(f"| {r['variant']} | " + " | ".join(cells) + " |")
    return {"frontier": rows}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["deploy"]:
        from jaxtrav.bench.deploy import main as deploy_main
        return deploy_main(argv[1:])
    if argv[:1] == ["seeds"]:
        from jaxtrav.bench.seeds import main as seeds_main
        return seeds_main(argv[1:])
    if argv[:1] == ["dynamics"]:
        from jaxtrav.bench.dynamics import main as dynamics_main
        return dynamics_main(argv[1:])
    if argv[:1] == ["train"]:
        from jaxtrav.bench.train import main as train_main
        return train_main(argv[1:])
    if argv[:1] == ["rollout"]:
        from jaxtrav.bench.rollout import main as rollout_main
        return rollout_main(argv[1:])
    if argv[:1] == ["steps"]:
        from jaxtrav.bench.steps import main as steps_main
        return steps_main(argv[1:])
    if argv[:1] == ["hazards"]:
        from jaxtrav.bench.hazards import main as hazards_main
        return hazards_main(argv[1:])
    p = argparse.ArgumentParser(prog="python -m jaxtrav.bench", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("sim", help="env and physics throughput, MJX vs native")
    s.add_argument("--batches", type=int, nargs="+", default=[64, 256, 1024])
    s.add_argument("--decisions", type=int, default=16, help="timed decisions per batch size (native)")
    s.add_argument("--mjx-max-batch", type=int, default=1024)
    f = sub.add_parser("frontier", help="model variants: speed and behaviour matrix")
    f.add_argument("--backends", nargs="+", default=["native", "mjx"])
    f.add_argument("--only", nargs="*", default=None)
    f.add_argument("--mjx-always", action="store_true", help="run MJX also where native fails")
    f.add_argument("--mjx-decisions", type=int, default=40)
    args = p.parse_args(argv)
    jaxtrav.enable_compilation_cache()
    out = bench_sim(args) if args.what == "sim" else bench_frontier(args)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
