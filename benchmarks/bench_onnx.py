"""Batch-1 latency of the network in torch and in onnxruntime, measured in one run.

    OMP_NUM_THREADS=1 python benchmarks/bench_onnx.py [--repeats 200] [--threads 1 2]

Models: the bundled checkpoint (cpu preset) and the paper preset with random weights (latency
does not depend on the values). Inputs: full-size features of the model's config (every agent,
map and route slot valid, as ``bench_model.py``: the worst case; real samples are trimmed and run
faster), the same tensors for both runtimes. Each call is the planner's: a ``FeatureBatch`` in,
an ``Int2PlannerOutput`` out (for onnxruntime: the numpy copies in and out included). Calls of the
two runtimes alternate in rounds, so both see the same machine load; the numbers are medians over
all rounds after a warm-up. The floor is the inference FLOPs (``FlopCounterMode``) over the best
fp32 matmul rate measured in the same run at the same thread count (``bench_model.py``). Both are
also measured in CPU time (``time.process_time``), which other processes on a shared machine do
not inflate.

Writes ``benchmarks/results/onnx.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from bench_model import flops, matmul_gflops  # the same FLOP count and matmul rate

from int2planner.features.batch import FeatureBatch
from int2planner.features.columns import AgentFeature, MapFeature, RouteFeature
from int2planner.features.intentions import IntentionPoints
from int2planner.model import Int2PlannerModel, get_preset
from int2planner.model.config import Int2PlannerConfig
from int2planner.model.io import LoadedModel, load_model
from int2planner.model.onnx import OnnxModel, export_onnx
from int2planner.planners.int2planner import DEFAULT_CHECKPOINT


def full_batch(config: Int2PlannerConfig, seed: int = 0) -> FeatureBatch:
    """Batch 1, every slot of ``config``'s features valid (``bench_model.full_batch`` by config)."""
    fc = config.features
    g = torch.Generator().manual_seed(seed)
    A, Th, Pm, Pr, Np = (
        fc.max_agents,
        fc.history_steps,
        fc.max_map_polylines,
        fc.max_route_polylines,
        fc.polyline_points,
    )

    def ones(*shape: int) -> torch.Tensor:
        return torch.ones(*shape, dtype=torch.bool)

    return FeatureBatch(
        agents=torch.randn(1, A, Th, len(AgentFeature), generator=g) * 10,
        agents_mask=ones(1, A, Th),
        agents_valid=ones(1, A),
        agent_types=torch.zeros(1, A, dtype=torch.long),
        agent_pose=torch.randn(1, A, 3, generator=g),
        agent_index=torch.arange(A)[None],
        map_polylines=torch.randn(1, Pm, Np, len(MapFeature), generator=g) * 10,
        map_mask=ones(1, Pm, Np),
        route_polylines=torch.randn(1, Pr, Np, len(RouteFeature), generator=g) * 10,
        route_mask=ones(1, Pr, Np),
        ego_intention=torch.randn(1, fc.num_ego_intentions, 2, generator=g) * 30,
        ego_intention_valid=ones(1, fc.num_ego_intentions),
        agent_intention=torch.randn(1, A, fc.num_agent_modes, 2, generator=g) * 30,
        origin=torch.zeros(1, 3, dtype=torch.float64),
    )


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return platform.processor() or platform.machine()
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return platform.machine()


def _load_average() -> list[float] | None:
    """1, 5 and 15 minute load averages (the machine is shared: how busy it was)."""
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return None


