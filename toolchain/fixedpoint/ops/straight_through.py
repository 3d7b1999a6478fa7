"""Training through an op in its deployed arithmetic: the kernel's words forward, a straight-through gradient back.

`forward(graph, op, args, params)` is an op's trainable form (the base of quantization-aware
fine-tuning):

    args    the op's input words (float tensors; gradients flow back through them)
    params  role -> a real-valued tensor being trained (of the op's `trained` roles: weights,
            biases); a role left out keeps the graph's own words

Forward, each given parameter is brought into its format exactly as the quantize stage brings
it (`Fixed.quantize`: its rounding, then its overflow), and the op's own kernel runs on those
words: the output words are the kernel's, bit for bit, so a network trained through these
is the network `quantize` exports. Backward, the gradient is that of the op's `surrogate` (in
its module: the same op on words without rounding or saturation, differentiable), taken
straight through the rounding; it is 0 where a parameter or an output word saturated or
wrapped (a clipped straight-through estimator), since there the deployed word does not move
with the value. Words are carried in float64 (exact below 2^53, where every kernel of a
trained network stays); the surrogate, which only gives the gradient, runs in float32, half
the time of float64 in the convolutions (TYDET: 23 against 11 training images a second).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from toolchain.fixedpoint.ops.spec import OpSpec


SURROGATE = torch.float32      # the dtype of the gradient's path; the words' own is float64


class _Exact(torch.autograd.Function):
    """The value of `exact`, the gradient of `surrogate` (masked)."""

    @staticmethod
    def forward(ctx, surrogate, exact, mask):
        ctx.save_for_backward(mask)
        return exact.clone()

    @staticmethod
    def backward(ctx, grad):
        (mask,) = ctx.saved_tensors
        return grad * mask, None, None


def quantized(value: torch.Tensor, fmt) -> tuple[torch.Tensor, np.ndarray]:
    """A real-valued parameter as its words (float64, the gradient of value * 2^exp where the
    word did not saturate), and the words as `Fixed.quantize` gives them."""
    words, _ = fmt.quantize(value.detach().cpu().numpy())
    scaled = value.to(torch.float64) * 2.0 ** fmt.exp
    exact = torch.as_tensor(words, dtype=torch.float64, device=value.device)
    inside = ((scaled >= fmt.min_int - 1) & (scaled <= fmt.max_int + 1)).to(torch.float64)
    return _Exact.apply(scaled, exact, inside), words


def forward(spec: OpSpec, graph, op, args: list[torch.Tensor], params: dict | None = None) -> torch.Tensor:
    """The op's output words with a straight-through gradient (see the module text)."""
    if spec.surrogate is None:
        raise ValueError(f"op {op.name} ({op.kind}): it has no gradient (nothing to train through)")
    params = params or {}
    untrainable = sorted(set(params) - set(spec.trained))
    if untrainable:
        raise ValueError(f"op {op.name} ({op.kind}): {', '.join(untrainable)} is not trained (it trains "
                         f"{', '.join(spec.trained) or 'no param'})")
    word_params, new = {}, dict(graph.params)
    for role, name in op.params.items():
        held = graph.params[name]
        if role in params:
            word_params[role], words = quantized(params[role], held.format)
            new[name] = replace(held, words=words)
        else:
            word_params[role] = torch.as_tensor(held.words, dtype=torch.float64)
    trained = spec.refresh(replace(graph, params=new), op)    # a Winograd U' follows its weights
    fmt = trained.tensors[op.output].format
    words = [a.to(torch.float64) for a in args]
    exact, _ = spec.kernel(trained, op, [w.detach() for w in words], fmt)
    surrogate = spec.surrogate(trained, op, [w.to(SURROGATE) for w in words],
                               {role: p.to(SURROGATE) for role, p in word_params.items()})
    inside = ((surrogate.detach() >= fmt.min_int - 1) & (surrogate.detach() <= fmt.max_int + 1)).to(torch.float64)
    return _Exact.apply(surrogate, exact.to(torch.float64), inside)
