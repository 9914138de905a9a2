"""Batched fixed-length episodes with a policy, in one jitted ``lax.scan``; per-episode statistics.

Unlike :class:`AutoReset`, an env here is not reset when done: its later steps are masked out, so every
batch slot is exactly one episode (what evaluation needs).
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrav.env.traverse import TraverseEnv, where_batch

PolicyFn = Callable[[jax.Array, object, jax.Array], jax.Array]  # (obs [B, n], state, key) -> action [B]
# A policy with parameters: (params, obs [B, n], state, key) -> action [B]; params are an argument of the
# compiled function, so one compilation serves every seed's or checkpoint's parameters.
ParamPolicyFn = Callable[[object, jax.Array, object, jax.Array], jax.Array]


def fixed_config_policy(configs: jax.Array) -> PolicyFn:
    """Always drive in configuration ``configs[b]`` (0..3) in slot b."""
    return lambda obs, state, key: configs


def run_episodes(env: TraverseEnv, policy: PolicyFn | ParamPolicyFn, key: jax.Array, terrain_ids, configs,
                 n_steps: int | None = None, params=None, record: Callable | None = None):
    """Run one episode per slot on ``terrain_ids`` [B], starting in ``configs`` [B]. With ``params``, the
    policy is a ParamPolicyFn called with them. ``record(state, action, next_state) -> dict`` (keep the same
    function object to reuse the compiled rollout) adds per-step arrays to the metrics.

    Returns (per-step metrics dict of [T, B] numpy arrays, alive mask [T, B]); step t of slot b counts when
    ``alive[t, b]`` (it happened before or at the slot's terminal step).
    """
    n_steps = n_steps or env.cfg.env.max_decisions
    terrain_ids = jnp.asarray(terrain_ids, jnp.int32)
    configs = jnp.asarray(configs, jnp.int32)
    fn = _compiled(env, policy, n_steps, params is not None, record)
    metrics, alive = fn(params, key, terrain_ids, configs)
    metrics = {k: np.asarray(v) for k, v in metrics.items()}
    alive = np.asarray(alive)
    return metrics, alive


_CACHE: dict = {}


def _compiled(env, policy, n_steps, with_params: bool, record=None):
    k = (id(env), id(policy), n_steps, with_params, id(record))
    if k not in _CACHE:
        def run(params, key, terrain_ids, configs):
            b = terrain_ids.shape[0]
            k0, key = jax.random.split(key)
            state = jax.vmap(env.reset)(jax.random.split(k0, b), terrain_ids, configs)

            def body(carry, _):
                state, done, key = carry
                key, ka = jax.random.split(key)
                action = policy(params, state.obs, state, ka) if with_params else policy(state.obs, state, ka)
                nxt = jax.vmap(env.step)(state, action)
                alive = ~done
                out = nxt.metrics if record is None else dict(nxt.metrics, **record(state, action, nxt))
                # Frozen once done: keep the terminal state.
                state = where_batch(done, state, nxt)
                return (state, done | nxt.done.astype(bool), key), (out, alive)
            _, (metrics, alive) = jax.lax.scan(body, (state, jnp.zeros(b, bool), key), None, length=n_steps)
            return metrics, alive
        _CACHE[k] = jax.jit(run)
    return _CACHE[k]


def episode_stats(metrics: dict, alive: np.ndarray) -> dict:
    """Per-episode statistics [B] from per-step metrics [T, B] and the alive mask."""
    def at_end(name):
        return (metrics[name] * alive).sum(0)
    x = np.where(alive, metrics["x"], -np.inf).max(0)
    last = alive.sum(0) - 1
    final_x = metrics["x"][last, np.arange(alive.shape[1])]
    return {
        "success": at_end("success") > 0,
        "flipped": at_end("flipped") > 0,
        "fell": at_end("fell") > 0,
        "diverged": at_end("diverged") > 0,
        "stuck": at_end("stuck_out") > 0,
        "goal": at_end("goal_reached") > 0,
        "max_pitch_deg": np.degrees(np.where(alive, metrics["abs_pitch"], 0).max(0)),
        "max_roll_deg": np.degrees(np.where(alive, metrics["abs_roll"], 0).max(0)),
        "max_x": x, "final_x": final_x,
        "probes": at_end("probes"), "unsafe": at_end("unsafe"), "switches": at_end("switches"),
        "steps": alive.sum(0),
    }
