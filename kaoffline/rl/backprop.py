"""The DDPG losses and their gradients written out by hand: one pass, no autograd graph.

Why: an update is ~40 small matrix products and as many elementwise ops, and autograd's
bookkeeping plus autocast's per-call weight casts cost as much as the arithmetic. Written out, the
critic runs once on 2B rows — (o, g, u) for its own loss and (o, g, pi(o, g)) for the actor's —
and bf16 weights are cast once per update (the targets once per polyak step).

Precision `bf16` runs the hidden layers' products in bf16 with fp32 accumulation, each result
rounded to bf16. The output layers (Q and the actor's pre-tanh), the TD target, the losses, the
weights and Adam stay fp32. Two paths, one arithmetic:
- native: bf16 tensors on the CPU's AMX / AVX512-BF16 units (oneDNN);
- software, on CPUs without them: fp32 tensors holding bf16 values, each product's result rounded
  to bf16. A product of two bf16 values is exact in fp32, so the two paths differ only in the
  order of the fp32 sums (`tests/rl/test_backprop.py` bounds it).
`fp32` is the same computation in fp32; `tests/rl` checks its gradients equal autograd's.
"""

from __future__ import annotations

from functools import cache

import torch
from torch import nn

from kaoffline.cpu import native_bf16
from kaoffline.rl.losses import smoothed_target_action, target_q, twin_critic_target

_threshold_backward = torch.ops.aten.threshold_backward


