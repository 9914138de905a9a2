import numpy as np
import pytest

from jaxtrav.config import TerrainConfig
from jaxtrav.terrain import (FAMILIES, IMPASSABLE, PALLET, RANGES, SPLITS, TEST_ONLY, TRAIN_ONLY, VAL_ONLY,
                             TerrainFileError, derive_hazard, derive_passable, generate, load_npz, make_bank, save_npz,
                             split_families)

CFG = TerrainConfig()
WITH_TRAIN_ONLY = TerrainConfig(train_only=tuple(TRAIN_ONLY))   # the default families and every training-only one
X_GRID = np.arange(CFG.shape[0]) * CFG.cell_size       # x (m) of the grid's rows


def test_generation_is_deterministic_in_the_seed():
    for fam in FAMILIES:
        split = "test" if fam in TEST_ONLY else "val" if fam in VAL_ONLY else "train"
        a, b = generate(CFG, fam, split, 3), generate(CFG, fam, split, 3)
        np.testing.assert_array_equal(a.heights, b.heights)
        np.testing.assert_array_equal(a.reflective, b.reflective)
        assert a.params == b.params
    assert generate(CFG, "rubble", "train", 3).params != generate(CFG, "rubble", "train", 4).params


def test_train_and_test_ranges_are_disjoint():
    """Every family, every parameter: [lo, hi) intervals of train and test share no value."""
    assert set(RANGES) | set(TEST_ONLY) | set(TRAIN_ONLY) | set(VAL_ONLY) == set(FAMILIES)
    assert not set(RANGES) & set(TEST_ONLY) and not (set(RANGES) | set(TEST_ONLY)) & set(TRAIN_ONLY)
    assert not (set(RANGES) | set(TEST_ONLY) | set(TRAIN_ONLY)) & set(VAL_ONLY)
    for fam, splits in RANGES.items():
        assert set(splits) == {"train", "test"} and set(splits["train"]) == set(splits["test"]), fam
        for key, (lo, hi) in splits["test"].items():
            tlo, thi = splits["train"][key]
            assert lo < hi and tlo < thi, (fam, key)
            assert max(lo, tlo) >= min(hi, thi), (fam, key, (tlo, thi), (lo, hi))
        for split, ranges in (("train", splits["train"]), ("val", splits["train"]), ("test", splits["test"])):
            for seed in range(20):
                p = generate(CFG, fam, split, seed).params
                for key, (lo, hi) in ranges.items():
                    assert lo <= p[key] < hi, (fam, split, key, p[key])


def test_splits_draw_their_own_terrains():
    """val uses the train ranges on other terrains than any training bank; test-only families exist in the
    test split only."""
    for fam in CFG.families:
        a, b = generate(CFG, fam, "train", 5), generate(CFG, fam, "val", 5)
        assert a.params != b.params
    train_params = {tuple(sorted(generate(CFG, "ramp", "train", s).params.items())) for s in range(200)}
    assert not any(tuple(sorted(generate(CFG, "ramp", "val", s).params.items())) in train_params for s in range(200))
    for fam in TEST_ONLY:
        generate(CFG, fam, "test", 0)
        for split in ("train", "val"):
            with pytest.raises(ValueError, match="test-only"):
                generate(CFG, fam, split, 0)
    assert split_families(CFG, "train") == CFG.families
    assert split_families(CFG, "val") == CFG.families + tuple(VAL_ONLY)
    assert set(split_families(CFG, "test")) == set(CFG.families) | set(TEST_ONLY)
    train_bank = make_bank(CFG, "train", 1, 0)
    assert not set(train_bank.families) & (set(TEST_ONLY) | set(VAL_ONLY))
    with pytest.raises(ValueError, match="split"):
        generate(CFG, "flat", "holdout", 0)


