"""endosim.rotations' quaternion helpers against scipy.spatial.transform.Rotation: precision,
rounding (bitwise agreement), speed at the project's sizes and import time
(docs/design.md, "Rotations and rigid transforms").

    PYTHONPATH=. OMP_NUM_THREADS=1 python benchmarks/rotation_helpers.py
"""

from __future__ import annotations

import subprocess
import sys
import timeit

import numpy as np
from scipy.spatial.transform import Rotation

from endosim.rotations import quat_to_rotation, rotation_to_quat


def scipy_r2q(R):
    return Rotation.from_matrix(R).as_quat(canonical=True)        # qx qy qz qw, qw >= 0


def scipy_q2r(q):
    return Rotation.from_quat(q).as_matrix()


def import_seconds(module: str) -> float:
    code = f"import time; t = time.perf_counter(); import {module}; print(time.perf_counter() - t)"
    best = min(float(subprocess.run([sys.executable, "-c", "import numpy; " + code], capture_output=True,
                                    text=True, check=True).stdout) for _ in range(3))
    return best


def main() -> None:
    rng = np.random.default_rng(0)
    Rs = Rotation.random(100_000, random_state=1).as_matrix()
    axes = rng.normal(size=(10_000, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    near = Rotation.from_rotvec(axes * (np.pi - rng.uniform(0, 1e-6, (10_000, 1)))).as_matrix()
    for name, R in (("random", Rs), ("within 1e-6 rad of 180 deg", near)):
        a, b = rotation_to_quat(R), scipy_r2q(R)
        d = np.minimum(np.abs(a - b).max(1), np.abs(a + b).max(1))      # q and -q are one rotation
        print(f"{name}: |q_ours - q_scipy| max {d.max():.2e}, bitwise equal {np.mean((a == b).all(1)):.1%}; "
              f"R -> q -> R error max ours {np.abs(quat_to_rotation(a) - R).max():.2e}, "
              f"scipy {np.abs(scipy_q2r(b) - R).max():.2e}")
    q = rng.normal(size=(100_000, 4))
    same = (quat_to_rotation(q) == scipy_q2r(q)).all((1, 2))
    print(f"q -> R: |ours - scipy| max {np.abs(quat_to_rotation(q) - scipy_q2r(q)).max():.2e}, "
          f"bitwise equal {same.mean():.1%}")
    for n in (1, 300, 10_000):
        R, qq = (Rs[0], q[0]) if n == 1 else (Rs[:n], q[:n])
        for label, f, x in (("R -> q ours", rotation_to_quat, R), ("R -> q scipy", scipy_r2q, R),
                            ("q -> R ours", quat_to_rotation, qq), ("q -> R scipy", scipy_q2r, qq)):
            k, total = timeit.Timer(lambda: f(x)).autorange()
            print(f"N = {n:6d}  {label:13s} {total / k * 1e6:9.1f} us")
    for module in ("scipy.spatial.transform", "endosim.format"):
        print(f"import {module} (after numpy): {import_seconds(module):.3f} s")


if __name__ == "__main__":
    main()
