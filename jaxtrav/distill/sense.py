"""Augmentation of the student's raw input (:mod:`jaxtrav.sensing.observation` defines the input and the
teacher's observation made from it; ``TraverseEnv.sense`` builds it from the simulator state)."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxtrav.sensing.observation import ObsSpec


def hide_cells(lay: ObsSpec, front_first_line: int, x: jax.Array, key: jax.Array) -> jax.Array:
    """Augmentation: raw inputs x [M, n] with extra DEM cells made unknown (NaN), as a larger reflective
    patch, an occlusion behind an edge or scattered misses would leave them: per sample, with probability
    0.7 a rectangle of lines ahead (from a random line to a random later one, a random run of >= 2 columns),
    with 0.3 a rectangle of lines behind, with 0.3 a random dropout of up to 60 % of all cells (at least one
    of the three). Failed-probe flags and proprioception are kept."""
    m = x.shape[0]
    L, C, f = lay.lines, lay.cols, front_first_line - 1
    ks = jax.random.split(key, 10)
    lines = jnp.arange(L)[None, :, None]
    cols = jnp.arange(C)[None, None, :]

    def rect(k1, k2, k3, k4, lo, hi):
        l0 = jax.random.randint(k1, (m,), lo, hi)
        l1 = l0 + jnp.floor(jax.random.uniform(k2, (m,)) * (hi - l0)).astype(jnp.int32)
        width = jax.random.randint(k3, (m,), min(2, C), C + 1)
        c0 = jnp.floor(jax.random.uniform(k4, (m,)) * (C - width + 1)).astype(jnp.int32)
        r = lambda v: v[:, None, None]
        return (lines >= r(l0)) & (lines <= r(l1)) & (cols >= r(c0)) & (cols < r(c0 + width))

    front = rect(ks[0], ks[1], ks[2], ks[3], f, L)
    rear = rect(ks[4], ks[5], ks[6], ks[7], 0, max(f, 1))
    drop = jax.random.uniform(ks[8], (m, L, C)) < 0.6 * jax.random.uniform(ks[9], (m, 1, 1))
    u = jax.random.uniform(jax.random.fold_in(key, 1), (m, 3)) < jnp.array([0.7, 0.3, 0.3])
    u = u.at[:, 0].set(u[:, 0] | ~jnp.any(u, -1))
    hide = (u[:, 0, None, None] & front) | (u[:, 1, None, None] & rear) | (u[:, 2, None, None] & drop)
    h = jnp.where(hide.reshape(m, -1), jnp.nan, x[:, :lay.n_dem])
    return jnp.concatenate([h, x[:, lay.n_dem:]], axis=-1)
