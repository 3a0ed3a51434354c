"""Can a cross-pose model fit one pair? Each model is trained on a single synthetic pair and measured on it:
prints a table and writes JSON to --out.

    python benchmarks/fit_one_pair.py --models semcorr semcorr_vn --steps 300 --out /tmp/fit_one_pair.json

The pair (geometry only, no perception in the loop): A, a mug-like cylinder (radius 4 cm, 10 cm tall) with a
handle-like arc on one side; B, a rack-like pole (30 cm) with a peg; the goal a fixed random rigid transform
of A (``--bottom``: A gets a bottom disc, see :func:`synthetic_pair`). Two ways of feeding it, one row each per model (``--sampling``):

- ``fixed``: the same ``--num-points`` points per object at every step (memorising one input);
- ``resampled``: every step draws ``--num-points`` of ``--pool`` points on the same surfaces, as the
  bench's training does with a demonstration's cloud; it is measured on ``--eval-draws`` draws it was not
  trained on. A model whose per-point descriptors depend on which points were drawn fits ``fixed`` and
  misses ``resampled``.

Each model is trained with the real training step (:class:`semcorr.model.module.CrossPoseModule`: its
input normalisation and the paper's losses, Adam at ``--lr``), from seed ``--seed``, with the bench's CPU
profile of model arguments unless ``--model-kwargs`` gives others. Errors: rotation (geodesic, degrees)
and A's centroid at the goal (mm), medians over the evaluation draws. For ``semcorr_vn`` with one invariant
frame per object, also the frame's spread: the median angle between A's frame in one evaluation draw and
in the others (the frames of a fixed input are identical).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from typing import Any

import torch

from semcorr.paths import atomic_write_text


def synthetic_pair(n: int, generator: torch.Generator, bottom: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """(A (n, 3), B (n, 3)) points on the mug-like and rack-like surfaces, metres, z up; A stands beside B.

    The open cylinder with its handle centred at mid-height is symmetric under a half-turn about the
    handle's direction, so no rotation-equivariant frame of A can be fixed by its shape (an equivariant
    function of a symmetric input is symmetric: the frame of a draw and of its half-turned twin are equally
    likely). ``bottom``: a fifth of A's wall points move onto a bottom disc at z = 0 instead, which breaks
    that symmetry, as a real mug's bottom does."""
    t = torch.rand(n, generator=generator) * 2 * math.pi
    z = torch.rand(n, generator=generator) * 0.1
    a = torch.stack([0.04 * t.cos(), 0.04 * t.sin(), z], dim=-1)
    k = n // 5  # the handle: an arc outside the wall
    h = torch.rand(k, generator=generator) * math.pi
    a[:k] = torch.stack([0.04 + 0.02 * h.sin(), torch.zeros(k), 0.05 + 0.03 * h.cos()], dim=-1)
    b = torch.stack([torch.randn(n, generator=generator) * 0.005, torch.randn(n, generator=generator) * 0.005,
                     torch.rand(n, generator=generator) * 0.3], dim=-1)
    k = n // 4  # the peg, 45° up from the pole at 20 cm
    s = torch.rand(k, generator=generator) * 0.1
    b[:k] = torch.stack([s * 0.7, torch.zeros(k), 0.2 + s * 0.7], dim=-1)
    if bottom:  # the last fifth of A: a disc, uniform in area, from a generator of its own (B, the rest of A
        k = n // 5  # and whatever the caller draws next stay the same)
        disc = torch.Generator().manual_seed(generator.initial_seed() + 1)
        r = 0.04 * torch.rand(k, generator=disc).sqrt()
        phi = torch.rand(k, generator=disc) * 2 * math.pi
        a[n - k:] = torch.stack([r * phi.cos(), r * phi.sin(), torch.zeros(k)], dim=-1)
    return a + torch.tensor([0.3, 0.1, 0.0]), b


