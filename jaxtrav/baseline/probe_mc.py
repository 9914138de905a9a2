"""The thesis's probe strategy Q_EX (ch. 7.1): tabular on-policy first-visit Monte Carlo control.

MDP. State: how many cells are known in each arm line (lines 11..15 by default): 6^5 = 7776 states.
Action: one of the 25 arm cells (only unknown ones may be chosen). Reward: -1 per probe while the gate is at
or above eps; +25 and the episode ends when the gate falls below eps. Training episodes start from full DEMs
whose arm lines are hidden; a probe reveals the cell's true height.

Control (Sutton & Barto 5.4): an eps-soft policy, greedy in Q(s, .) over the unknown cells with probability
1 - explore and uniform over them otherwise; after each episode Q(s, a) moves to the mean of the returns
seen after the first visit of (s, a). Every step of an episode reveals one more cell, so a state never
repeats within an episode and every visit is a first visit. Many episodes run at once (vectorised in numpy).
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from jaxtrav.config import EPS

GateFn = Callable[[np.ndarray], np.ndarray]   # DEMs [n, lines, cols] (NaN unknown) -> gate values [n]


@dataclasses.dataclass
class ProbeMDP:
    arm_first_line: int = 11      # 1-based, as the thesis
    arm_last_line: int = 15
    cols: int = 5
    probe_reward: float = -1.0
    safe_reward: float = 25.0
    eps: float = EPS

    @property
    def n_lines(self) -> int:
        return self.arm_last_line - self.arm_first_line + 1

    @property
    def n_states(self) -> int:
        return (self.cols + 1) ** self.n_lines

    @property
    def n_actions(self) -> int:
        return self.n_lines * self.cols

    def state_index(self, known: np.ndarray) -> np.ndarray:
        """known [n, n_lines, cols] bool -> state index [n]: sum_i count_i * 6^i."""
        counts = known.sum(-1)
        return (counts * (self.cols + 1) ** np.arange(self.n_lines)).sum(-1)


def reveal(dem_obs: np.ndarray, dem_true: np.ndarray, mdp: ProbeMDP, cell: np.ndarray) -> np.ndarray:
    """Copy of dem_obs [n, lines, cols] with arm cell ``cell`` [n] set to its true height."""
    out = dem_obs.copy()
    line = mdp.arm_first_line - 1 + cell // mdp.cols
    col = cell % mdp.cols
    rows = np.arange(len(cell))
    out[rows, line, col] = dem_true[rows, line, col]
    return out


def arm_known(dem_obs: np.ndarray, mdp: ProbeMDP) -> np.ndarray:
    return ~np.isnan(dem_obs[:, mdp.arm_first_line - 1:mdp.arm_last_line])


def run_episodes(dem_obs, dem_true, gate: GateFn, mdp: ProbeMDP, choose: Callable, rng: np.random.Generator):
    """Run one probe episode per DEM with the policy ``choose(state [n], mask [n, A], rng) -> action [n]``.

    Returns states [T, n], actions [T, n], rewards [T, n], alive [T, n] (step t happened), probes [n]
    (probes until the gate fell below eps; episodes that never get there count all their probes) and
    safe [n] (the gate fell below eps).
    """
    obs = dem_obs.copy()
    n = len(obs)
    alive = gate(obs) >= mdp.eps                     # already safe: no probe needed
    safe = ~alive
    states, actions, rewards, alives = [], [], [], []
    probes = np.zeros(n, np.int32)
    for _ in range(mdp.n_actions):
        known = arm_known(obs, mdp).reshape(n, -1)
        mask = ~known
        alive &= mask.any(1)                          # nothing left to probe: the episode ends unsafe
        if not alive.any():
            break
        s = mdp.state_index(known.reshape(n, mdp.n_lines, mdp.cols))
        a = choose(s, mask, rng)
        obs = np.where(alive[:, None, None], reveal(obs, dem_true, mdp, a), obs)
        probes += alive
        now_safe = alive & (gate(obs) < mdp.eps)
        r = np.where(alive, mdp.probe_reward + np.where(now_safe, mdp.safe_reward, 0.0), 0.0)
        states.append(s)
        actions.append(a)
        rewards.append(r)
        alives.append(alive.copy())
        safe |= now_safe
        alive &= ~now_safe
    if not states:
        z = np.zeros((0, n), np.int64)
        return z, z, z.astype(float), z.astype(bool), probes, safe
    return np.array(states), np.array(actions), np.array(rewards), np.array(alives), probes, safe


def random_policy(state, mask, rng):
    """Uniform over the unknown arm cells."""
    u = rng.random(mask.shape) * mask
    return np.argmax(u, axis=1)


def greedy_policy(q: np.ndarray) -> Callable:
    def choose(state, mask, rng):
        return np.argmax(np.where(mask, q[state], -np.inf), axis=1)
    return choose


def eps_soft_policy(q: np.ndarray, explore: float) -> Callable:
    greedy = greedy_policy(q)

    def choose(state, mask, rng):
        g = greedy(state, mask, rng)
        r = random_policy(state, mask, rng)
        return np.where(rng.random(len(state)) < explore, r, g)
    return choose


def mc_update(q: np.ndarray, n_visits: np.ndarray, states, actions, rewards, alive) -> None:
    """First-visit MC update in place: Q(s, a) <- running mean of the returns after (s, a)."""
    if len(states) == 0:
        return
    returns = np.cumsum(rewards[::-1], axis=0)[::-1]             # undiscounted return from step t
    s, a, g = states[alive], actions[alive], returns[alive]
    np.add.at(n_visits, (s, a), 1)
    # Sequential running means for repeated (s, a) in one batch equal the batch mean update below.
    sums = np.zeros_like(q)
    cnts = np.zeros_like(q)
    np.add.at(sums, (s, a), g)
    np.add.at(cnts, (s, a), 1)
    touched = cnts > 0
    prev = n_visits - cnts
    q[touched] = (q[touched] * prev[touched] + sums[touched]) / n_visits[touched]


def train_qex(dem_true: np.ndarray, hidden: np.ndarray, gate_for: Callable[[np.ndarray], GateFn], mdp: ProbeMDP,
              episodes: int, batch: int = 4096, explore: float = 0.1, seed: int = 0, progress: Callable | None = None):
    """Learn Q_EX [n_states, n_actions] from DEMs dem_true [m, lines, cols] with ``hidden`` [m, lines, cols]
    cells made unknown at the start of each episode. ``gate_for(idx)`` gives the gate of the episodes on DEMs
    ``idx`` (a gate may depend on more of the sample than its DEM: pitch, speeds). Returns (q, visits)."""
    rng = np.random.default_rng(seed)
    q = np.zeros((mdp.n_states, mdp.n_actions))
    visits = np.zeros_like(q)
    done = 0
    while done < episodes:
        n = min(batch, episodes - done)
        idx = rng.integers(0, len(dem_true), n)
        true = dem_true[idx]
        obs = np.where(hidden[idx], np.nan, true)
        s, a, r, alive, _, _ = run_episodes(obs, true, gate_for(idx), mdp, eps_soft_policy(q, explore), rng)
        mc_update(q, visits, s, a, r, alive)
        done += n
        if progress is not None:
            progress(done)
    return q, visits
