"""kaoffline.cpu: the CPU named from /proc/cpuinfo, and when bf16 counts as native."""

from pathlib import Path

import pytest

from kaoffline import cpu


def first(key: str) -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        k, _, v = line.partition(":")
        if k.strip() == key:
            return v.strip()
    raise AssertionError(f"no {key} in /proc/cpuinfo")


def test_describe_names_the_model_and_flags_of_proc_cpuinfo():
    flags = set(first("flags").split())
    line = cpu.describe("bf16")
    assert line.startswith(" ".join(first("model name").split()) + "; ")
    for flag in ("avx2", "avx512f", "avx512_bf16", "amx_bf16"):
        assert f"{flag} {'yes' if flag in flags else 'no'}" in line
    path = "native" if ({"avx512_bf16", "amx_bf16"} & flags) else "software"
    assert line.endswith(f"precision bf16 ({cpu.bf16_path()})")
    assert cpu.describe("fp32").endswith("precision fp32")
    assert cpu.bf16_hardware() == (path == "native")


@pytest.mark.parametrize(
    "env, value",
    [("KAOFFLINE_BF16", "software"), ("ONEDNN_MAX_CPU_ISA", "AVX2"), ("ONEDNN_MAX_CPU_ISA", "avx512_core")],
)
def test_software_bf16_when_asked_or_when_onednn_is_capped_below_bf16(monkeypatch, env, value):
    monkeypatch.setenv(env, value)
    assert not cpu.native_bf16() and cpu.bf16_path() == "software"


@pytest.mark.parametrize("isa", ["", "AVX512_CORE_AMX", "avx512_core_bf16", "ALL"])
def test_native_bf16_is_the_hardware_when_onednn_may_use_it(monkeypatch, isa):
    monkeypatch.delenv("KAOFFLINE_BF16", raising=False)
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", isa)
    assert cpu.native_bf16() == cpu.bf16_hardware()
