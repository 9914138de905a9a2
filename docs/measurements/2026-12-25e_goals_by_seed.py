"""Goal-by-goal figures of an eval.py --dynamics shifted results file (test): per seed."""
import gzip, json, sys
from jaxtrav.bench.seeds import HIDDEN_GROUND
p = sys.argv[1]
d = json.load(gzip.open(p) if p.endswith(".gz") else open(p))
for tag, res in (("nominal", d), ("shifted", d["shifted"])):
    ms = res["methods"]; fams = res["setup"]["families"]
    tree = ms["tree"]["per_family"]
    fixed = {c: ms[c]["per_family"] for c in "IVLU"}
    print(f"== {tag}")
    for r in ms["rl"]["per_seed"]:
        o = r["overall"]; pf = r["per_family"]
        below_tree = [f for f in fams if pf[f]["success_rate"] < tree[f]["success_rate"] - 1e-9]
        below_fixed = [(f, round(pf[f]["success_rate"]*100), max(round(fixed[c][f]["success_rate"]*100) for c in "IVLU"))
                       for f in fams if f not in HIDDEN_GROUND and
                       pf[f]["success_rate"] < max(fixed[c][f]["success_rate"] for c in "IVLU") - 1e-9]
        eps = [pf[f] for f in fams if f in HIDDEN_GROUND]
        probes = sum(e["probes_per_episode"]*e["episodes"] for e in eps)/sum(e["episodes"] for e in eps)
        fails = {f: {k: v for k, v in pf[f]["outcomes"].items() if k not in ("goal", "safe_stop") and v}
                 for f in fams if any(v for k, v in pf[f]["outcomes"].items() if k not in ("goal", "safe_stop"))}
        print(f"seed {r['seed']}: success {o['success_rate']*100:.1f} {[round(x*100,1) for x in o['success_ci']]} "
              f"crashes {o['flipovers']}+{o['falls']} unsafe {o['unsafe_moves']} probes(hidden) {probes:.2f} probes(all) {o['probes_per_episode']:.2f} "
              f"needless {o['needless_stops']} stuck {o['stuck']} timeouts {o['outcomes']['timeout']}; below tree {below_tree}; "
              f"below best fixed {below_fixed}; failures {fails}")
    print("mean", round(ms["rl"]["overall"]["success_rate"]*100, 2), [round(x*100, 1) for x in ms["rl"]["overall"]["success_ci"]])
print("dynamics_shift rl", d["dynamics_shift"]["rl"])
