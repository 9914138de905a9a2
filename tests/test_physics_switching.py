"""python -m jaxtrav.studies.physics_switching: fixed and switching scripted configurations under physics time
steps, on the val suite with every val-only family (one terrain a family, one episode each)."""
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
QUICK = str(ROOT / "configs" / "quick.yaml")


def test_physics_switching_counts_crashes_and_launches_per_family(tmp_path, capsys):
    from jaxtrav.agents.runner import RLConfig
    from jaxtrav.config import VAL_ONLY_FAMILIES, load
    from jaxtrav.studies import physics_switching as ps
    from jaxtrav.terrain import split_families
    out = tmp_path / "res.json"
    assert ps.main(["--config", QUICK, "--dynamics", "nominal", "--per-family", "1", "--episodes-per-terrain", "1",
                    "--timesteps", "0.02", "--policies", "I,IL", "--json", str(out)]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    res = json.loads(out.read_text())
    assert json.loads(printed[-1]) == res                            # the last line printed is the JSON
    assert "| dt (s) | policy |" in "\n".join(printed[:-1])
    assert (res["suite"], res["dynamics"], res["per_family"]) == ("val", "nominal", 1)
    assert list(res["timesteps"]) == ["0.02"] and list(res["timesteps"]["0.02"]) == ["I", "IL"]
    sim = load(RLConfig, QUICK).sim
    families = set(split_families(sim.terrain, "val")) | set(VAL_ONLY_FAMILIES)
    for p, r in res["timesteps"]["0.02"].items():
        counts = [r["passable_episodes"], r["crashes_passable"], r["crashes_impassable"],
                  r["launch_episodes_passable"]]
        assert all(isinstance(c, int) and c >= 0 for c in counts), (p, counts)
        assert 0 < r["passable_episodes"] <= res["episodes"]
        assert r["crashes_passable"] <= r["passable_episodes"] and r["launch_episodes_passable"] <= r["passable_episodes"]
        assert 0.0 <= r["success_rate"] <= 1.0
        lo, hi = r["success_ci"]
        assert 0.0 <= lo <= r["success_rate"] <= hi <= 1.0
        assert set(r["per_family"]) == families, p                   # every family of the suite, val-only too
        assert sum(v["episodes"] for v in r["per_family"].values()) == res["episodes"]
        for f, v in r["per_family"].items():
            assert all(isinstance(v[k], int) and 0 <= v[k] <= v["episodes"] for k in ("crashes", "launch_episodes")), f
        assert sum(v["crashes"] for v in r["per_family"].values()) == r["crashes_passable"] + r["crashes_impassable"]


def test_physics_switching_rejects_bad_policies_and_timesteps(capsys):
    from jaxtrav.config import SimConfig
    from jaxtrav.studies import physics_switching as ps
    with pytest.raises(ValueError, match="--policies"):
        ps.measure(SimConfig(), policies=("I", "IX"))
    with pytest.raises(ValueError, match=r"sim\.physics\.timestep"):
        ps.measure(SimConfig(), timesteps=(0.0,))
    assert ps.main(["--config", QUICK, "--policies", "I,LZ"]) == 2
    assert "--policies" in capsys.readouterr().err
    for bad in ("0.03", "-0.01", "0"):                               # above 0.02 s, not > 0
        assert ps.main(["--config", QUICK, "--timesteps", f"0.02,{bad}"]) == 2
        err = capsys.readouterr().err
        assert f"--timesteps {float(bad):g}" in err and "sim.physics.timestep" in err, (bad, err)
    assert ps.main(["--config", QUICK, "--timesteps", "0.015"]) == 2   # the delays are no whole number of steps
    assert "--timesteps 0.015" in capsys.readouterr().err
    assert ps.main(["--config", QUICK, "--timesteps", "fast"]) == 2
    assert "--timesteps" in capsys.readouterr().err
