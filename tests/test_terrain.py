import numpy as np
import pytest

from jaxtrav.config import TerrainConfig
from jaxtrav.terrain import (FAMILIES, IMPASSABLE, PALLET, RANGES, TerrainFileError, generate, load_npz,
                             make_bank, save_npz)

CFG = TerrainConfig()


def test_generation_is_deterministic_in_the_seed():
    for fam in FAMILIES:
        a, b = generate(CFG, fam, "train", 3), generate(CFG, fam, "train", 3)
        np.testing.assert_array_equal(a.heights, b.heights)
        np.testing.assert_array_equal(a.reflective, b.reflective)
        assert a.params == b.params
    assert generate(CFG, "rubble", "train", 3).params != generate(CFG, "rubble", "train", 4).params


def test_train_and_test_ranges_are_disjoint():
    for fam, splits in RANGES.items():
        for key, (lo, hi) in splits["test"].items():
            tlo, thi = splits["train"][key]
            overlap = min(hi, thi) - max(lo, tlo)
            # a test range may surround the train range (pallet offsets) but never sit inside it
            assert overlap <= 0 or (lo < tlo and hi > thi), (fam, key)
        for seed in range(5):
            p = generate(CFG, fam, "test", seed).params
            for key, (lo, hi) in splits["test"].items():
                assert lo <= p[key] <= hi


def test_family_shapes():
    x = np.arange(CFG.shape[0]) * CFG.cell_size
    step = generate(CFG, "step_up", "train", 0)
    assert np.allclose(step.heights[x < CFG.obstacle_x], 0) and np.all(step.heights[x > CFG.obstacle_x + 0.1] > 0.07)
    pallet = generate(CFG, "pallet", "train", 0)
    assert np.isclose(pallet.heights.max(), PALLET[2])
    assert np.isclose((pallet.heights > 0).sum() * CFG.cell_size ** 2, PALLET[0] * PALLET[1], rtol=0.15)
    for fam in IMPASSABLE:
        t = generate(CFG, fam, "train", 0)
        assert not t.passable and t.hazard.any() and t.heights.min() <= -0.6
    foil = generate(CFG, "foil_pit", "train", 0)
    assert (foil.reflective & foil.hazard).any()          # the dangerous twin hides a pit
    harmless = generate(CFG, "foil_flat", "train", 0)
    assert harmless.reflective.any() and not harmless.hazard.any() and np.allclose(harmless.heights, 0)


def test_bank_stacks_families():
    bank = make_bank(CFG, "train", 2, 0)
    assert len(bank) == 2 * len(CFG.families)
    assert bank.heights.shape == (len(bank),) + CFG.shape
    assert set(bank.family_id) == set(range(len(CFG.families)))


def test_npz_round_trip(tmp_path):
    t = generate(CFG, "foil_step_down", "train", 1)
    path = tmp_path / "t.npz"
    save_npz(path, t, CFG.cell_size, CFG.width)
    back = load_npz(path, CFG)
    np.testing.assert_allclose(back.heights, t.heights)
    np.testing.assert_array_equal(back.reflective, t.reflective)


def test_npz_coarser_file_is_resampled(tmp_path):
    h = np.zeros((31, 11), np.float32)
    h[15:] = 0.1                                  # a step at x = 1.5 m in a 0.1 m grid
    np.savez(tmp_path / "c.npz", heights=h, cell_size=0.1, start=np.array([0.5, 0.0, 0.0]), goal_x=2.8)
    t = load_npz(tmp_path / "c.npz", CFG)
    x = np.arange(CFG.shape[0]) * CFG.cell_size
    assert np.allclose(t.heights[(x > 1.55) & (x < 3.0)], 0.1) and np.allclose(t.heights[x < 1.4], 0)


@pytest.mark.parametrize("arrays, message", [
    ({"cell_size": 0.05}, "missing required array 'heights'"),
    ({"heights": np.zeros(5, np.float32), "cell_size": 0.05}, "must be 2-D"),
    ({"heights": np.full((10, 10), np.nan, np.float32), "cell_size": 0.05}, "non-finite"),
    ({"heights": np.zeros((10, 10), np.float32), "cell_size": -1.0}, "cell_size"),
    ({"heights": np.zeros((10, 10), np.float32), "cell_size": 0.05, "reflective": np.zeros((3, 3), bool)},
     "reflective"),
    ({"heights": np.zeros((500, 10), np.float32), "cell_size": 0.05}, "larger than the simulator grid"),
    ({"heights": np.zeros((10, 10), np.float32), "cell_size": 0.05, "colour": np.zeros(3)}, "unknown arrays"),
    ({"heights": np.zeros((100, 10), np.float32), "cell_size": 0.05, "goal_x": 99.0}, "goal_x"),
])
def test_malformed_npz_fails_with_named_problem(tmp_path, arrays, message):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(TerrainFileError, match=message):
        load_npz(path, CFG)


def test_truncated_npz(tmp_path):
    path = tmp_path / "trunc.npz"
    np.savez(path, heights=np.zeros((50, 20), np.float32), cell_size=0.05)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(TerrainFileError, match="not a readable"):
        load_npz(path, CFG)