def test_training_only_families_are_in_training_banks_only():
    """``terrain.train_only`` adds its families to the train split and nowhere else, each drawn from its one
    range (train and val); none of them has a test range, so the suites every method is measured on stay."""
    assert split_families(WITH_TRAIN_ONLY, "train") == CFG.families + tuple(TRAIN_ONLY)
    assert split_families(WITH_TRAIN_ONLY, "val") == split_families(CFG, "val")
    assert split_families(WITH_TRAIN_ONLY, "test") == split_families(CFG, "test")
    bank = make_bank(WITH_TRAIN_ONLY, "train", 2, 0)
    assert set(bank.families) == set(CFG.families) | set(TRAIN_ONLY) and len(bank) == 2 * len(bank.families)
    default = make_bank(CFG, "train", 2, 0)           # the default families' terrains are unchanged
    np.testing.assert_array_equal(bank.heights[:len(default)], default.heights)
    for fam, ranges in TRAIN_ONLY.items():
        for split in ("train", "val"):
            for seed in range(10):
                t = generate(CFG, fam, split, seed)
                assert all(lo <= t.params[k] < hi for k, (lo, hi) in ranges.items()), (fam, t.params)
                assert t.passable == (fam not in IMPASSABLE)
        with pytest.raises(ValueError, match="training-only"):
            generate(CFG, fam, "test", 0)
    with pytest.raises(ValueError, match="terrain.train_only"):
        TerrainConfig(train_only=("hole",)).validate("terrain")


def test_training_only_hidden_hazards_have_twins_the_laser_cannot_tell_apart():
    """A foil_pothole and its twin foil_dip draw one patch and footprint: the hole lies wholly under the patch,
    whose far side and sides are flat ground, and the dip is too shallow to be a hazard. A foil_drop is deeper
    than the fall depth, under the patch range of its twin foil_step_down. A foil_skew_pit and its twin
    foil_skew_dip draw one skewed patch and footprint, and the pit reaches the leading track first."""
    for seed in range(8):
        hole, dip = generate(CFG, "foil_pothole", "train", seed), generate(CFG, "foil_dip", "train", seed)
        assert hole.hazard.any() and not (hole.hazard & ~hole.reflective).any(), seed
        assert np.allclose(hole.heights[~hole.reflective], 0.0)          # nothing visible gives the hole away
        assert dip.reflective.any() and not dip.hazard.any() and dip.heights.min() > -CFG.hazard_drop
        assert np.allclose(dip.heights[~dip.reflective], 0.0)
        # both tracks (y = +-0.15 m) run over the pothole
        p = hole.params
        yc = p["offset"] * p["side"]
        assert abs(yc) + 0.15 < p["width"] / 2, p
        drop = generate(CFG, "foil_drop", "train", seed)
        assert drop.hazard.any() and drop.heights.min() < -CFG.hazard_drop and not drop.passable
        skew, sdip = generate(CFG, "foil_skew_pit", "train", seed), generate(CFG, "foil_skew_dip", "train", seed)
        assert skew.hazard.any() and not (skew.hazard & ~skew.reflective).any() and not skew.passable
        assert np.allclose(skew.heights[~skew.reflective], 0.0)
        assert np.allclose(sdip.heights[~sdip.reflective], 0.0)
        assert not sdip.hazard.any() and sdip.passable and sdip.heights.min() > -CFG.hazard_drop
        # the leading track (y = 0.15 m on the side drawn) meets the pit a grid cell or more before the centre line
        y = -CFG.width / 2 + np.arange(CFG.shape[1]) * CFG.cell_size
        first = lambda j: X_GRID[np.flatnonzero(skew.hazard[:, j])[0]]
        lead, centre = np.argmin(np.abs(y - 0.15 * skew.params["side"])), np.argmin(np.abs(y))
        assert first(centre) - first(lead) >= CFG.cell_size - 1e-6, skew.params
    for k in ("width", "length", "offset", "margin"):
        assert TRAIN_ONLY["foil_pothole"][k] == TRAIN_ONLY["foil_dip"][k]
    for k in ("angle", "length", "margin"):
        assert TRAIN_ONLY["foil_skew_pit"][k] == TRAIN_ONLY["foil_skew_dip"][k]
    assert TRAIN_ONLY["foil_drop"]["patch"] == RANGES["foil_step_down"]["train"]["patch"]
    assert TRAIN_ONLY["foil_drop"]["height"][0] > CFG.hazard_drop > TRAIN_ONLY["foil_dip"]["depth"][1]