def _relu_grad(d: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """d where h > 0, else 0, for ReLU outputs h >= 0. In bf16 on the int16 bit patterns (the same
    order for non-negative floats), faster than the float kernel, which converts to fp32 and back."""
    if d.dtype == torch.bfloat16:
        return _threshold_backward(d.view(torch.int16), h.view(torch.int16), 0).view(torch.bfloat16)
    return _threshold_backward(d, h, 0)


# oneDNN's linear with the bias and ReLU fused in: faster than addmm + relu_ in bf16 (inductor's CPU path)
_linear_relu = torch.ops.mkldnn._linear_pointwise


@cache
def _onednn_bf16() -> bool:
    """oneDNN creates its bf16 inner product here (the probe the flags can only predict)."""
    x = torch.ones(2, 2, dtype=torch.bfloat16)
    try:
        _linear_relu(x, x, x[0], "relu", [], "")
    except RuntimeError:
        return False
    return True


def bf16_kernels() -> str:
    """How bf16 multiplies in this process: 'native' (the CPU's bf16 units) or 'software'."""
    return "native" if native_bf16() and _onednn_bf16() else "software"


def round_bf16(t: torch.Tensor) -> torch.Tensor:
    """fp32 values rounded to the nearest bf16 (ties to even), kept in fp32: the software path's
    rounding of each product's result, as the native path's bf16 output rounds it."""
    return t.to(torch.bfloat16).float()


def _exact(t: torch.Tensor) -> torch.Tensor:
    return t


class MLPWeights:
    """The weights of one `nn.Sequential` MLP in the compute arithmetic, plus the fp32 output layer:
    fp32 (the parameters themselves), bf16 copies (native), or fp32 copies holding bf16 values
    (software; `kernels` chooses, default `bf16_kernels()`). `refresh()` recasts after the
    parameters change."""

    def __init__(self, net: nn.Sequential, dtype: torch.dtype, kernels: str | None = None):
        lins = [m for m in net if isinstance(m, nn.Linear)]
        self.params = [(lin.weight, lin.bias) for lin in lins]
        self._fp32 = [t.detach() for lin in lins for t in (lin.weight, lin.bias)]
        self.kernels = "fp32" if dtype == torch.float32 else (kernels or bf16_kernels())
        if self.kernels not in ("fp32", "native", "software"):
            raise ValueError(f"kernels {self.kernels!r}: expected native or software")
        self.software = self.kernels == "software"
        # the dtype of the hidden layers' tensors; `_round` makes an fp32 result a bf16 value
        self.dtype = torch.bfloat16 if self.kernels == "native" else torch.float32
        self._round = round_bf16 if self.software else _exact
        self._bf16 = [] if self.kernels == "fp32" else [torch.empty_like(t, dtype=torch.bfloat16) for t in self._fp32]
        self._low = (
            self._fp32
            if self.kernels == "fp32"
            else self._bf16
            if not self.software
            else [torch.empty_like(t) for t in self._fp32]
        )
        self.refresh()

    def refresh(self) -> None:
        if self._bf16:
            torch._foreach_copy_(self._bf16, self._fp32)  # one call for all the casts (round to nearest even)
        if self.software:
            torch._foreach_copy_(self._low, self._bf16)  # bf16 -> fp32 is exact

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """(output layer's pre-activation, fp32; [input, h1, .., hL, hL in fp32]: each layer's input,
        the last also in fp32 for the fp32 output layer)."""
        r = self._round
        hs = [r(x.to(self.dtype))]
        for layer in range(len(self.params) - 1):
            W, b = self._low[2 * layer], self._low[2 * layer + 1]
            if self.kernels == "native":
                hs.append(_linear_relu(hs[-1], W, b, "relu", [], ""))
            else:  # relu and the rounding commute (both keep the sign): relu first, as oneDNN does
                hs.append(r(torch.addmm(b, hs[-1], W.t()).relu_()))
        hs.append(hs[-1].float())
        return torch.addmm(self._fp32[-1], hs[-1], self._fp32[-2].t()), hs

    def backward(
        self,
        d_out: torch.Tensor,
        hs: list[torch.Tensor],
        rows: slice = slice(None),
        input_cols: slice | None = None,
        input_rows: slice = slice(None),
    ) -> torch.Tensor | None:
        """Backpropagate d(loss)/d(output) (fp32) through the layers. Weight gradients, from `rows`
        only, are written to the parameters' `.grad`. Returns d(loss)/d(input)[input_rows, input_cols]
        in fp32 (None when `input_cols` is None)."""
        r = self._round
        last = len(self.params) - 1
        grads = [d_out[rows].t() @ hs[-1][rows], d_out[rows].sum(0)]
        W = self._low[2 * last]
        d = r(d_out.to(self.dtype))
        # a one-unit output (Q): an outer product, which MKL's matmul does far slower than a multiply
        d = _relu_grad(r(d * W if W.shape[0] == 1 else d @ W), hs[last])
        for layer in range(last - 1, -1, -1):
            grads += [r(d[rows].t() @ hs[layer][rows]), r(d[rows].sum(0))]
            if layer == 0:
                break
            d = _relu_grad(r(d @ self._low[2 * layer]), hs[layer])
        params = [p for layer in reversed(self.params) for p in layer]
        for p in params:
            if p.grad is None:
                p.grad = torch.empty_like(p)
        torch._foreach_copy_([p.grad for p in params], grads)  # bf16 -> fp32 in one call
        if input_cols is None:
            return None
        return r(d[input_rows] @ self._low[0][:, input_cols]).float()


def ddpg_losses_and_grads(
    actor: MLPWeights,
    critic: MLPWeights,
    actor_target: MLPWeights,
    critic_target: MLPWeights,
    x: torch.Tensor,
    x2: torch.Tensor,
    u: torch.Tensor,
    r: torch.Tensor,
    *,
    gamma: float,
    clip_return: bool,
    max_u: float,
    action_l2: float,
    loss_scale: float = 1.0,
    bc_alpha: float | None = None,
    twin: tuple[MLPWeights, MLPWeights] | None = None,
    target_noise: torch.Tensor | None = None,
    noise_clip: float = 0.5,
    actor_step: bool = True,
) -> tuple[float, float]:
    """Critic loss mean((y - Q(x, u))^2) with y = clip(r + gamma Q'(x2, pi'(x2))), actor loss
    -mean(Q(x, pi(x))) + action_l2 mean((pi / max_u)^2), both at the same parameters; their
    gradients (times `loss_scale`) land in the parameters' `.grad`. Returns the two losses.
    With `bc_alpha`, TD3+BC's actor loss: the Q term times lambda = alpha / mean|Q(x, pi(x))| (a
    constant), plus mean((pi - u)^2) / max_u^2 (`kaoffline.rl.losses.actor_loss`).

    TD3's critic (Fujimoto et al. 2018) with `twin` = (critic2, critic2_target): y from the smaller
    target critic (`losses.twin_critic_target`), critic2 trained on the same y; with `target_noise`
    (N(0, sigma) in units of max_u) at the smoothed target action (`losses.smoothed_target_action`,
    the noise clipped to `noise_clip`). `actor_step` False (TD3's delay) leaves the actor without a
    gradient and its loss NaN; the actor's term always goes through the first critic."""
    with torch.no_grad():
        B = x.shape[0]
        pre_pi2, _ = actor_target.forward(x2)
        a2 = torch.tanh(pre_pi2)  # pi'(x2) / max_u
        if target_noise is not None:
            a2 = smoothed_target_action(a2, target_noise, noise_clip, 1.0)
        z2 = torch.cat([x2, a2], dim=1)
        q2, _ = critic_target.forward(z2)
        if twin is None:
            y = target_q(r, q2[:, 0], gamma, clip_return)
        else:
            y = twin_critic_target(r, q2[:, 0], twin[1].forward(z2)[0][:, 0], gamma, clip_return)

        z_data = torch.cat([x, u / max_u], dim=1)
        if actor_step:
            pre_pi, actor_hs = actor.forward(x)
            pi_scaled = torch.tanh(pre_pi)  # pi / max_u
            z = torch.cat([z_data, torch.cat([x, pi_scaled], dim=1)])
        else:
            z = z_data
        q, critic_hs = critic.forward(z)
        q_data = q[:B, 0]
        critic_loss = torch.mean(torch.square(y - q_data))
        d_data = (2.0 * loss_scale / B) * (q_data - y)
        if twin is not None:  # the second critic on the same target, its own gradient
            q_b, hs_b = twin[0].forward(z_data)
            twin[0].backward(((2.0 * loss_scale / B) * (q_b[:, 0] - y))[:, None], hs_b)
        if not actor_step:
            critic.backward(d_data[:, None], critic_hs)
            return float(critic_loss), float("nan")

        q_pi = q[B:, 0]
        lam = 1.0 if bc_alpha is None else bc_alpha / float(q_pi.abs().mean())
        actor_loss = -lam * torch.mean(q_pi) + action_l2 * torch.mean(torch.square(pi_scaled))

        d_q = torch.cat([d_data, torch.full((B,), -lam * loss_scale / B)])[:, None]
        n_x = x.shape[1]
        d_pi_scaled = critic.backward(
            d_q, critic_hs, rows=slice(0, B), input_cols=slice(n_x, None), input_rows=slice(B, None)
        )
        d_pi_scaled = d_pi_scaled + (2.0 * loss_scale * action_l2 / pi_scaled.numel()) * pi_scaled
        if bc_alpha is not None:
            bc = pi_scaled - u / max_u
            actor_loss = actor_loss + torch.mean(torch.square(bc))
            d_pi_scaled = d_pi_scaled + (2.0 * loss_scale / bc.numel()) * bc
        actor.backward(d_pi_scaled * (1.0 - torch.square(pi_scaled)), actor_hs)
    return float(critic_loss), float(actor_loss)