def fit(name: str, model_kwargs: dict[str, Any], sampling: str, args: argparse.Namespace) -> dict[str, Any]:
    from semcorr.geometry import random_se3
    from semcorr.model.module import CrossPoseModule

    torch.manual_seed(args.seed)
    g = torch.Generator().manual_seed(args.seed)
    pool_a, pool_b = synthetic_pair(args.pool, g, bottom=args.bottom)
    T_goal = random_se3(1, generator=g)[0]
    B, N = args.batch_size, args.num_points
    fixed = (torch.randint(0, args.pool, (N,), generator=g), torch.randint(0, args.pool, (N,), generator=g))

    def batch(draw: bool, size: int) -> dict[str, torch.Tensor]:
        if draw:
            ia, ib = (torch.randint(0, args.pool, (size, N), generator=g) for _ in range(2))
        else:
            ia, ib = (rows.expand(size, N) for rows in fixed)
        return {"points_a": pool_a[ia], "points_b": pool_b[ib], "feats_a": torch.zeros(size, N, 0),
                "feats_b": torch.zeros(size, N, 0), "T_goal_from_start": T_goal.expand(size, 4, 4).clone(),
                "up": torch.tensor([0.0, 0.0, 1.0]).expand(size, 3).clone()}

    module = CrossPoseModule(model=name, model_kwargs=model_kwargs, lr=args.lr, up_axis=[0.0, 0.0, 1.0])
    opt = torch.optim.Adam(module.model.parameters(), lr=args.lr)
    module.train()
    start = time.perf_counter()
    losses = []
    for _ in range(args.steps):
        loss = module._step(batch(sampling == "resampled", B))[0]["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    seconds = time.perf_counter() - start
    module.eval()
    with torch.no_grad():
        test = batch(sampling == "resampled", args.eval_draws)
        _, T_pred, T_gt = module._step(test)
        rot, trans_mm = module.pose_errors(T_pred, T_gt, test["points_a"])
        spread = frame_spread_deg(module, test)
    tail = losses[-max(1, args.steps // 10):]
    return {"model": name, "sampling": sampling, "model_kwargs": model_kwargs,
            "parameters": sum(p.numel() for p in module.model.parameters()),
            "final_loss": sum(tail) / len(tail), "rot_err_deg_median": float(rot.median()),
            "trans_err_mm_median": float(trans_mm.median()), "frame_spread_deg": spread, "seconds": seconds}


def frame_spread_deg(module, batch: dict[str, torch.Tensor]) -> float | None:
    """For a ``semcorr_vn`` model with one invariant frame per object: the median angle (degrees) between A's
    frame in the first evaluation draw and in each other one (0 = the frame ignores the draw, as the
    equivariance argument needs nothing else; the pair does not move). None for other models."""
    from semcorr_plugins.models.vn_layers import VNObjectFrameInvariant

    invariant = getattr(getattr(module.model, "embed_a", None), "invariant", None)
    if not isinstance(invariant, VNObjectFrameInvariant) or batch["points_a"].shape[0] < 2:
        return None
    size = batch["points_a"].shape[0]
    pa, _, _ = module._normalise(batch["points_a"], batch["points_b"], module._up(batch["up"], size))
    embedding, _ = module.model.embed(pa, batch["feats_a"], "a")
    z = invariant.frame(embedding.vectors)[:, 0]  # (draws, 3, 3), rows the axes
    R = z[:1].transpose(-1, -2) @ z[1:]
    cos = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1.0, 1.0)
    return float(torch.rad2deg(torch.arccos(cos)).median())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", nargs="+", default=["semcorr", "semcorr_vn"], help="registry names")
    parser.add_argument("--sampling", nargs="+", choices=["fixed", "resampled"], default=["fixed", "resampled"])
    parser.add_argument("--model-kwargs", type=json.loads, default=None,
                        help="JSON per model (default: the bench's CPU profile)")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--num-points", type=int, default=256)
    parser.add_argument("--pool", type=int, default=2000, help="points per surface to draw from (resampled)")
    parser.add_argument("--eval-draws", type=int, default=16)
    parser.add_argument("--bottom", action="store_true",
                        help="close the mug-like cylinder with a bottom disc (breaks its half-turn symmetry, so an "
                             "equivariant frame can be fixed by the shape; default: the open cylinder)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--out", default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    if min(args.steps, args.batch_size, args.num_points, args.eval_draws) < 1 or args.pool < args.num_points:
        parser.error("--steps, --batch-size, --num-points, --eval-draws must be >= 1 and --pool >= --num-points")
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.model_kwargs is None:
        from semcorr.bench.methods import Profile

        args.model_kwargs = Profile().model_kwargs

    from rich.console import Console
    from rich.table import Table

    results = [fit(name, dict(args.model_kwargs.get(name, {})), sampling, args)
               for name in args.models for sampling in args.sampling]
    table = Table(title=f"one pair, {args.steps} steps, batch {args.batch_size} × {args.num_points} points, lr {args.lr:g}")
    for col in ("model", "params", "sampling", "final loss", "rot err (°)", "trans err (mm)", "frame spread (°)", "train s"):
        table.add_column(col, justify="right")
    for r in results:
        table.add_row(r["model"], f"{r['parameters']:,}", r["sampling"], f"{r['final_loss']:.2f}",
                      f"{r['rot_err_deg_median']:.1f}", f"{r['trans_err_mm_median']:.1f}",
                      "–" if r["frame_spread_deg"] is None else f"{r['frame_spread_deg']:.1f}", f"{r['seconds']:.0f}")
    console = Console(width=max(120, Console().width))  # every column whole, also in a log
    console.print(table)
    machine = {"cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
               "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
               "processor": platform.processor() or platform.machine(), "torch": torch.__version__}
    console.print(f"machine: {machine}")
    if args.out:
        settings = {k: v for k, v in vars(args).items() if k != "out"}
        atomic_write_text(args.out, json.dumps({"settings": settings, "machine": machine, "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
