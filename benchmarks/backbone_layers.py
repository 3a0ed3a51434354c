"""Which layer/facet of a backbone gives the best cross-instance part correspondences, and how fast is it?

Keypoint transfer on (a) hand-annotated face crops (:func:`semcorr.testing.backbones.keypoint_images`:
astronaut and Grace Hopper with eyes/nose/mouth corners/chin, the cat "chelsea" with eyes/nose) and
(b) six procedural mugs of different shapes and colours rendered with pybullet from different viewpoints,
whose keypoints (rim, base, body, handle) are projected from 3D, occluded ones dropped. For every ordered
pair of different images of one group and every keypoint both show, the descriptor of the source
keypoint's cell is matched (cosine nearest neighbour) over the target grid; a transfer is correct when
the matched cell centre lies within ``--pck`` × image side of the target keypoint (22 px at 224², 0.1).
Then CPU time per image of each backbone (best of ``--repeats``, robust to a shared machine).

    OMP_NUM_THREADS=2 python benchmarks/backbone_layers.py --out /tmp/backbone_layers.json

Writes JSON (``--out``) and prints tables. Used to pick ``DinoV2ViTS14``'s default layer/facet.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import statistics
import time

import torch

from semcorr.paths import atomic_write_text
from semcorr.registry import create_backbone
from semcorr.testing.backbones import KeypointImage, image_tensor, keypoint_images, transfer_keypoints

FACETS = ("key", "query", "value", "token")

#: (outer radius, height, handle major radius, handle minor radius, handle centre height) in metres,
#: RGB colour, camera yaw / pitch (degrees) and distance (m) of the six rendered mugs
MUGS = [
    ((0.040, 0.090, 0.025, 0.006, 0.050), (0.80, 0.20, 0.20), 0, 25, 0.30),
    ((0.035, 0.110, 0.030, 0.005, 0.060), (0.20, 0.40, 0.80), -15, 30, 0.33),
    ((0.048, 0.075, 0.022, 0.008, 0.040), (0.90, 0.80, 0.30), 15, 20, 0.32),
    ((0.038, 0.095, 0.028, 0.007, 0.045), (0.25, 0.65, 0.30), -8, 35, 0.29),
    ((0.044, 0.085, 0.024, 0.005, 0.052), (0.92, 0.92, 0.90), 10, 28, 0.34),
    ((0.036, 0.100, 0.026, 0.009, 0.055), (0.45, 0.20, 0.50), -20, 22, 0.31),
]


def render_mugs(size: int) -> list[KeypointImage]:
    """Six procedural mugs (trimesh + manifold booleans) rendered by pybullet's TinyRenderer at
    ``size × size``, handle to the right, with projected visible keypoints ((row, col) pixels)."""
    import tempfile

    import numpy as np
    import pybullet as pb
    import pybullet_data
    import trimesh

    near, far, diag = 0.01, 5.0, 0.5 ** 0.5
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for index, ((R, H, hR, hr, hz), colour, yaw, pitch, dist) in enumerate(MUGS):
            outer = trimesh.creation.cylinder(radius=R, height=H, sections=48)
            outer.apply_translation([0, 0, H / 2])
            inner = trimesh.creation.cylinder(radius=R - 0.005, height=H, sections=48)
            inner.apply_translation([0, 0, H / 2 + 0.005])
            to_xz = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
            handle = trimesh.creation.torus(hR, hr, major_sections=32, minor_sections=12, transform=to_xz)
            handle.apply_translation([R, 0, hz])
            body = trimesh.boolean.union([outer, handle], engine="manifold")
            mesh = trimesh.boolean.difference([body, inner], engine="manifold")
            path = f"{tmp}/mug{index}.obj"
            mesh.export(path)
            client = pb.connect(pb.DIRECT)
            try:
                pb.setAdditionalSearchPath(pybullet_data.getDataPath())
                plane = pb.loadURDF("plane.urdf", physicsClientId=client)
                on = {"physicsClientId": client}
                pb.changeVisualShape(plane, -1, rgbaColor=[0.8, 0.8, 0.75, 1], textureUniqueId=-1, **on)
                shape = pb.createVisualShape(pb.GEOM_MESH, fileName=path, rgbaColor=[*colour, 1], **on)
                pb.createMultiBody(0, -1, shape, **on)
                view = pb.computeViewMatrixFromYawPitchRoll([0, 0, H / 2], dist, yaw, -pitch, 0, 2, **on)
                proj = pb.computeProjectionMatrixFOV(45, 1.0, near, far, **on)
                _, _, rgb, depth, _ = pb.getCameraImage(
                    size, size, view, proj, renderer=pb.ER_TINY_RENDERER, lightDirection=[1, -2, 3], shadow=0, **on
                )
            finally:
                pb.disconnect(client)
            rgb = np.reshape(rgb, (size, size, 4))[..., :3].astype(np.uint8)
            depth = np.reshape(depth, (size, size))
            points = {  # mug frame: z up, handle towards +x, camera on the -y side
                "rim_front": (0, -R, H), "rim_back": (0, R, H), "rim_left": (-R * diag, -R * diag, H),
                "body_front": (0, -R, H / 2), "base_front": (0, -R, 0), "base_left": (-R * diag, -R * diag, 0),
                "handle_outer": (R + hR + hr, 0, hz), "handle_top": (R + hR * diag, 0, hz + hR * diag),
            }
            world = np.c_[np.array(list(points.values())), np.ones(len(points))]
            clip = world @ (np.array(proj).reshape(4, 4).T @ np.array(view).reshape(4, 4).T).T
            ndc = clip[:, :3] / clip[:, 3:4]
            rows, cols = (1 - ndc[:, 1]) / 2 * size, (ndc[:, 0] + 1) / 2 * size
            linear = lambda z: far * near / (far - (far - near) * z)  # noqa: E731 - depth buffer → metres
            seen = depth[np.clip(rows.astype(int), 0, size - 1), np.clip(cols.astype(int), 0, size - 1)]
            hidden = linear(ndc[:, 2] * 0.5 + 0.5) - linear(seen) > 0.005  # something ≥ 5 mm in front
            keypoints = {n: (float(r), float(c)) for n, r, c, h in zip(points, rows, cols, hidden) if not h}
            out.append(KeypointImage(f"mug{index}", "mug", rgb, keypoints))
    return out


def keypoint_accuracy(backbone, samples: list[KeypointImage], size: int, pck: float) -> dict:
    """{(layer, facet): {"pck": fraction correct, "pck_<group>": per category pair, "err_px", "n"}}
    over all ordered pairs of ``samples`` (``size × size`` images) that share keypoints."""
    images = image_tensor([s.image for s in samples])
    wanted = [(layer, facet) for layer in range(len(backbone.extractor.vit.blocks)) for facet in FACETS]
    with torch.no_grad():
        feats: dict = {}
        for i in range(len(samples)):  # one image at a time keeps memory small
            for key, value in backbone.forward_facets(images[i : i + 1], wanted).items():
                feats.setdefault(key, []).append(value[0])
    result = {}
    for key in wanted:
        hits: dict[str, list[bool]] = {}
        errors = []
        for a, b in itertools.permutations(range(len(samples)), 2):
            parts = [p for p in samples[a].keypoints if p in samples[b].keypoints]
            if not parts:
                continue
            predicted = transfer_keypoints(
                feats[key][a], feats[key][b], backbone, (size, size), [samples[a].keypoints[p] for p in parts]
            )
            truth = torch.tensor([samples[b].keypoints[p] for p in parts])
            err = (predicted - truth).norm(dim=1)
            ok = (err <= pck * size).tolist()
            group = "-".join(sorted({samples[a].category, samples[b].category}))
            hits.setdefault("all", []).extend(ok)
            hits.setdefault(group, []).extend(ok)
            errors += err.tolist()
        result[key] = {"pck" if g == "all" else f"pck_{g}": statistics.fmean(v) for g, v in hits.items()}
        result[key].update({"err_px": statistics.fmean(errors), **{f"n_{g}": len(v) for g, v in hits.items()}})
    return result


def time_per_image(backbone, size: int, repeats: int) -> float:
    """Best-of-``repeats`` seconds of one forward of a 1×3×size×size image (after one warm-up)."""
    x = torch.rand(1, 3, size, size, generator=torch.Generator().manual_seed(0))
    times = []
    with torch.no_grad():
        backbone(x)
        for _ in range(repeats):
            start = time.perf_counter()
            backbone(x)
            times.append(time.perf_counter() - start)
    return min(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="JSON file to write")
    parser.add_argument("--pck", type=float, default=0.1, help="correct if error ≤ pck × image side")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-timing", action="store_true")
    parser.add_argument("--skip-accuracy", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    configs = [  # (label, backbone name, kwargs, image side)
        ("dinov2_vits14 224 s14", "dinov2_vits14", {}, 224),
        ("dinov2_vits14 224 s7", "dinov2_vits14", {"stride": 7}, 224),
        ("dinov2_vits14 448 s14", "dinov2_vits14", {}, 448),
        ("dino_vits8 RANDOM 224 s8", "dino_vits8", {"pretrained": False, "stride": 8}, 224),
    ]
    report: dict = {"machine": f"{platform.machine()} {os.cpu_count()} CPUs", "load_avg": os.getloadavg(),
                    "threads": args.threads, "pck": args.pck, "accuracy": {}, "timing_s": {}}
    groups = ("human", "cat-human", "mug")
    for label, name, kwargs, size in [] if args.skip_accuracy else configs:
        backbone = create_backbone(name, **kwargs)
        samples = keypoint_images(size) + render_mugs(size)
        acc = keypoint_accuracy(backbone, samples, size, args.pck)
        report["accuracy"][label] = {f"{layer}/{facet}": v for (layer, facet), v in acc.items()}
        first = next(iter(acc.values()))
        print(f"\n{label}: PCK@{args.pck}; columns: all {first['n_all']} transfers, then "
              + ", ".join(f"{g} ({first[f'n_{g}']})" for g in groups) + "; rows = layer (0-based)")
        print("layer " + " | ".join(" ".join(f"{f[:5]:>5}" for f in FACETS) for _ in ("all", *groups)))
        for layer in range(len(backbone.extractor.vit.blocks)):
            cells = [" ".join(f"{acc[(layer, f)][k]:5.2f}" for f in FACETS)
                     for k in ("pck", *(f"pck_{g}" for g in groups))]
            print(f"{layer:>5} " + " | ".join(cells))
        best = max(acc, key=lambda k: (acc[k]["pck"], -acc[k]["err_px"]))
        print(f"best: layer {best[0]} {best[1]}: {acc[best]['pck']:.2f} (mean error {acc[best]['err_px']:.1f} px)")

    if not args.skip_timing:
        timings = [
            ("dinov2_vits14 224² s14", "dinov2_vits14", {}, 224),
            ("dinov2_vits14 448² s14", "dinov2_vits14", {}, 448),
            ("dinov2_vits14 224² s7", "dinov2_vits14", {"stride": 7}, 224),
            ("dino_vits8 random 224² s8", "dino_vits8", {"pretrained": False, "stride": 8}, 224),
            ("dino_vits8 random 224² s4", "dino_vits8", {"pretrained": False, "stride": 4}, 224),
            ("tiny_test 224²", "tiny_test", {}, 224),
        ]
        print(f"\nCPU time per image ({args.threads} threads, best of {args.repeats}):")
        for label, name, kwargs, size in timings:
            backbone = create_backbone(name, **kwargs)
            seconds = time_per_image(backbone, size, args.repeats)
            report["timing_s"][label] = seconds
            print(f"  {label:<28} {seconds:8.3f} s  grid {backbone.grid_size(size, size)}")
    atomic_write_text(args.out, json.dumps(report, indent=1))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
