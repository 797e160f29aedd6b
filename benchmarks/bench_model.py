"""Model benchmark: parameters, FLOPs per inference, latency at batch 1, training samples/s.

Inputs are full-size random features of the preset (every agent, map and route slot valid: the
worst case; real samples are trimmed to their valid counts and run faster). The floor is the
inference FLOPs divided by the measured fp32 matmul rate of this CPU.

    python benchmarks/bench_model.py [--preset paper] [--threads 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from torch.utils import flop_counter
from torch.utils.flop_counter import FlopCounterMode

from int2planner.features.batch import FeatureBatch
from int2planner.features.columns import AgentFeature, MapFeature, RouteFeature
from int2planner.model import Int2PlannerModel, count_parameters, get_preset, int2planner_loss

# FlopCounterMode knows the CUDA attention kernels only; count the CPU flash kernel the same way.
_CPU_FLASH = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu
_CPU_FLASH_BWD = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu_backward
if _CPU_FLASH not in flop_counter.flop_registry:

    @flop_counter.register_flop_formula(_CPU_FLASH)
    def _cpu_flash_flop(query, key, value, *args, out_shape=None, **kwargs) -> int:
        return flop_counter.sdpa_flop_count(query, key, value)  # shapes, not tensors

    @flop_counter.register_flop_formula(_CPU_FLASH_BWD)
    def _cpu_flash_bwd_flop(grad_out, query, key, value, *args, out_shape=None, **kwargs) -> int:
        return flop_counter.sdpa_backward_flop_count(grad_out, query, key, value)


def full_batch(preset: str, batch_size: int, seed: int = 0) -> FeatureBatch:
    fc = get_preset(preset).features
    g = torch.Generator().manual_seed(seed)
    B, A, Th = batch_size, fc.max_agents, fc.history_steps
    Pm, Pr, Np, Nq, M, Tf = (
        fc.max_map_polylines,
        fc.max_route_polylines,
        fc.polyline_points,
        fc.num_ego_intentions,
        fc.num_agent_modes,
        fc.future_steps,
    )

    def ones(*shape: int) -> torch.Tensor:
        return torch.ones(*shape, dtype=torch.bool)

    return FeatureBatch(
        agents=torch.randn(B, A, Th, len(AgentFeature), generator=g) * 10,
        agents_mask=ones(B, A, Th),
        agents_valid=ones(B, A),
        agent_types=torch.zeros(B, A, dtype=torch.long),
        agent_pose=torch.randn(B, A, 3, generator=g),
        agent_index=torch.arange(A).expand(B, A).contiguous(),
        map_polylines=torch.randn(B, Pm, Np, len(MapFeature), generator=g) * 10,
        map_mask=ones(B, Pm, Np),
        route_polylines=torch.randn(B, Pr, Np, len(RouteFeature), generator=g) * 10,
        route_mask=ones(B, Pr, Np),
        ego_intention=torch.randn(B, Nq, 2, generator=g) * 30,
        ego_intention_valid=ones(B, Nq),
        agent_intention=torch.randn(B, A, M, 2, generator=g) * 30,
        origin=torch.zeros(B, 3, dtype=torch.float64),
        future_xy=torch.randn(B, A, Tf, 2, generator=g) * 30,
        future_valid=ones(B, A, Tf),
    )


def matmul_gflops(n: int = 1024, repeats: int = 30, clock=time.perf_counter) -> float:
    """Best fp32 GFLOP/s of an n x n matmul (a rate the model's matmuls cannot exceed), by
    ``clock`` (wall time; ``time.process_time``: the CPU time of this process's threads, which
    time taken by other processes on a shared machine does not inflate)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    best = float("inf")
    for _ in range(repeats):
        t = clock()
        a @ b
        best = min(best, clock() - t)
    return 2 * n**3 / best / 1e9


def flops(model: torch.nn.Module, batch: FeatureBatch, train: bool) -> int:
    model.train(train)
    with FlopCounterMode(display=False) as counter:
        if train:
            int2planner_loss(model(batch, all_iterations=True), batch)["loss"].backward()
        else:
            with torch.inference_mode():
                model(batch)
    model.zero_grad(set_to_none=True)
    return int(counter.get_total_flops())


def latency_ms(model: torch.nn.Module, batch: FeatureBatch, repeats: int, bf16: bool) -> tuple[float, float]:
    model.eval()
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        for _ in range(5):
            model(batch)
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            model(batch)
            times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e3, min(times) * 1e3


def train_samples_per_s(
    model: torch.nn.Module, batch: FeatureBatch, steps: int, bf16: bool
) -> tuple[float, float]:
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=0.01)
    times = []
    for i in range(steps + 1):
        t = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = model(batch, all_iterations=True)
        int2planner_loss(out, batch)["loss"].backward()
        opt.step()
        if i:  # the first step allocates the optimizer state
            times.append(time.perf_counter() - t)
    b = batch.batch_size
    return b / statistics.median(times), b / min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=50, help="Timed inferences.")
    ap.add_argument("--train-steps", type=int, default=6, help="Timed training steps.")
    ap.add_argument("--train-batch", type=int, default=32)
    ap.add_argument("--json", default=None, help="Also write the results here.")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = get_preset(args.preset)
    model = Int2PlannerModel(cfg)
    b1, bt = full_batch(args.preset, 1), full_batch(args.preset, args.train_batch)
    rate = matmul_gflops()
    infer_flops = flops(model, b1, train=False)
    train_flops = flops(model, bt, train=True)
    timings = {}
    for name, bf16 in (("fp32", False), ("bf16_mixed", True)):
        med, best = latency_ms(model, b1, args.repeats, bf16)
        sps_med, sps_best = train_samples_per_s(model, bt, args.train_steps, bf16)
        timings[name] = {
            "latency_ms_median": med,
            "latency_ms_best": best,
            "train_samples_per_s_median": sps_med,
            "train_samples_per_s_best": sps_best,
        }
    fc = cfg.features
    res = {
        "preset": args.preset,
        "threads": args.threads,
        "parameters": count_parameters(model),
        "tokens": {
            "agents": fc.max_agents,
            "map_polylines": fc.max_map_polylines,
            "route_polylines": fc.max_route_polylines,
            "ego_queries": fc.num_ego_intentions,
            "agent_queries": (fc.max_agents - 1) * fc.num_agent_modes,
            "iterations": cfg.model.iterations,
        },
        "inference_gflop": infer_flops / 1e9,
        "train_step_gflop": train_flops / 1e9,
        "matmul_gflops_per_s": rate,
        "inference_floor_ms": infer_flops / (rate * 1e9) * 1e3,
        "train_batch": args.train_batch,
        "train_floor_samples_per_s": args.train_batch / (train_flops / (rate * 1e9)),
        **{f"{p}.{k}": v for p, d in timings.items() for k, v in d.items()},
    }
    for k, v in res.items():
        print(f"{k:>28}: {v:.4g}" if isinstance(v, float) else f"{k:>28}: {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
