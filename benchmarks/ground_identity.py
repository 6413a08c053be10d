"""Outdoor scan pairs: how often BUFFER-X returns the identity translation, and how much of its support is ground.

For each simulated pair this script reports:

- RTE / RRE and the norm of the estimated translation. An "identity failure" is a pose found with inliers whose
  translation is under 1 m, on a pair that is 10 m apart.
- The share of the final inliers that lie within 0.3 m of the ground.
- The road plane seen from the sensor: residual and tilt of a plane fitted to the lane ahead and behind
  (|y| < 2 m, 4 m < |x| < 20 m), and the change of that tilt between the two scans.

`--real` adds the same plane figures for the real KITTI scans in `../shared/data/kitti00_seq`. Seeds are tuning
seeds only (0-999, checked): this is a diagnosis on which a simulator decision was taken,
not a reported benchmark.

    .venv/bin/python benchmarks/ground_identity.py --presets kitti-like,wod-like --seed 777 --pairs 8 --real
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from bufferx_o3d.pipeline import BufferX
from bufferx_o3d.seeds import check_seeds
from bufferx_o3d.sim import generate_pairs
from bufferx_o3d.transforms import rotation_error, translation_error

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "kitti00_seq"


def lane_plane(points: np.ndarray) -> tuple[float, np.ndarray]:
    """Residual std (m) and unit normal of a plane fitted to the lane around the sensor (trimmed least squares)."""
    ax = np.abs(points[:, 0])
    q = points[(ax > 4) & (ax < 20) & (np.abs(points[:, 1]) < 2.0)]
    if len(q) < 50:
        return float("nan"), np.array([0.0, 0.0, 1.0])
    g = q[np.abs(q[:, 2] - np.percentile(q[:, 2], 10)) < 0.12]
    for _ in range(3):
        A = np.c_[g[:, :2], np.ones(len(g))]
        coef, *_ = np.linalg.lstsq(A, g[:, 2], rcond=None)
        res = g[:, 2] - A @ coef
        keep = np.abs(res) < 3 * max(res.std(), 0.005)
        g, res = g[keep], res[keep]
    n = np.array([-coef[0], -coef[1], 1.0])
    return float(res.std()), n / np.linalg.norm(n)


def plane_figures(source: np.ndarray, target: np.ndarray) -> dict:
    (rs, ns), (rt, nt) = lane_plane(source), lane_plane(target)
    return {
        "lane_residual_cm": round(50 * (rs + rt), 2),
        "lane_tilt_deg": round(float(np.degrees(np.arccos(np.clip((ns[2] + nt[2]) / 2, -1, 1)))), 2),
        "tilt_change_deg": round(float(np.degrees(np.arccos(np.clip(ns @ nt, -1, 1)))), 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="kitti-like,wod-like")
    ap.add_argument("--seed", type=int, default=777, help="a tuning seed (0-999)")
    ap.add_argument("--pairs", type=int, default=8)
    ap.add_argument("--weights", default=None, help="checkpoint file or bundled name (default: the bundled weights)")
    ap.add_argument("--real", action="store_true", help="add the plane figures of the real KITTI scans")
    ap.add_argument("--out", type=Path, default=None, help="append one JSON line per pair here")
    args = ap.parse_args()
    check_seeds([args.seed], "tuning", "ground_identity.py --seed")
    torch.set_num_threads(1)
    model = BufferX(weights=args.weights)
    rows = []
    for preset in args.presets.split(","):
        for i, p in enumerate(generate_pairs(preset, args.pairs, seed=args.seed)):
            r = model.register(p.source, p.target)
            E = r.transformation
            ground = np.percentile(p.source[:, 2], 5) + 0.3
            rte, rre = translation_error(E, p.T_gt), rotation_error(E, p.T_gt)
            rec = {
                "preset": preset,
                "seed": args.seed,
                "pair": i,
                "gt_translation_m": round(float(np.linalg.norm(p.T_gt[:3, 3])), 3),
                "rte": round(rte, 3),
                "rre": round(rre, 3),
                "ok": bool(rte < p.criteria["rte"] and rre < p.criteria["rre"]),
                "estimated_translation_m": round(float(np.linalg.norm(E[:3, 3])), 3),
                "inliers": r.num_inliers,
                "ground_inlier_share": round(
                    float((r.source_inliers[:, 2] < ground).mean()) if r.num_inliers else 0.0, 3
                ),
                **plane_figures(p.source, p.target),
            }
            rec["identity_failure"] = bool(not rec["ok"] and r.num_inliers > 0 and rec["estimated_translation_m"] < 1.0)
            rows.append(rec)
            print(json.dumps(rec), flush=True)
    if args.real:
        from bufferx_o3d.io import read_point_cloud

        scans = [np.asarray(read_point_cloud(REAL / f"scan_{k:06d}.ply"), dtype=np.float64) for k in range(6)]
        for k in (1, 3, 5):
            rec = {"preset": "real kitti00", "pair": f"{k}->0", **plane_figures(scans[k], scans[0])}
            rows.append(rec)
            print(json.dumps(rec), flush=True)
    if args.out is not None:
        with open(args.out, "a") as f:
            f.writelines(json.dumps(r) + "\n" for r in rows)
    sim = [r for r in rows if "ok" in r]
    print(
        f"\n{sum(r['ok'] for r in sim)}/{len(sim)} registered; identity failures "
        f"{sum(r['identity_failure'] for r in sim)}; lane residual "
        f"{np.nanmedian([r['lane_residual_cm'] for r in sim]):.2f} cm, tilt change "
        f"{np.nanmedian([r['tilt_change_deg'] for r in sim]):.3f} deg (medians)"
    )


if __name__ == "__main__":
    main()
