"""Single-sample inference latency of an exported student on one thread: onnxruntime and the numpy runtime.

    python -m jaxtrav.bench deploy [--policy EXPORT_DIR | --checkpoint STUDENT_DIR] [--calls N] [--repeats R]

``--policy``: an export (``python -m jaxtrav.distill.export``); ``--checkpoint``: a student run, exported to a
temporary directory first; neither: a freshly initialised student of the default size (latency does not
depend on the weights). The timing runs in a fresh process with ``OMP_NUM_THREADS`` / ``OPENBLAS_NUM_THREADS``
/ ``MKL_NUM_THREADS`` = 1 that imports neither jax nor flax; onnxruntime runs with one intra-op thread, sequential.

Per call: one input [1, n] (cycling over 64 synthetic ones, NaN-heavy included). ``numpy_us`` is
``Policy.decide`` (input checks, forward, the rule, the Decision object); ``numpy_forward_us`` is
``Policy.forward(check=False)``; ``onnx_us`` is ``InferenceSession.run`` of the whole graph (all outputs, the
action included). Each figure is the median over ``repeats`` timings of ``calls`` calls (the best one is
``*_min``); ``*_cpu_us`` is the same in the calling thread's CPU time (``time.thread_time_ns``: it leaves out
the time other processes hold the core, so on a busy machine it is the better estimate of the latency on an
idle core; ``load_avg_1min`` says how busy the machine was). The last line printed is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL_US = 50.0


def _inner(policy_dir: str, calls: int, repeats: int) -> dict:
    import numpy as np

    from jaxtrav.deploy import Policy
    from jaxtrav.distill.testvec import synthetic_inputs
    pol = Policy.load(policy_dir)
    lay = _Layout(pol)
    xs = [x[None].copy() for x in synthetic_inputs(lay, 64, seed=1)]
    res = {}

    def timed(name, fn) -> None:
        for i in range(min(calls, 500)):
            fn(xs[i % 64])
        wall, cpu = [], []
        for _ in range(repeats):
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            for i in range(calls):
                fn(xs[i % 64])
            c1, t1 = time.thread_time_ns(), time.perf_counter_ns()
            wall.append((t1 - t0) / calls / 1e3)
            cpu.append((c1 - c0) / calls / 1e3)
        res[f"{name}_us"], res[f"{name}_us_min"] = round(float(np.median(wall)), 2), round(float(np.min(wall)), 2)
        res[f"{name}_cpu_us"] = round(float(np.median(cpu)), 2)

    timed("numpy", pol.decide)
    timed("numpy_forward", lambda x: pol.forward(x, check=False))
    try:
        import onnxruntime as ort
    except ImportError:
        res["onnx_us"] = None
        res["onnx_note"] = "onnxruntime not installed (pip install -e '.[export]')"
    else:
        so = ort.SessionOptions()
        so.intra_op_num_threads, so.inter_op_num_threads = 1, 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        sess = ort.InferenceSession(str(Path(policy_dir) / "policy.onnx"), so, providers=["CPUExecutionProvider"])
        timed("onnx", lambda x: sess.run(None, {"sense": x}))
        res["onnxruntime"] = ort.__version__
        a = [int(sess.run(["action"], {"sense": x})[0][0]) for x in xs]
        b = [pol.decide(x).action for x in xs]
        res["same_decisions"] = a == b
    res.update(numpy=np.__version__, params=pol.n_params, n_inputs=pol.n_inputs, threads=1, calls=calls,
               repeats=repeats, goal_us=GOAL_US, jax_imported="jax" in sys.modules or "flax" in sys.modules,
               policy=str(policy_dir), load_avg_1min=round(os.getloadavg()[0], 2), cpus=os.cpu_count())
    res["goal_met"] = bool(res["numpy_us"] <= GOAL_US and (res["onnx_us"] or 0) <= GOAL_US)
    return res


class _Layout:
    """The slices synthetic_inputs needs, read from an export's policy.json."""

    def __init__(self, pol):
        self.n_dem, self.n_arm, self.n_inputs = pol.n_dem, pol.n_arm, pol.n_inputs
        self.arm_dem_slice, self.failed_slice = pol.arm, pol.failed
        self.proprio_slice = slice(pol.failed.stop, pol.n_inputs)


def _prepare(args, tmp: str) -> str:
    if args.policy:
        return args.policy
    from jaxtrav.distill.export import export
    ckpt = args.checkpoint
    if not ckpt:
        ckpt = str(Path(tmp) / "student")
        _fresh_student(ckpt)
    out = str(Path(tmp) / "export")
    export(ckpt, out, log=lambda m: print(m, file=sys.stderr))
    return out


def _fresh_student(path: str) -> None:
    import jax

    import jaxtrav
    from jaxtrav.config import SimConfig, to_dict
    from jaxtrav.distill.dagger import DistillConfig, save_student
    from jaxtrav.sensing.observation import ObsSpec
    from jaxtrav.distill.student import Student, to_numpy
    sim = SimConfig()
    cfg = DistillConfig()
    st = Student(ObsSpec.of(sim.sensing), tuple(cfg.hidden))
    rec = {"job": "distill", "sensing": to_dict(sim.sensing), "teacher": {"run": None},
           "student": {"hidden": list(st.hidden), "eps": st.eps}, "jaxtrav": jaxtrav.__version__}
    save_student(Path(path), to_numpy(st.init(jax.random.PRNGKey(0))), st.default_norm(), rec)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxtrav.bench deploy", description=__doc__.split("\n")[0])
    p.add_argument("--policy", default=None, help="an export directory (policy.onnx, policy.npz, policy.json)")
    p.add_argument("--checkpoint", default=None, help="a student run directory (exported to a temporary one)")
    p.add_argument("--calls", type=int, default=5000)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.inner:
        print(json.dumps(_inner(args.policy, args.calls, args.repeats)))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        pdir = _prepare(args, tmp)
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        cmd = [sys.executable, "-m", "jaxtrav.bench.deploy", "--inner", "--policy", pdir,
               "--calls", str(args.calls), "--repeats", str(args.repeats)]
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if r.returncode != 0:
            print(r.stderr, file=sys.stderr)
            return r.returncode
        line = r.stdout.strip().splitlines()[-1]
    res = json.loads(line)
    if not args.policy:
        res["policy"] = args.checkpoint or "fresh student (default size)"
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    import jaxtrav
    jaxtrav.configure_xla()  # before jax starts its backend
    sys.exit(main())
