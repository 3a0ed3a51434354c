"""Training-speed benchmark of cross-pose models: ms per optimiser step and the time 1000 steps take.

``semcorr bench train-speed --models semcorr taxpose --steps 20 --out speed.json``: each model (registry
name) is trained with the real training step (:class:`semcorr.model.module.CrossPoseModule`: the paper's
losses, Adam) on random cached-feature batches (``--batch-size`` × ``--num-points`` points per object,
``--feature-dim`` wide features), after ``--warmup`` untimed steps. Runs on the GPU when one is present
(``--device`` overrides). Prints a table and writes JSON to ``--out`` (atomically).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Any

import torch

from semcorr.paths import atomic_write_text


def _batch(batch_size: int, num_points: int, feature_dim: int, generator: torch.Generator, device: torch.device) -> dict[str, torch.Tensor]:
    from semcorr.geometry import random_se3

    feats = lambda: torch.nn.functional.normalize(torch.randn(batch_size, num_points, feature_dim, generator=generator), dim=-1)  # noqa: E731
    batch = {
        "points_a": torch.randn(batch_size, num_points, 3, generator=generator) * 0.03 + 0.2,
        "feats_a": feats(),
        "points_b": torch.randn(batch_size, num_points, 3, generator=generator) * 0.05,
        "feats_b": feats(),
        "T_goal_from_start": random_se3(batch_size, generator=generator),
    }
    return {k: v.to(device) for k, v in batch.items()}


def time_model(
    name: str,
    model_kwargs: dict[str, Any],
    feature_dim: int,
    batch_size: int,
    num_points: int,
    steps: int,
    warmup: int,
    device: torch.device,
    seed: int = 0,
) -> dict[str, Any]:
    """Time ``steps`` training steps (forward, losses, backward, Adam) of model ``name``."""
    from semcorr.model.module import CrossPoseModule

    torch.manual_seed(seed)
    module = CrossPoseModule(model=name, model_kwargs=model_kwargs, feature_dim=feature_dim).to(device)
    module.train()
    opt = module.configure_optimizers()
    g = torch.Generator().manual_seed(seed)
    batches = [_batch(batch_size, num_points, feature_dim, g, device) for _ in range(min(steps + warmup, 4))]

    def step(i: int) -> float:
        losses, _, _ = module._step(batches[i % len(batches)])
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        opt.step()
        return float(losses["loss"].detach())

    for i in range(warmup):
        step(i)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    t0 = time.perf_counter()
    for i in range(steps):
        loss = step(i)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    seconds = time.perf_counter() - t0
    ms = 1000.0 * seconds / steps
    return {
        "model": name,
        "model_kwargs": module.model.config(),
        "parameters": sum(p.numel() for p in module.model.parameters()),
        "steps_timed": steps,
        "ms_per_step": ms,
        "seconds_timed": seconds,
        "projected_1000_steps_s": ms,  # ms per step × 1000 steps / 1000 ms per s
        "final_loss": loss,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="semcorr bench train-speed", description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", nargs="+", default=["semcorr", "taxpose"], help="registry names")
    parser.add_argument("--model-kwargs", type=json.loads, default={}, help='JSON per model, e.g. \'{"semcorr": {"emb_dim": 256}}\'')
    parser.add_argument("--feature-dim", type=int, default=384)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--num-points", type=int, default=512)
    parser.add_argument("--steps", type=int, default=20, help="timed steps (1000 = actual time for 1000 steps)")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--device", default=None, help="cpu, cuda, cuda:1 ... (default: cuda if available)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--target-s", type=float, default=180.0, help="target time for 1000 steps, seconds")
    parser.add_argument("--out", default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    if args.steps <= 0 or args.warmup < 0:
        parser.error("--steps must be > 0 and --warmup >= 0")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))

    from rich.console import Console
    from rich.table import Table

    results = []
    for name in args.models:
        results.append(time_model(name, args.model_kwargs.get(name, {}), args.feature_dim, args.batch_size,
                                  args.num_points, args.steps, args.warmup, device))
    machine = {
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "torch": torch.__version__,
    }
    table = Table(title=f"training speed: batch {args.batch_size}, {args.num_points} points/object, C={args.feature_dim}, {device}")
    for col in ("model", "params", "ms/step", "timed steps", "1000 steps (s)", f"≤ {args.target_s:.0f} s"):
        table.add_column(col, justify="right")
    for r in results:
        actual = r["steps_timed"] >= 1000
        t1000 = r["seconds_timed"] * 1000 / r["steps_timed"]
        r["meets_target"] = t1000 <= args.target_s
        table.add_row(r["model"], f"{r['parameters']:,}", f"{r['ms_per_step']:.1f}", str(r["steps_timed"]),
                      f"{t1000:.0f}{'' if actual else ' (projected)'}", "yes" if r["meets_target"] else "no")
    Console().print(table)
    Console().print(f"machine: {machine}")
    report = {"settings": {k: v for k, v in vars(args).items() if k != "out"}, "machine": machine, "results": results}
    if args.out:
        atomic_write_text(args.out, json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