def latencies(model: Int2PlannerModel, onnx: OnnxModel, batch: FeatureBatch, repeats: int, rounds: int):
    """Per-call seconds of both runtimes, alternating in ``rounds`` rounds after a warm-up: wall
    time under the runtime's name, this process's CPU time (all its threads) under
    ``<name>_cpu``."""
    times: dict[str, list[float]] = {"torch": [], "onnx": [], "torch_cpu": [], "onnx_cpu": []}
    calls = {"torch": lambda: model(batch), "onnx": lambda: onnx(batch)}
    with torch.inference_mode():
        for fn in calls.values():
            for _ in range(10):
                fn()
        per_round = max(1, repeats // rounds)
        for _ in range(rounds):
            for name, fn in calls.items():
                for _ in range(per_round):
                    t, c = time.perf_counter(), time.process_time()
                    fn()
                    times[name].append(time.perf_counter() - t)
                    times[f"{name}_cpu"].append(time.process_time() - c)
    return times


def bench(name: str, loaded: LoadedModel, threads: list[int], repeats: int, rounds: int, tmp: Path) -> dict:
    model = loaded.model.eval()
    t = time.perf_counter()
    info = export_onnx(loaded, tmp / f"{name}.onnx")
    export_s = time.perf_counter() - t
    batch = full_batch(loaded.config)
    fl = flops(model, batch, train=False)
    with torch.inference_mode():
        ref = model(batch).plans[-1]
    res: dict = {
        "config": loaded.config.name,
        "parameters": sum(p.numel() for p in model.parameters()),
        "inference_gflop": fl / 1e9,
        "export_s": export_s,
        "export_max_plan_error_m": info.max_plan_error_m,
        "threads": {},
    }
    for n in threads:
        torch.set_num_threads(n)
        rate = matmul_gflops()
        cpu_rate = matmul_gflops(clock=time.process_time)
        onnx = OnnxModel(info.path, loaded.config, threads=n)
        err = float((onnx(batch).plans[-1] - ref).abs().max())
        times = latencies(model, onnx, batch, repeats, rounds)
        med = {k: statistics.median(v) * 1e3 for k, v in times.items()}
        best = {k: min(v) * 1e3 for k, v in times.items()}
        floor_ms = fl / (rate * 1e9) * 1e3
        cpu_floor_ms = fl / (cpu_rate * 1e9) * 1e3
        res["threads"][str(n)] = {
            "matmul_gflops_per_s": rate,
            "floor_ms": floor_ms,
            "torch_ms_median": med["torch"],
            "torch_ms_best": best["torch"],
            "onnx_ms_median": med["onnx"],
            "onnx_ms_best": best["onnx"],
            "torch_over_onnx": med["torch"] / med["onnx"],
            "torch_over_floor": med["torch"] / floor_ms,
            "onnx_over_floor": med["onnx"] / floor_ms,
            "max_plan_difference_m": err,
            # the same in CPU time (what other processes on a shared machine do not inflate;
            # the sum over threads, so with n > 1 threads n x the ideal wall time)
            "cpu_matmul_gflops_per_s": cpu_rate,
            "cpu_floor_ms": cpu_floor_ms,
            "torch_cpu_ms_median": med["torch_cpu"],
            "onnx_cpu_ms_median": med["onnx_cpu"],
            "torch_cpu_over_cpu_floor": med["torch_cpu"] / cpu_floor_ms,
            "onnx_cpu_over_cpu_floor": med["onnx_cpu"] / cpu_floor_ms,
        }
        print(
            f"{name:>8} threads {n}: torch {med['torch']:.2f} ms, onnx {med['onnx']:.2f} ms "
            f"(torch / onnx {med['torch'] / med['onnx']:.2f}x), floor {floor_ms:.2f} ms at "
            f"{rate:.0f} GFLOP/s, plans differ by {err:.1e} m; CPU time: torch {med['torch_cpu']:.2f} ms, "
            f"onnx {med['onnx_cpu']:.2f} ms, floor {cpu_floor_ms:.2f} ms at {cpu_rate:.0f} GFLOP/s",
            flush=True,
        )
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200, help="Timed calls per runtime and thread count.")
    ap.add_argument("--rounds", type=int, default=10, help="Alternations of the two runtimes.")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" / "onnx.json"))
    args = ap.parse_args()
    torch.manual_seed(0)
    paper = get_preset("paper")
    fc = paper.features
    models = {
        "bundled": load_model(DEFAULT_CHECKPOINT),
        "paper": LoadedModel(
            Int2PlannerModel(paper).eval(),
            paper,
            IntentionPoints.default(fc.num_agent_modes, fc.num_ego_intentions),
        ),
    }
    import onnxruntime

    res: dict = {
        "machine": cpu_name(),
        "torch": torch.__version__,
        "onnxruntime": onnxruntime.__version__,
        "load_average": list(Path("/proc/loadavg").read_text().split()[:3])
        if Path("/proc/loadavg").exists()
        else None,
        "repeats": args.repeats,
        "models": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        for name, loaded in models.items():
            res["models"][name] = bench(name, loaded, args.threads, args.repeats, args.rounds, Path(tmp))
    res["load_average_after"] = _load_average()
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
