"""The reference's Adam (baselines `common/mpi_adam.py`) on torch's fused Adam kernel, without
`torch.optim` around it.

Why not `torch.optim.Adam` itself: building one imports `torch._dynamo` (`add_param_group` is
wrapped in `torch._disable_dynamo`), about a second of every `ka train policy` process's start,
and its `step()` machinery costs about as much as the kernel. The state and `state_dict()` are
those of `torch.optim.Adam(fused=True)`, so a checkpoint written by either reads into the other.
"""

from __future__ import annotations

import math

import torch


def reference_eps(eps: float, beta2: float, step: int) -> float:
    """The epsilon that makes torch's Adam the reference's MpiAdam (baselines `common/mpi_adam.py`):
    MpiAdam steps theta -= lr sqrt(1 - b2^t) / (1 - b1^t) * m / (sqrt(v) + eps), i.e. eps is added
    to the uncorrected sqrt(v); torch adds it to sqrt(v / (1 - b2^t)). Equal for eps / sqrt(1 - b2^t)."""
    return eps / math.sqrt(1.0 - beta2**step)


class ReferenceAdam:
    """Adam over `params` as MpiAdam steps it (`reference_eps`), one fused kernel a step."""

    def __init__(self, params, lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.params = list(params)
        self.lr, self.betas, self.eps = lr, betas, eps
        # torch's fused Adam keeps each step count as a float32 scalar tensor
        self.steps = [torch.zeros((), dtype=torch.float32) for _ in self.params]
        self.exp_avg = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]

    @torch.no_grad()
    def step(self) -> None:
        """One step on the parameters' `.grad` (what `torch.optim.Adam(fused=True).step()` runs)."""
        torch._foreach_add_(self.steps, 1)
        beta1, beta2 = self.betas
        torch._fused_adam_(
            self.params,
            [p.grad for p in self.params],
            self.exp_avg,
            self.exp_avg_sq,
            [],
            self.steps,
            amsgrad=False,
            lr=self.lr,
            beta1=beta1,
            beta2=beta2,
            weight_decay=0.0,
            eps=reference_eps(self.eps, beta2, int(self.steps[0])),
            maximize=False,
        )

    def state_dict(self) -> dict:
        """`torch.optim.Adam(fused=True).state_dict()`'s layout (empty state before the first step)."""
        state = (
            {}
            if int(self.steps[0]) == 0
            else {
                i: {"step": s, "exp_avg": m, "exp_avg_sq": v}
                for i, (s, m, v) in enumerate(zip(self.steps, self.exp_avg, self.exp_avg_sq))
            }
        )
        group = {
            "lr": self.lr,
            "betas": self.betas,
            "eps": self.eps,
            "weight_decay": 0,
            "amsgrad": False,
            "maximize": False,
            "foreach": None,
            "capturable": False,
            "differentiable": False,
            "fused": True,
            "decoupled_weight_decay": False,
            "params": list(range(len(self.params))),
        }
        return {"state": state, "param_groups": [group]}

    def load_state_dict(self, state_dict: dict) -> None:
        """Read a `state_dict()` (this class's or torch's Adam's); ValueError names what does not fit."""
        state = state_dict["state"]
        if not state:
            for t in (*self.steps, *self.exp_avg, *self.exp_avg_sq):
                t.zero_()
            return
        if sorted(state) != list(range(len(self.params))):
            raise ValueError(f"Adam state for parameters {sorted(state)}, expected 0..{len(self.params) - 1}")
        for i, p in enumerate(self.params):
            s = state[i]
            if s["exp_avg"].shape != p.shape or s["exp_avg_sq"].shape != p.shape:
                raise ValueError(
                    f"Adam state {i} has shape {tuple(s['exp_avg'].shape)}, the parameter {tuple(p.shape)}"
                )
            self.steps[i] = torch.as_tensor(s["step"], dtype=torch.float32).clone().reshape(())
            self.exp_avg[i] = s["exp_avg"].to(p.dtype).clone()
            self.exp_avg_sq[i] = s["exp_avg_sq"].to(p.dtype).clone()
