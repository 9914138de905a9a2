"""Evidence that the two backends are one simulator: short rollouts from the same states and controls.

``python -m jaxtrav.physics.validate [--states 256]`` records states by driving random configurations
natively on every terrain family, then steps each state one decision (0.5 s) with the same controls in MJX
and in native MuJoCo and reports the distribution of the differences in body position (cm) and
orientation (deg), overall and per family. Goal: within 1 cm and 1 degree on at least 95 % of the states.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import jaxtrav  # noqa: F401

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrav.config import SimConfig
from jaxtrav.env.traverse import AutoReset, TraverseEnv
from jaxtrav.physics.backends import MJXPhysics, NativePhysics
from jaxtrav.terrain import make_bank


def record_states(env: TraverseEnv, n_states: int, batch: int, seed: int = 0):
    """Drive random configurations (changing every 3 decisions) with auto-reset; keep the states."""
    ar = AutoReset(env, batch)
    step = jax.jit(ar.step)
    key = jax.random.PRNGKey(seed)
    state = jax.jit(ar.reset)(key)
    kept, actions = [], jnp.zeros(batch, jnp.int32)
    t = 0
    while sum(s.qpos.shape[0] for s in kept) < n_states:
        if t % 3 == 0:
            actions = jax.random.randint(jax.random.fold_in(key, t), (batch,), 0, 4)
        state = step(state, actions)
        t += 1
        if t % 2 == 0 and t > 2:
            kept.append(jax.tree.map(np.asarray, state.pipeline_state))
    sims = jax.tree.map(lambda *x: np.concatenate(x)[:n_states], *kept)
    return sims


def quat_angle_deg(q1, q2):
    d = np.abs(np.sum(q1 * q2, axis=-1) / (np.linalg.norm(q1, axis=-1) * np.linalg.norm(q2, axis=-1)))
    return np.degrees(2 * np.arccos(np.clip(d, 0, 1)))


def compare(cfg: SimConfig, n_states: int = 256, batch: int = 64, seed: int = 0, per_family: int = 2) -> dict:
    bank = make_bank(cfg.terrain, "train", per_family, seed)
    native_cfg = dataclasses.replace(cfg, physics=dataclasses.replace(cfg.physics, backend="native"))
    env = TraverseEnv(native_cfg, bank)
    sims = record_states(env, n_states, batch, seed)
    mjx = MJXPhysics(cfg, bank)
    native: NativePhysics = env.physics
    ctrl = jax.jit(jax.vmap(env._controls))(sims, env.config_angles[sims.config], sims.speed)
    lim = env.config_torque[sims.config]
    args = (jnp.asarray(sims.terrain_id), jnp.asarray(sims.qpos), jnp.asarray(sims.qvel), ctrl, lim)
    out_n = jax.jit(jax.vmap(native.decide))(*args)
    out_m = jax.jit(jax.vmap(mjx.decide))(*args)
    pos = 100 * np.linalg.norm(np.asarray(out_n.qpos[:, :3]) - np.asarray(out_m.qpos[:, :3]), axis=1)
    ang = quat_angle_deg(np.asarray(out_n.qpos[:, 3:7]), np.asarray(out_m.qpos[:, 3:7]))
    ok = (pos <= 1.0) & (ang <= 1.0)
    fam = np.asarray(bank.family_id)[sims.terrain_id]

    def dist(x):
        return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)),
                "p95": float(np.percentile(x, 95)), "max": float(np.max(x))}
    per_family = {bank.families[f]: {"n": int((fam == f).sum()), "within_pct": float(100 * ok[fam == f].mean()),
                                     "pos_cm_p95": float(np.percentile(pos[fam == f], 95)),
                                     "ang_deg_p95": float(np.percentile(ang[fam == f], 95))}
                  for f in np.unique(fam)}
    return {"states": int(len(pos)), "horizon_s": cfg.env.decision_dt, "within_1cm_1deg_pct": float(100 * ok.mean()),
            "pos_cm": dist(pos), "ang_deg": dist(ang),
            "diverged_native": int(np.asarray(out_n.diverged).sum()), "diverged_mjx": int(np.asarray(out_m.diverged).sum()),
            "per_family": per_family}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--states", type=int, default=256)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    jaxtrav.enable_compilation_cache()
    res = compare(SimConfig(), args.states, args.batch, args.seed)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