def test_val_only_families_are_in_val_only_and_their_twins_look_alike():
    """``terrain.val_families`` adds a hidden hazard and its twin to val and nowhere else; they are a shape
    unlike any other split's: the ground under one track falls away to the map's edge (open to the side, no
    far lip), under a patch over that side only. The laser sees flat ground around either twin; the notch is
    deeper than the fall depth under the track at 0.15 m for longer than the robot, the shelf harmless."""
    for fam in ("foil_notch", "foil_shelf"):
        ranges = VAL_ONLY[fam]
        for split in ("train", "test"):
            with pytest.raises(ValueError, match="val-only"):
                generate(CFG, fam, split, 0)
        for seed in range(10):
            t = generate(CFG, fam, "val", seed)
            assert all(lo <= t.params[k] < hi for k, (lo, hi) in ranges.items()), (fam, t.params)
            assert t.passable == (fam == "foil_shelf")
            assert np.allclose(t.heights[~t.reflective], 0.0)            # nothing visible gives it away
            side = t.params["side"]
            y = -CFG.width / 2 + np.arange(CFG.shape[1]) * CFG.cell_size
            far, near = np.argmin(np.abs(y - side * 0.95)), np.argmin(np.abs(y + side * 0.5))
            assert t.reflective[:, near].sum() == 0                      # the other half of the map is seen
            hidden = t.heights[:, far] < -0.01
            assert hidden.any() and t.reflective[hidden, far].all()     # open to the map's edge, under the patch
            track = np.argmin(np.abs(y - side * 0.15))
            lower = t.heights[:, track] < -0.01
            assert lower.sum() * CFG.cell_size >= 0.95                  # longer than the robot under the track
            if fam == "foil_notch":
                assert t.hazard[:, track].any() and t.heights.min() <= -0.6
            else:
                assert not t.hazard.any() and t.heights.min() >= -0.08
    assert {k: v for k, v in VAL_ONLY["foil_notch"].items() if k != "depth"} == \
        {k: v for k, v in VAL_ONLY["foil_shelf"].items() if k != "depth"}
    with pytest.raises(ValueError, match="terrain.val_families"):
        TerrainConfig(val_families=("hole",)).validate("terrain")
    assert split_families(TerrainConfig(val_families=()), "val") == CFG.families


