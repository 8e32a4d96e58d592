"""AdamW with a vendor-independent square root (:mod:`pipeline.ops.portable`).

The update is torch's ``AdamW`` (decoupled weight decay, bias-corrected moments, ``eps``
added to the corrected root), operation for operation, with one difference: the root of the
second moment is :func:`pipeline.ops.portable.sqrt_foreach` instead of ``Tensor.sqrt``, whose
bits depend on the CPU vendor (``docs/numerics.md``). Its state has torch's keys (``step``,
``exp_avg``, ``exp_avg_sq``), so a checkpoint of either loads into the other; ``step`` is a
plain number here (a 0-d tensor in torch's, which reads the same), so a step reads no tensor.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch import Tensor

from pipeline.ops.portable import sqrt_foreach


class PortableAdamW(torch.optim.Optimizer):
    """AdamW (Loshchilov & Hutter) whose bits do not depend on the CPU vendor."""

    def __init__(
        self,
        params: Iterable[Tensor],
        lr: float = 1e-3,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        weight_decay: float = 1e-2,
    ) -> None:
        if lr < 0 or eps < 0 or weight_decay < 0 or not all(0 <= b < 1 for b in betas):
            raise ValueError(f"PortableAdamW: invalid lr={lr}, betas={betas}, eps={eps}")
        super().__init__(
            params, {"lr": lr, "betas": betas, "eps": eps, "weight_decay": weight_decay}
        )

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            params = [p for p in group["params"] if p.grad is not None]
            if not params:
                continue
            for p in params:
                if p.grad.is_sparse:
                    raise RuntimeError("PortableAdamW does not support sparse gradients")
                state = self.state[p]
                if not state:
                    state["step"] = 0
                    state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                    state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            self._update(group, params)
        return loss

    def _update(self, group: dict, params: list[Tensor]) -> None:
        beta1, beta2 = group["betas"]
        lr, eps, weight_decay = group["lr"], group["eps"], group["weight_decay"]
        states = [self.state[p] for p in params]
        grads = [p.grad for p in params]
        exp_avgs = [s["exp_avg"] for s in states]
        exp_avg_sqs = [s["exp_avg_sq"] for s in states]
        for s in states:
            s["step"] = int(s["step"]) + 1  # torch's state holds a tensor: read it as a number
        if weight_decay != 0:
            torch._foreach_mul_(params, 1 - lr * weight_decay)
        torch._foreach_lerp_(exp_avgs, grads, 1 - beta1)
        torch._foreach_mul_(exp_avg_sqs, beta2)
        torch._foreach_addcmul_(exp_avg_sqs, grads, grads, value=1 - beta2)
        # steps differ between parameters only when some had no gradient at some step
        by_step: dict[int, list[int]] = {}
        for i, s in enumerate(states):
            by_step.setdefault(s["step"], []).append(i)
        for step, idx in by_step.items():
            step_size = lr / (1 - beta1**step)
            bias_correction2_sqrt = math.sqrt(1 - beta2**step)
            denom = sqrt_foreach([exp_avg_sqs[i] for i in idx])
            torch._foreach_div_(denom, bias_correction2_sqrt)
            torch._foreach_add_(denom, eps)
            torch._foreach_addcdiv_(
                [params[i] for i in idx], [exp_avgs[i] for i in idx], denom, value=-step_size
            )
