"""python -m jaxtrav.bench seeds: the JSON line and the table from a comparison's results."""
import json

import numpy as np

from jaxtrav.bench.seeds import main, summary, table
from jaxtrav.compare import report
from jaxtrav.eval import metrics as M


def _fam(success, episodes=8, probes=0.0, unsafe=0, crashes=0):
    return {"success_rate": success, "episodes": episodes, "probes_per_episode": probes, "unsafe_moves": unsafe,
            "flipovers": crashes, "falls": 0}


def _results(seed_fams, tree_fams):
    fams = list(tree_fams)

    def overall(pf):
        n = sum(v["episodes"] for v in pf.values())
        return {"success_rate": sum(v["success_rate"] * v["episodes"] for v in pf.values()) / n, "episodes": n,
                "unsafe_moves": sum(v["unsafe_moves"] for v in pf.values()),
                "flipovers": sum(v["flipovers"] for v in pf.values()), "falls": 0,
                "probes_per_episode": sum(v["probes_per_episode"] * v["episodes"] for v in pf.values()) / n}
    per_seed = [{"seed": s, "per_family": pf, "overall": overall(pf)} for s, pf in enumerate(seed_fams)]
    scores = [[pf[f]["success_rate"] for f in fams] for pf in seed_fams]
    rl = {"status": "ok", "per_seed": per_seed, "overall": {"success_ci": [0.5, 0.9]},
          "seeds": M.seed_aggregate(scores)}
    tree = {"status": "ok", "per_family": tree_fams, "overall": overall(tree_fams)}
    fixed = {c: {"status": "ok", "per_family": {f: _fam(0.5) for f in fams}, "overall": _fam(0.5)} for c in "IVLU"}
    return {"setup": {"families": fams, "suite": "test"}, "methods": {"rl": rl, "tree": tree, **fixed}}


def test_summary_takes_the_worst_seed_and_hidden_ground_probes():
    seeds = [{"flat": _fam(1.0), "foil_flat": _fam(0.75, probes=2.0), "pit": _fam(1.0, unsafe=2)},
             {"flat": _fam(1.0), "foil_flat": _fam(0.5, probes=0.0), "pit": _fam(0.875, unsafe=5, crashes=1)}]
    tree = {"flat": _fam(1.0), "foil_flat": _fam(0.625), "pit": _fam(0.5)}
    r = summary(_results(seeds, tree), None, 300.0)
    assert r["seeds"] == [0, 1] and np.isclose(r["success_worst"], (1 + 0.5 + 0.875) / 3)
    assert np.isclose(r["success_mean"], np.mean([(1 + 0.75 + 1) / 3, (1 + 0.5 + 0.875) / 3]))
    assert r["unsafe_moves_max"] == 5 and r["crashes_max"] == 1
    assert r["probes_per_episode_min"] == 0.0                  # seed 1 never probes on the foil
    assert r["beats_tree_every_family"] is False               # seed 1: foil_flat 50 % < the tree's 62.5 %
    assert r["oracle_success"] is None and r["train_s_per_seed"] == 300.0
    res = _results(seeds, tree)
    res["methods"]["oracle"] = {"status": "ok", "overall": {"success_rate": 0.97}}
    assert summary(res, None, None)["oracle_success"] == 0.97
    seeds[1]["foil_flat"] = _fam(0.625, probes=1.0)
    assert summary(_results(seeds, tree), None, None)["beats_tree_every_family"] is True
    md = table(_results(seeds, tree))
    assert "| foil_flat | 75 | 62 | 62 | 50 (I) |" in md


def test_from_json_reads_a_gzipped_comparison_and_names_a_bad_file(tmp_path, capsys):
    """--from-json takes what `eval.py --json X.json.gz` writes; a file that is not a comparison is an error
    naming it, and a comparison of another run is refused."""
    ck = tmp_path / "run"
    ck.mkdir()
    seeds = [{"flat": _fam(1.0), "pit": _fam(0.875, unsafe=3, crashes=1)}, {"flat": _fam(1.0), "pit": _fam(1.0)}]
    res = _results(seeds, {"flat": _fam(1.0), "pit": _fam(0.5)})
    res["setup"]["checkpoint"] = str(ck)
    report.write_json(res, tmp_path / "test.json.gz")
    assert main(["--checkpoint", str(ck), "--from-json", str(tmp_path / "test.json.gz")]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["seeds"] == [0, 1] and last["crashes_max"] == 1 and last["unsafe_moves_max"] == 3
    assert last["probes_per_episode_min"] is None              # no family with hidden ground in this suite
    (tmp_path / "bad.json.gz").write_bytes(b"not gzip")
    assert main(["--checkpoint", str(ck), "--from-json", str(tmp_path / "bad.json.gz")]) == 2
    assert "bad.json.gz" in capsys.readouterr().err
    res["setup"]["checkpoint"] = "checkpoints/another_run"
    report.write_json(res, tmp_path / "other.json")
    assert main(["--checkpoint", str(ck), "--from-json", str(tmp_path / "other.json")]) == 2
    assert "is not the test-suite comparison" in capsys.readouterr().err