def test_long_val_only_families_lie_beyond_train_and_test():
    """foil_long_*, rubble_rough: a training family's ground in val only, every parameter drawn from a range disjoint
    from that family's train and test ranges and beyond the train range on test's side; the patch ends before
    the goal, the pit lies wholly under it, and nothing the laser sees gives the ground away."""
    from jaxtrav.terrain import VAL_BEYOND
    assert set(VAL_BEYOND) <= set(VAL_ONLY) and set(VAL_BEYOND.values()) <= set(RANGES)
    for fam, base in VAL_BEYOND.items():
        assert set(VAL_ONLY[fam]) == set(RANGES[base]["train"]), fam
        for key, (lo, hi) in VAL_ONLY[fam].items():
            (tlo, thi), (slo, shi) = RANGES[base]["train"][key], RANGES[base]["test"][key]
            assert lo < hi and lo >= max(thi, shi), (fam, key)       # beyond both, on test's side of train
            assert slo >= thi, (base, key)                           # (test lies above train for these)
        for split in ("train", "test"):
            with pytest.raises(ValueError, match="val-only"):
                generate(CFG, fam, split, 0)
        for seed in range(10):
            t = generate(CFG, fam, "val", seed)
            assert t.passable == (fam != "foil_long_pit") == (base != "foil_pit"), (fam, seed)
            if fam == "rubble_rough":   # visible ground, rougher than test's
                assert not t.reflective.any() and not t.hazard.any()
                continue
            if fam == "foil_long_flat":
                assert np.allclose(t.heights, 0.0) and t.reflective.any()
            assert X_GRID[t.reflective.any(1)].max() < t.goal_x - 0.3, (fam, seed)
            if fam == "foil_long_pit":
                assert t.reflective[t.hazard].all() and t.heights.min() <= -1.3
            else:
                assert not t.hazard.any()
            if fam == "foil_long_step_down":
                row = t.heights[:, CFG.shape[1] // 2]
                seen = ~t.reflective[:, CFG.shape[1] // 2]
                np.testing.assert_allclose(np.unique(row[seen]), [-t.params["height"], 0.0], atol=1e-5)
                edge = np.flatnonzero(np.diff(row) < -0.2)
                assert len(edge) == 1 and t.reflective[edge[0] + 1, CFG.shape[1] // 2]   # the edge is hidden


def test_layouts_vary_within_bounds():
    for split in SPLITS:
        xs, yaws = [], []
        for fam in split_families(CFG, split):
            for seed in range(10):
                t = generate(CFG, fam, split, seed)
                xs.append(t.params["obstacle_x"])
                yaws.append(float(t.start[2]))
                assert abs(t.start[2]) <= CFG.start_yaw + 1e-6
                assert t.start[0] + 0.5 < t.params["obstacle_x"] < t.goal_x
        xs = np.array(xs)
        assert xs.min() < CFG.obstacle_x - 0.2 and xs.max() > CFG.obstacle_x + 0.2, split
        assert np.std(yaws) > 0.05, split


def test_derived_safety_rule_matches_every_family():
    """The one geometric rule (jaxtrav.terrain.safety) gives every procedural family's hazard cells and
    passability, in every split."""
    for split in SPLITS:
        for fam in split_families(WITH_TRAIN_ONLY, split):
            for seed in range(8):
                t = generate(CFG, fam, split, seed)
                hz = derive_hazard(t.heights, CFG.cell_size, CFG.hazard_drop)
                np.testing.assert_array_equal(hz, t.hazard, err_msg=f"{split} {fam} {seed}")
                assert derive_passable(hz, CFG.cell_size, CFG.width, t.start, t.goal_x,
                                       CFG.path_half_width) == t.passable, (split, fam, seed)
                assert t.passable == (fam not in IMPASSABLE)


def test_narrow_hazards_can_hide_from_one_column():
    """hole / foil_hole: narrower than the DEM's 0.5 m, off the centre line, yet in the robot's path."""
    for fam in ("hole", "foil_hole"):
        for seed in range(10):
            t = generate(CFG, fam, "test", seed)
            cols = np.flatnonzero(t.hazard.any(0))
            width = (cols.max() - cols.min() + 1) * CFG.cell_size
            assert 0.35 <= width < 0.5 and not t.passable       # the DEM is 5 x 0.1 m wide
    t = generate(CFG, "foil_hole", "test", 0)
    assert (t.reflective[t.hazard]).all()                 # the laser sees none of the hole


def test_family_shapes():
    x = np.arange(CFG.shape[0]) * CFG.cell_size
    step = generate(CFG, "step_up", "train", 0)
    x0 = step.params["obstacle_x"]
    assert np.allclose(step.heights[x < x0 - 0.05], 0) and np.all(step.heights[x > x0 + 0.1] > 0.07)
    pallet = generate(CFG, "pallet", "train", 0)
    assert np.isclose(pallet.heights.max(), PALLET[2])
    assert np.isclose((pallet.heights > 0).sum() * CFG.cell_size ** 2, PALLET[0] * PALLET[1], rtol=0.15)
    for fam in IMPASSABLE:
        t = generate(CFG, fam, "train" if fam in TRAIN_ONLY else "val" if fam in VAL_ONLY else "test", 0)
        assert not t.passable and t.hazard.any() and t.heights.min() <= -0.55
    foil = generate(CFG, "foil_pit", "train", 0)
    assert (foil.reflective & foil.hazard).any()          # the dangerous twin hides a pit
    harmless = generate(CFG, "foil_flat", "train", 0)
    assert harmless.reflective.any() and not harmless.hazard.any() and np.allclose(harmless.heights, 0)
    two = generate(CFG, "two_obstacles", "test", 1)
    rises = np.abs(np.diff(two.heights[:, CFG.shape[1] // 2])) > 0.05
    assert rises.sum() >= 2 and two.passable          # two separate edges before the goal
    assert x[np.flatnonzero(rises)].max() < two.goal_x


def test_hidden_hazards_look_like_their_harmless_twins():
    """What the laser can see of a foil_pit is what it sees of a foil_flat: the pit lies wholly under the
    patch, with flat visible ground beyond it, and both twins draw their patches from one range. Otherwise the
    far side gives the answer away and probing is never learned."""
    for split in ("train", "test"):
        for seed in range(6):
            pit, flat = generate(CFG, "foil_pit", split, seed), generate(CFG, "foil_flat", split, seed)
            assert pit.hazard.any() and not (pit.hazard & ~pit.reflective).any(), (split, seed)
            beyond = X_GRID[:, None] >= pit.params["obstacle_x"] - 0.15 + pit.params["patch"]
            assert np.allclose(pit.heights[beyond[:, 0]], 0.0), (split, seed)    # the far bank is flat ground
            assert pit.params["length"] >= 0.55, pit.params                       # still a hazard in every configuration
            assert flat.reflective.any() and not flat.hazard.any(), (split, seed)  # the twin: hidden, harmless
        assert RANGES["foil_pit"][split]["patch"] == RANGES["foil_flat"][split]["patch"]


def test_bank_stacks_families():
    bank = make_bank(CFG, "train", 2, 0)
    assert len(bank) == 2 * len(CFG.families)
    assert bank.heights.shape == (len(bank),) + CFG.shape
    assert set(bank.family_id) == set(range(len(CFG.families)))
    test = make_bank(CFG, "test", 1, 0)
    assert test.families == CFG.families + CFG.test_families


def test_npz_round_trip(tmp_path):
    for fam in ("foil_step_down", "foil_pit"):
        t = generate(CFG, fam, "train", 1)
        path = tmp_path / "t.npz"
        save_npz(path, t, CFG.cell_size, CFG.width)
        back = load_npz(path, CFG)
        np.testing.assert_allclose(back.heights, t.heights)
        np.testing.assert_array_equal(back.reflective, t.reflective)
        np.testing.assert_array_equal(back.hazard, t.hazard)
        assert back.passable == t.passable


def _hidden_hole_file(path, **extra):
    """A 4 x 2 m scan with a 0.3 x 0.4 m hole, 0.8 m deep, under a reflective patch, off the centre line."""
    h = np.zeros((81, 41), np.float32)              # 0.05 m cells: x 0..4 m, y -1..1 m
    hole = (slice(50, 58), slice(22, 28))           # x 2.5-2.9 m, y 0.1-0.4 m
    h[hole] = -0.8
    refl = np.zeros(h.shape, bool)
    refl[45:62] = True
    np.savez(path, heights=h, cell_size=0.05, reflective=refl, start=np.array([1.0, 0.0, 0.0]), goal_x=3.6,
             **extra)
    return hole


def test_npz_hidden_hole_without_labels_is_a_hazard(tmp_path):
    """No hazard array: the derived rule marks the hidden hole, and the path across it is impassable."""
    _hidden_hole_file(tmp_path / "hole.npz")
    t = load_npz(tmp_path / "hole.npz", CFG)
    x = np.arange(CFG.shape[0]) * CFG.cell_size
    y = -CFG.width / 2 + np.arange(CFG.shape[1]) * CFG.cell_size
    X, Y = np.meshgrid(x, y, indexing="ij")
    inside = (X > 2.5) & (X < 2.85) & (Y > 0.1) & (Y < 0.35)
    assert t.hazard[inside].all() and not t.hazard[(X < 2.4) | (X > 3.0)].any()
    assert (t.reflective & t.hazard).any()
    assert not t.passable and t.params["hazard"] == "derived" and t.params["passable"] == "derived"
    # Beside the path (start y = -0.6 m: the corridor reaches y = -0.25 m) it is passable.
    np.savez(tmp_path / "beside.npz", **{k: v for k, v in np.load(tmp_path / "hole.npz").items() if k != "start"},
             start=np.array([1.0, -0.6, 0.0]))
    assert load_npz(tmp_path / "beside.npz", CFG).passable


def test_npz_labels_from_the_file_win(tmp_path):
    _hidden_hole_file(tmp_path / "h.npz", hazard=np.zeros((81, 41), bool), passable=np.bool_(True))
    t = load_npz(tmp_path / "h.npz", CFG)
    assert not t.hazard.any() and t.passable and t.params["hazard"] == "file"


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
    ({"heights": np.zeros((10, 10), np.float32), "cell_size": 0.05, "hazard": np.zeros((10, 10), np.int8)},
     "'hazard' must be bool"),
    ({"heights": np.zeros((10, 10), np.float32), "cell_size": 0.05, "passable": np.zeros(3, bool)},
     "'passable' must be one bool"),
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
