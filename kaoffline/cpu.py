"""Which CPU this is, and whether it multiplies bf16 in hardware.

A speed figure or a run's numerics means little without the CPU it came from: `ka info`, the
benchmarks and CI name it with `describe()`. No torch here, so the command line stays fast.

Native bf16 needs AMX or AVX512-BF16 in /proc/cpuinfo, and oneDNN allowed to use them:
`ONEDNN_MAX_CPU_ISA` below AVX512_CORE_BF16 (e.g. `AVX2`) makes an AMX Xeon take oneDNN's AVX2 code,
which has no bf16 inner product. `KAOFFLINE_BF16=software` asks for the software path anywhere
(the tests use it to run, on any CPU, the path an AVX2 machine takes).
"""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path

# the flags that decide the learner's arithmetic and speed, in the order `describe` prints them
FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")
BF16_ENV = "KAOFFLINE_BF16"
# oneDNN ISA caps that still include a native bf16 dot product (oneDNN's dnnl_cpu_isa_t names)
_ONEDNN_BF16_ISAS = (
    "AVX512_CORE_BF16",
    "AVX512_CORE_FP16",
    "AVX512_CORE_AMX",
    "AVX512_CORE_AMX_FP16",
    "AVX10_1_512",
    "AVX10_1_512_AMX",
    "AVX10_1_512_AMX_FP16",
    "AVX10_2_512",
    "AVX10_2_512_AMX_2",
    "ALL",
    "DEFAULT",
)


@cache
def _cpuinfo() -> tuple[str, frozenset[str]]:
    """(model name, flags) of the first processor in /proc/cpuinfo; ("unknown", {}) without one."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return "unknown", frozenset()
    model, flags = "unknown", frozenset()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and model == "unknown":
            model = " ".join(value.split())
        elif key == "flags" and not flags:
            flags = frozenset(value.split())
        if model != "unknown" and flags:
            break
    return model, flags


def cpu_model() -> str:
    return _cpuinfo()[0]


def cpu_flags() -> dict[str, bool]:
    """The FLAGS this CPU has."""
    flags = _cpuinfo()[1]
    return {f: f in flags for f in FLAGS}


def bf16_hardware() -> bool:
    """The CPU has a bf16 dot product (AMX or AVX512-BF16)."""
    flags = cpu_flags()
    return flags["amx_bf16"] or flags["avx512_bf16"]


def native_bf16() -> bool:
    """`--precision bf16` runs on the CPU's bf16 units here: the hardware has them, oneDNN may use
    them (ONEDNN_MAX_CPU_ISA) and KAOFFLINE_BF16 does not ask for the software path. Elsewhere bf16
    is the same arithmetic in fp32 software (`kaoffline.rl.backprop`)."""
    if os.environ.get(BF16_ENV, "").strip().lower() == "software":
        return False
    isa = os.environ.get("ONEDNN_MAX_CPU_ISA", "").strip().upper()
    return bf16_hardware() and (not isa or isa in _ONEDNN_BF16_ISAS)


def bf16_path() -> str:
    """'native' or 'software': how `--precision bf16` multiplies on this machine."""
    return "native" if native_bf16() else "software"


def describe(precision: str | None = None) -> str:
    """One line: the CPU model, its FLAGS, and the precision with the bf16 path it takes, e.g.
    `AMD EPYC; avx2 yes, avx512f no, avx512_bf16 no, amx_bf16 no; precision bf16 (software)`.
    Without a precision: what `--precision auto` resolves to here, and how bf16 runs."""
    flags = ", ".join(f"{f} {'yes' if have else 'no'}" for f, have in cpu_flags().items())
    if precision is None:
        auto = "bf16" if native_bf16() else "fp32"
        return f"{cpu_model()}; {flags}; precision auto = {auto}, bf16 = {bf16_path()}"
    return f"{cpu_model()}; {flags}; precision {precision}" + (f" ({bf16_path()})" if precision == "bf16" else "")
