"""Other CPU stacks on this machine: environment variables under which numpy, PyTorch (ATen,
oneDNN, MKL) and OpenMP take the code paths of an older instruction set or another thread
count, so that a test can see how far another machine's last bits move a pinned number.

Each knob is the library's own documented switch:
- numpy: NPY_DISABLE_CPU_FEATURES (its dispatched AVX-512 / AVX2 loops, e.g. the SIMD sin, exp
  and arccos, are the ones that differ between an AVX-512 and an AVX2 machine; numpy ignores
  a target the CPU lacks, with an ImportWarning);
- PyTorch: ATEN_CPU_CAPABILITY (avx512 / avx2 / default kernels), ONEDNN_MAX_CPU_ISA (its
  convolutions), MKL_ENABLE_INSTRUCTIONS (its BLAS);
- OMP_NUM_THREADS (the order of parallel reductions).
A feature the CPU lacks is ignored by each library, so on an AVX2 machine "no-avx512" is the
native stack. Mitsuba's LLVM JIT and Embree pick their instruction set from the CPU with no such
switch: rendered bytes are pinned per stack instead (tests/pinned_output.py).
"""

from __future__ import annotations

import os

# numpy 2's dispatch targets (only these can be disabled): AVX-512 and AVX2 (x86-64-v4, -v3)
AVX512 = "X86_V4 AVX512_ICL AVX512_SPR"
AVX2 = "X86_V3"

EMULATED = {
    "no-avx512": {"NPY_DISABLE_CPU_FEATURES": AVX512, "ATEN_CPU_CAPABILITY": "avx2",
                  "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"},
    "no-avx2": {"NPY_DISABLE_CPU_FEATURES": f"{AVX2} {AVX512}", "ATEN_CPU_CAPABILITY": "default",
                "ONEDNN_MAX_CPU_ISA": "SSE41", "MKL_ENABLE_INSTRUCTIONS": "SSE4_2"},
    "1-thread": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"},
}
KNOBS = sorted({k for env in EMULATED.values() for k in env})


def environment(stack: str | None) -> dict[str, str]:
    """os.environ for a child process on `stack` (None: this machine's own), with every knob
    that the caller's environment may have set cleared first."""
    env = {k: v for k, v in os.environ.items() if k not in KNOBS}
    env.update(EMULATED[stack] if stack else {})
    return env


def emulated() -> dict[str, str]:
    """The knobs of EMULATED set in this process's environment (empty on the native stack)."""
    return {k: os.environ[k] for k in KNOBS if os.environ.get(k)}
