"""AdamW with a vendor-independent square root (:mod:`pipeline.ops.portable`).

The update is torch's ``AdamW`` (decoupled weight decay, bias-corrected moments, ``eps``
added to the corrected root), operation for operation, with one difference: the root of the
second moment is :func:`pipeline.ops.portable.sqrt_foreach` instead of ``Tensor.sqrt``, whose
bits depend on the CPU vendor (``docs/numerics.md``). Its state has torch's keys (``step``,
``exp_avg``, ``exp_avg_sq``) and :meth:`PortableAdamW.state_dict` has torch's layout, so a
checkpoint of either loads into the other; ``step`` is a plain number here (a 0-d tensor in
torch's, which reads the same), so a step reads no tensor.

It is a plain class with the optimizer interface the training loop and
:class:`torch.amp.GradScaler` use (``param_groups``, ``state``, ``zero_grad``, ``step``,
``state_dict``, ``load_state_dict``), not a :class:`torch.optim.Optimizer`: torch's base class
imports ``torch._dynamo`` on construction (about 1.4 s of every training stage's start-up) and
wraps ``zero_grad`` and ``state_dict`` in it. One parameter group.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterable
from typing import Any

import torch
from torch import Tensor

from pipeline.ops.portable import sqrt_foreach


class PortableAdamW:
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
        params = list(params)
        if not params or not all(isinstance(p, Tensor) for p in params):
            raise ValueError("PortableAdamW: params must be a non-empty iterable of tensors")
        if len({id(p) for p in params}) != len(params):
            raise ValueError("PortableAdamW: a parameter is listed twice")
        self.defaults = {"lr": lr, "betas": tuple(betas), "eps": eps, "weight_decay": weight_decay}
        self.param_groups: list[dict[str, Any]] = [{"params": params, **self.defaults}]
        self.state: defaultdict[Tensor, dict[str, Any]] = defaultdict(dict)

    def zero_grad(self, set_to_none: bool = True) -> None:
        """Drop (or zero) every parameter's gradient."""
        for p in self.param_groups[0]["params"]:
            if p.grad is None:
                continue
            if set_to_none:
                p.grad = None
            else:
                p.grad.detach_()
                p.grad.zero_()

    @torch.no_grad()
    def step(self, closure: Callable[[], Any] | None = None) -> Any:
        """One update of every parameter that has a gradient; returns ``closure()``'s loss."""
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

    def state_dict(self) -> dict[str, Any]:
        """torch's layout: ``state`` by parameter position, ``param_groups`` with positions."""
        params = self.param_groups[0]["params"]
        group = {k: v for k, v in self.param_groups[0].items() if k != "params"}
        return {
            "state": {i: dict(self.state[p]) for i, p in enumerate(params) if p in self.state},
            "param_groups": [{**group, "params": list(range(len(params)))}],
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Load a state of :meth:`state_dict`'s layout, ours or ``torch.optim.AdamW``'s.

        Moments are cast to each parameter's dtype and device; the group's ``lr``, ``betas``,
        ``eps`` and ``weight_decay`` are the saved ones. Raises ValueError for another number of
        groups or parameters, or a torch state using options this update lacks (amsgrad,
        maximize).
        """
        groups = state_dict["param_groups"]
        params = self.param_groups[0]["params"]
        if len(groups) != 1 or len(groups[0]["params"]) != len(params):
            sizes = [len(g["params"]) for g in groups]
            raise ValueError(
                f"PortableAdamW.load_state_dict: expected 1 group of {len(params)} parameters, "
                f"got groups of {sizes}"
            )
        saved = groups[0]
        unsupported = [k for k in ("amsgrad", "maximize") if saved.get(k)]
        if unsupported:
            raise ValueError(
                f"PortableAdamW.load_state_dict: {', '.join(unsupported)} is not supported"
            )
        self.param_groups[0].update(
            {k: tuple(saved[k]) if k == "betas" else saved[k] for k in self.defaults}
        )
        self.state = defaultdict(dict)
        for position, p in zip(saved["params"], params, strict=True):
            entry = state_dict["state"].get(position)
            if entry is None:
                continue
            self.state[p] = {
                "step": entry["step"],
                "exp_avg": entry["exp_avg"].to(device=p.device, dtype=p.dtype),
                "exp_avg_sq": entry["exp_avg_sq"].to(device=p.device, dtype=p.dtype),
            }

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
