"""Flush fp32 subnormals to zero around torch's hot loops.

Values in the subnormal range (< 1.2e-38) make each x86 operation that touches one far slower.
In DDPG+HER they are Adam's first moments of weights whose gradient is exactly zero (dead ReLU
units): m decays by beta1 = 0.9 a step and crosses 1e-38 after ~800 steps (0.9^800), so a
share of them turn subnormal within the first epochs (measured: docs/performance.md). Scoped,
not global: MuJoCo and numpy in the same thread keep IEEE arithmetic (and so the same episodes).
"""

from __future__ import annotations

from contextlib import contextmanager

import torch


@contextmanager
def flushed_subnormals():
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)
