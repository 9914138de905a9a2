"""Monte Carlo control of the probe strategy on tiny MDPs with known answers."""
import numpy as np

from jaxtrav.baseline.probe_mc import ProbeMDP, greedy_policy, random_policy, run_episodes, train_qex


def tiny():
    # One arm line (11) of two cells. The gate opens as soon as cell 0 is known.
    mdp = ProbeMDP(arm_first_line=11, arm_last_line=11, cols=2)
    dem_true = np.zeros((8, 20, 2))
    hidden = np.zeros_like(dem_true, bool)
    hidden[:, 10, :] = True

    def gate(dem):
        return np.where(np.isnan(dem[:, 10, 0]), 1.0, -1.0)
    return mdp, dem_true, hidden, gate


def test_mc_control_finds_the_known_action_values():
    mdp, dem_true, hidden, gate = tiny()
    q, visits = train_qex(dem_true, hidden, lambda idx: gate, mdp, episodes=2000, batch=100, explore=0.3, seed=0)
    s0 = 0                                     # no cell known
    assert np.isclose(q[s0, 0], 24.0)          # probe cell 0: -1 + 25
    assert np.isclose(q[s0, 1], 23.0)          # probe cell 1, then cell 0: -1 - 1 + 25
    assert visits[s0].sum() == 2000


def test_greedy_policy_needs_fewer_probes_than_random():
    mdp, dem_true, hidden, gate = tiny()
    q, _ = train_qex(dem_true, hidden, lambda idx: gate, mdp, episodes=500, batch=100, explore=0.3, seed=0)
    obs = np.where(hidden, np.nan, dem_true)
    rng = np.random.default_rng(1)
    *_, probes_g, safe_g = run_episodes(obs, dem_true, gate, mdp, greedy_policy(q), rng)
    *_, probes_r, safe_r = run_episodes(np.repeat(obs, 50, 0), np.repeat(dem_true, 50, 0), gate, mdp,
                                        random_policy, rng)
    assert safe_g.all() and safe_r.all()
    assert probes_g.mean() == 1.0 and 1.3 < probes_r.mean() < 1.7      # random: 1 or 2 probes, half each


def test_already_safe_dems_need_no_probe():
    mdp, dem_true, hidden, gate = tiny()
    obs = dem_true.copy()                      # nothing hidden
    *_, probes, safe = run_episodes(obs, dem_true, gate, mdp, random_policy, np.random.default_rng(0))
    assert safe.all() and (probes == 0).all()


def test_default_state_space_is_the_thesis_one():
    mdp = ProbeMDP()
    assert mdp.n_states == 6 ** 5 == 7776 and mdp.n_actions == 25
    known = np.zeros((1, 5, 5), bool)
    known[0, 0, :3] = True                      # 3 cells known in line 11
    known[0, 4, :] = True                       # all 5 in line 15
    assert mdp.state_index(known)[0] == 3 + 5 * 6 ** 4
