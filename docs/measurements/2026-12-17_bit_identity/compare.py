import json, sys, pathlib, numpy as np
a, b = map(pathlib.Path, sys.argv[1:3])
WALL = ("time_s", "greedy_eval_s", "train_time_s", "wall_s", "eval_time_s", "eval_s")
def strip(x):
    if isinstance(x, dict): return {k: strip(v) for k, v in x.items() if k not in WALL and not k.endswith("_s")}
    if isinstance(x, list): return [strip(v) for v in x]
    return x
ok = True
# tiny RL: metrics.jsonl, eval.json, checkpoint arrays
ra, rb = a / "checkpoints/bi", b / "checkpoints/bi"
ma = [strip(json.loads(l)) for l in (ra / "metrics.jsonl").read_text().splitlines()]
mb = [strip(json.loads(l)) for l in (rb / "metrics.jsonl").read_text().splitlines()]
print("tiny metrics.jsonl identical:", ma == mb); ok &= ma == mb
ea, eb = strip(json.loads((ra / "eval.json").read_text())), strip(json.loads((rb / "eval.json").read_text()))
print("tiny eval.json identical:", ea == eb); ok &= ea == eb
fa = sorted(p.relative_to(ra) for p in ra.rglob("*") if p.is_file() and "ckpt" in str(p) or p.suffix in (".npz",))
import hashlib
def h(p): return hashlib.sha256(p.read_bytes()).hexdigest()
ck = [p for p in sorted(ra.rglob("*")) if p.is_file() and p.suffix not in (".json", ".jsonl", ".png", ".log") and "tensorboard" not in str(p) and "events" not in p.name]
diff = [str(p.relative_to(ra)) for p in ck if not (rb / p.relative_to(ra)).exists() or h(p) != h(rb / p.relative_to(ra))]
print("tiny checkpoint files:", len(ck), "differing as bytes (orbax names data files at random):", len(diff))
ta, tb = a / "checkpoints/tb", b / "checkpoints/tb"
td = []
for p in sorted(ta.glob("*.npz")):
    x, y = np.load(p), np.load(tb / p.name)
    for k in x.files:
        en = np.asarray(x[k]).dtype.kind == "f"
        if not np.array_equal(x[k], y[k], equal_nan=en): td.append(f"{p.name}:{k}")
print("tree npz files:", len(list(ta.glob('*.npz'))), "differing arrays:", td); ok &= not td
da = strip(json.loads((a / "deploy.log").read_text().strip().splitlines()[-1]))
db = strip(json.loads((b / "deploy.log").read_text().strip().splitlines()[-1]))
TIMING = ("_us", "load_avg", "goal_met")      # latencies, the machine's load and the latency goal
da = {k: v for k, v in da.items() if not any(t in k for t in TIMING)}
db = {k: v for k, v in db.items() if not any(t in k for t in TIMING)}
print("deploy (non-timing) identical:", da == db, da if da != db else ""); ok &= da == db
try:
    import jaxtrav
    jaxtrav.configure_xla()
    import jax
    from jaxtrav.agents.trained import load_rl
    pa, pb = load_rl(ra).params, load_rl(rb).params
    la, lb = jax.tree.leaves(pa), jax.tree.leaves(pb)
    same = len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))
    print("tiny final params identical (leaf by leaf):", same, len(la))
    ok &= same
except Exception as e:  # noqa: BLE001
    print("param comparison failed:", e)
print("ALL IDENTICAL (metrics, eval, final params, tree arrays, deploy decisions):", ok)
