"""Batched fixed-length episodes with a policy, in one jitted ``lax.scan``; per-episode statistics.

Unlike :class:`AutoReset`, an env here is not reset when done: its later steps are masked out, so every
batch slot is exactly one episode (what evaluation needs). A finished slot's physics is not stepped
(``TraverseEnv.step``'s ``active``; the native backend skips it, MJX computes and discards it): about half
of an evaluation's slot-decisions come after the episode's end, and they are discarded either way, so the results are the same with and without (``skip_finished``).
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


def drive_policy(params, obs, state, key):
    """ParamPolicyFn: drive in configuration ``params[b]`` (0..3) in slot b (one compilation for I, V, L, U
    and any mix of them)."""
    return params


def fixed_config_policy(configs: jax.Array) -> PolicyFn:
    """Always drive in configuration ``configs[b]`` (0..3) in slot b."""
    return lambda obs, state, key: configs


class Rollouts:
    """Compiled episode rollouts on one env, owned by their caller: one jitted rollout per (policy, n_steps,
    with or without params, record) asked for, kept while this object lives (drop it to free them). Run the
    same policy object again, with new params if it takes them, to reuse its compilation."""

    def __init__(self, env: TraverseEnv, skip_finished: bool = True):
        self.env = env
        self.skip_finished = skip_finished   # False: step every slot to the end (for the speed comparison)
        self._compiled: dict = {}

    def run(self, policy: PolicyFn | ParamPolicyFn, key: jax.Array, terrain_ids, configs, n_steps: int | None = None,
            params=None, record: Callable | None = None):
        """One episode per slot on ``terrain_ids`` [B], starting in ``configs`` [B]. With ``params``, the
        policy is a ParamPolicyFn called with them. ``record(state, action, next_state) -> dict`` adds
        per-step arrays to the metrics.

        Returns (per-step metrics dict of [T, B] numpy arrays, alive mask [T, B]); step t of slot b counts when
        ``alive[t, b]`` (it happened before or at the slot's terminal step).
        """
        n_steps = n_steps or self.env.cfg.env.max_decisions
        k = (policy, n_steps, params is not None, record)
        if k not in self._compiled:
            self._compiled[k] = _compile(self.env, policy, n_steps, params is not None, record, self.skip_finished)
        metrics, alive = self._compiled[k](params, key, jnp.asarray(terrain_ids, jnp.int32),
                                           jnp.asarray(configs, jnp.int32))
        return {k: np.asarray(v) for k, v in metrics.items()}, np.asarray(alive)


def run_episodes(env: TraverseEnv, policy: PolicyFn | ParamPolicyFn, key: jax.Array, terrain_ids, configs,
                 n_steps: int | None = None, params=None, record: Callable | None = None,
                 rollouts: Rollouts | None = None):
    """:meth:`Rollouts.run` on ``env``: through ``rollouts`` (which must be on ``env``) to reuse its
    compilations, else compiled for this call."""
    rollouts = rollouts if rollouts is not None else Rollouts(env)
    if rollouts.env is not env:
        raise ValueError("rollouts were compiled for another env")
    return rollouts.run(policy, key, terrain_ids, configs, n_steps, params, record)


def _compile(env, policy, n_steps: int, with_params: bool, record=None, skip_finished: bool = True):
    def run(params, key, terrain_ids, configs):
        b = terrain_ids.shape[0]
        k0, key = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k0, b), terrain_ids, configs)

        def body(carry, _):
            state, done, key = carry
            key, ka = jax.random.split(key)
            action = policy(params, state.obs, state, ka) if with_params else policy(state.obs, state, ka)
            alive = ~done
            nxt = jax.vmap(env.step)(state, action, alive if skip_finished else None)
            out = nxt.metrics if record is None else dict(nxt.metrics, **record(state, action, nxt))
            # Frozen once done: keep the terminal state.
            state = where_batch(done, state, nxt)
            return (state, done | nxt.done.astype(bool), key), (out, alive)
        _, (metrics, alive) = jax.lax.scan(body, (state, jnp.zeros(b, bool), key), None, length=n_steps)
        return metrics, alive
    return jax.jit(run)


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
