"""The fusion's mesher against scikit-image's marching cubes: F-score and time on one TSDF.

    PYTHONPATH=.:SKIMAGE_DIR python benchmarks/fuse_mesher.py SEQ [--voxel-mm 1 0.5] [--noise 0 0.01]

SEQ is a rendered sequence (its mesh.ply is the reference). For each voxel size and depth noise
(each pixel's depth times 1 + noise * N(0, 1), seed 0), the TSDF is integrated once
(train.fuse.integrate, as `endosim fuse` does) and meshed twice: by train.fuse.surface_nets and
by skimage.measure.marching_cubes (level 0, only the cubes whose eight corners are observed,
as surface nets meshes only observed edges); both meshes are scored by train.fuse.score. scikit-image is not a
dependency of endosim: put it on PYTHONPATH (docs/reconstruction.md, "Which mesher").
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from endosim import format as fmt
from endosim.channels import Camera
from train.fuse import integrate, score, surface_nets


def observed_cubes(weight: np.ndarray) -> np.ndarray:
    """(nx, ny, nz) bool: the grid cubes whose eight corners all have weight, each at its
    highest corner, where marching_cubes reads a cube's mask (measured with scikit-image 0.26:
    mask[i, j, k] alone meshes the cube from (i-1, j-1, k-1) to (i, j, k)). Masking on the voxel alone would let a
    cube from an observed voxel behind the wall (negative) to an unobserved one (its initial +1)
    make a spurious surface; surface nets likewise meshes only edges with both ends observed."""
    v = weight > 0
    cubes = np.ones(tuple(s - 1 for s in v.shape), bool)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                cubes &= v[dx:v.shape[0] - 1 + dx, dy:v.shape[1] - 1 + dy, dz:v.shape[2] - 1 + dz]
    out = np.zeros(v.shape, bool)
    out[1:, 1:, 1:] = cubes
    return out


def marching_cubes_mesh(tsdf, weight, origin, voxel):
    from skimage.measure import marching_cubes
    verts, faces, _, _ = marching_cubes(tsdf, level=0.0, spacing=(voxel,) * 3, mask=observed_cubes(weight))
    return origin + verts, faces


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("seq")
    ap.add_argument("--voxel-mm", type=float, nargs="+", default=[1.0, 0.5])
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.01])
    a = ap.parse_args()
    seq = fmt.read_sequence(a.seq)
    frames = list(range(len(seq)))
    print("| voxel mm | depth noise | mesher | mesh s | vertices | triangles | F@1 | F@2 | F@5 | "
          "accuracy median mm | completeness median mm |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for noise in a.noise:
        rng = np.random.default_rng(0)
        depths = [seq.depth(i) * (1 + noise * rng.standard_normal(seq.depth(i).shape)).astype(np.float32)
                  for i in frames]
        for voxel in a.voxel_mm:
            tsdf, weight, origin = integrate(depths, seq.poses, Camera.of(seq), voxel, 3 * voxel)
            for name, mesher in (("surface nets", surface_nets), ("marching cubes", marching_cubes_mesh)):
                best = float("inf")
                for _ in range(3):                      # the best of three: the machine is shared
                    t0 = time.perf_counter()
                    v, f = mesher(tsdf, weight, origin, voxel)
                    best = min(best, time.perf_counter() - t0)
                s, _ = score(v, f, seq.mesh_path, seq, frames)
                fs = s["fscore"]
                print(f"| {voxel:g} | {noise:g} | {name} | {best:.2f} | {len(v)} | {len(f)} | "
                      f"{fs['1mm']['f']:.4f} | {fs['2mm']['f']:.4f} | {fs['5mm']['f']:.4f} | "
                      f"{s['accuracy_median_mm']:.3f} | {s['completeness_median_mm']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
