"""Evidence that the two backends are one simulator: short rollouts from the same states and controls.

``python -m jaxtrav.studies.backend_agreement [--states 512] [--seeds 0 1 2]`` records states by driving random
configurations natively on every terrain family (drawn uniformly from whole episodes), then steps each state
one decision (0.5 s) with the same controls in MJX and in native MuJoCo and reports the distribution of the
differences in body position (cm) and orientation (deg), overall, per family and per seed. Goal: within 1 cm and 1 degree on at least 95 % of the states.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import jaxtrav

jaxtrav.configure_xla()  # an entry point (python -m): before jax starts, and before mjx prints on import

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxtrav.config import SimConfig  # noqa: E402
from jaxtrav.env.traverse import AutoReset, TraverseEnv  # noqa: E402
from jaxtrav.physics.backends import MJXPhysics, NativePhysics  # noqa: E402
from jaxtrav.terrain import make_bank  # noqa: E402


def record_states(env: TraverseEnv, n_states: int, batch: int, seed: int = 0, horizon: int | None = None):
    """Drive random configurations (changing every 3 decisions) with auto-reset for ``horizon`` decisions
    (default: one episode's time limit) and keep ``n_states`` of the batch x horizon visited states, drawn
    uniformly without replacement, so that every phase of an episode is represented (approach, obstacle,
    after a reset), not only its first seconds. Returns a SimState pytree with leading dim n_states."""
    horizon = horizon or env.cfg.env.max_decisions
    if n_states > batch * horizon:
        raise ValueError(f"n_states {n_states} > batch {batch} x horizon {horizon} visited states")
    ar = AutoReset(env, batch)
    step = jax.jit(ar.step)
    key = jax.random.PRNGKey(seed)
    pick = np.random.default_rng(seed).choice(batch * horizon, n_states, replace=False)
    pick_t, pick_slot = np.divmod(np.sort(pick), batch)
    state = jax.jit(ar.reset)(key)
    kept, actions = [], jnp.zeros(batch, jnp.int32)
    for t in range(horizon):
        if t % 3 == 0:
            actions = jax.random.randint(jax.random.fold_in(key, t), (batch,), 0, 4)
        state = step(state, actions)
        slots = pick_slot[pick_t == t]
        if len(slots):
            kept.append(jax.tree.map(lambda x: np.asarray(x)[slots], state.pipeline_state))
    return jax.tree.map(lambda *x: np.concatenate(x), *kept)


def quat_angle_deg(q1, q2):
    d = np.abs(np.sum(q1 * q2, axis=-1) / (np.linalg.norm(q1, axis=-1) * np.linalg.norm(q2, axis=-1)))
    return np.degrees(2 * np.arccos(np.clip(d, 0, 1)))


def measure(cfg: SimConfig, n_states: int = 512, batch: int = 64, seed: int = 0, per_family: int = 2,
            horizon: int | None = None) -> dict:
    """Per-state differences after one decision [n_states]: ``pos_cm``, ``ang_deg``, ``family`` (names), and
    the divergence flags of each backend."""
    bank = make_bank(cfg.terrain, "train", per_family, seed)
    # Nominal dynamics: the states are replayed with the MJCF's own model (tests/test_dynamics.py checks the
    # backends under randomised model values); at training's step, the one both backends train with.
    cfg = cfg.under("nominal", "train")
    native_cfg = dataclasses.replace(cfg, physics=dataclasses.replace(cfg.physics, backend="native"))
    env = TraverseEnv(native_cfg, bank)
    sims = record_states(env, n_states, batch, seed, horizon)
    mjx = MJXPhysics(cfg, bank)
    native: NativePhysics = env.physics
    ctrl = jax.jit(jax.vmap(env._controls))(sims, env.config_angles[sims.config], sims.speed)
    lim = env.config_torque[sims.config]
    args = (jnp.asarray(sims.terrain_id), jnp.asarray(sims.qpos), jnp.asarray(sims.qvel), ctrl, lim)
    out_n = jax.jit(jax.vmap(native.advance))(*args)
    out_m = jax.jit(jax.vmap(mjx.advance))(*args)
    pos = 100 * np.linalg.norm(np.asarray(out_n.qpos[:, :3]) - np.asarray(out_m.qpos[:, :3]), axis=1)
    ang = quat_angle_deg(np.asarray(out_n.qpos[:, 3:7]), np.asarray(out_m.qpos[:, 3:7]))
    fam = np.asarray(bank.families)[np.asarray(bank.family_id)[sims.terrain_id]]
    return {"pos_cm": pos, "ang_deg": ang, "family": fam, "diverged_native": np.asarray(out_n.diverged),
            "diverged_mjx": np.asarray(out_m.diverged)}


def summarise(m: dict, horizon_s: float) -> dict:
    """Distribution of the differences of :func:`measure` (or several concatenated), overall and per family."""
    pos, ang, fam = m["pos_cm"], m["ang_deg"], m["family"]
    ok = (pos <= 1.0) & (ang <= 1.0)

    def dist(x):
        return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)),
                "p95": float(np.percentile(x, 95)), "max": float(np.max(x))}
    per_family = {str(f): {"n": int((fam == f).sum()), "within_pct": float(100 * ok[fam == f].mean()),
                           "pos_cm_p95": float(np.percentile(pos[fam == f], 95)),
                           "ang_deg_p95": float(np.percentile(ang[fam == f], 95))}
                  for f in dict.fromkeys(fam)}
    return {"states": int(len(pos)), "horizon_s": horizon_s, "within_1cm_1deg_pct": float(100 * ok.mean()),
            "pos_cm": dist(pos), "ang_deg": dist(ang), "diverged_native": int(m["diverged_native"].sum()),
            "diverged_mjx": int(m["diverged_mjx"].sum()), "per_family": per_family}


def compare(cfg: SimConfig, n_states: int = 512, batch: int = 64, seed: int = 0, per_family: int = 2,
            horizon: int | None = None) -> dict:
    """:func:`summarise` of :func:`measure`."""
    return summarise(measure(cfg, n_states, batch, seed, per_family, horizon), cfg.env.decision_dt)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--states", type=int, default=512, help="states per seed")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="each seed: its own terrains and states")
    args = p.parse_args(argv)
    jaxtrav.enable_compilation_cache()
    cfg = SimConfig()
    runs = [measure(cfg, args.states, args.batch, s) for s in args.seeds]
    out = {"seeds": args.seeds, "per_seed_within_pct": [summarise(r, cfg.env.decision_dt)["within_1cm_1deg_pct"]
                                                         for r in runs]}
    pooled = {k: np.concatenate([r[k] for r in runs]) for k in runs[0]}
    out.update(summarise(pooled, cfg.env.decision_dt))
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
