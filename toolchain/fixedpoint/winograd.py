"""Integer-exact Winograd F(2x2, 3x3): the hardware form of a 3x3 stride-1 conv2d (seed 001).

Seed 001's accelerator computes each 2x2 output tile as Y = A^T [(G g G^T) . (B^T d B)] A,
16 multiplications instead of 36. G holds halves, so G g G^T of integer weights is not an
integer; with G' = 2G (entries 0, +-1, +-2) U' = G' g G'^T = 4U is, and

    V  = B^T d B                      d: the 4x4 input tile at (2ty - top, 2tx - left)
    M  = sum over ci of U'[co, ci] . V[ci]        (elementwise: 16 products per tile)
    Y' = A^T M A = 4 Y                exactly, since Y is the direct integer sum
    y  = preload + (Y' >> 2)          no rounding: Y' is a multiple of 4

    G' = [[2, 0, 0], [1, 1, 1], [1, -1, 1], [0, 0, 2]]
    B^T = [[1, 0, -1, 0], [0, 1, 1, 0], [0, -1, 1, 0], [0, 1, 0, -1]]
    A^T = [[1, 1, 1, 0], [0, 1, -1, -1]]

Word lengths (the op's attrs, from `bounds`; all signed): `u_bits` of U' (|U'| <= 9 max|g|:
8-bit weights give 12 bits, whatever their values), `v_bits` of V (|V| <= 4 max|d|), `m_bits` of the channel sum M
(the products are exact, u_bits + v_bits). V and M are saturated or wrapped into them by the
accumulator's overflow mode, as the circuit's registers would; with the bounds' widths
nothing overflows and the result equals the direct conv2d word for word (the tests prove it
on random layers and on every layer of a trained model). Output tiles past the image's edge
are computed on zero padding and dropped.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from toolchain.fixedpoint import exact
from toolchain.fixedpoint.format import Fixed

G2 = np.array([[2, 0, 0], [1, 1, 1], [1, -1, 1], [0, 0, 2]], np.int64)
BT = np.array([[1, 0, -1, 0], [0, 1, 1, 0], [0, -1, 1, 0], [0, 1, 0, -1]], np.int64)
AT = np.array([[1, 1, 1, 0], [0, 1, -1, -1]], np.int64)


def applies(weight_shape: tuple, stride: int) -> bool:
    """Whether a conv of this weight and stride has a Winograd F(2x2, 3x3) form."""
    return len(weight_shape) == 4 and tuple(weight_shape[2:]) == (3, 3) and stride == 1


def transform_weights(words: np.ndarray) -> np.ndarray:
    """U' = G' g G'^T of each (Cout, Cin, 3, 3) kernel: (Cout, Cin, 4, 4) integers."""
    return np.einsum("ij,ocjk,lk->ocil", G2, np.asarray(words, np.int64), G2)


def signed_bits(bound: int) -> int:
    """Bits of a signed word holding every integer of magnitude up to `bound`."""
    return max(2, math.ceil(math.log2(bound + 1)) + 1)


def bounds(weight: np.ndarray, input_bound: int, weight_bound: int | None = None) -> dict:
    """The word lengths that no U', V or M can pass for inputs of magnitude <= input_bound:
    U' sized for any weight of magnitude <= weight_bound (9 x it: 8-bit weights, 12 bits; the
    given weights' own U' when None), M for these weights' U'."""
    u = transform_weights(weight)
    v_bound = 4 * input_bound
    m_bound = int(np.abs(u).max(axis=(2, 3)).sum(axis=1).max(initial=0)) * v_bound
    u_bound = 9 * weight_bound if weight_bound is not None else int(np.abs(u).max(initial=0))
    return {"u_bits": signed_bits(u_bound), "v_bits": signed_bits(v_bound), "m_bits": signed_bits(m_bound)}


def _fmt(bits: int, overflow: str) -> Fixed:
    return Fixed(int(bits), 0, overflow=overflow)


def conv2d(x: torch.Tensor, transformed: np.ndarray, preload: np.ndarray, pad: list[int], attrs: dict,
           acc: Fixed) -> tuple[torch.Tensor, int]:
    """The Winograd form of conv2d on words x (N, Cin, H, W) from the stored U' (Cout, Cin, 4,
    4): the accumulator's words before its own fit, and the saturation events of U', V and M
    (see the module text)."""
    top, left, bottom, right = pad
    n, cin, h, w = x.shape
    hout, wout = h + top + bottom - 2, w + left + right - 2
    tiles_y, tiles_x = -(-hout // 2), -(-wout // 2)
    u_fmt, v_fmt, m_fmt = (_fmt(attrs[k], acc.overflow) for k in ("u_bits", "v_bits", "m_bits"))
    u_words, events = u_fmt.fit(transformed)
    x_bound = float(exact.largest_word_of(x))
    v_dtype = exact.exact_dtype(4 * x_bound + 1)
    xp = torch.nn.functional.pad(x.to(v_dtype), (left, right + 2 * tiles_x - wout, top, bottom + 2 * tiles_y - hout))
    d = xp.unfold(2, 4, 2).unfold(3, 4, 2)                         # (N, Cin, ty, tx, 4, 4)
    bt = torch.as_tensor(BT).to(v_dtype)
    v, count = exact.fit(torch.einsum("ij,nctxjk,lk->nctxil", bt, d, bt), v_fmt)
    events += count
    u_max = float(np.abs(u_words).max(initial=0))
    v_max = float(exact.largest_word_of(v))
    m_dtype = exact.exact_dtype(cin * u_max * v_max + 1)
    m = torch.einsum("ocij,nctxij->notxij", torch.as_tensor(u_words).to(m_dtype), v.to(m_dtype))
    m, count = exact.fit(m, m_fmt)
    events += count
    at = torch.as_tensor(AT).to(m_dtype)
    y4 = torch.einsum("ai,notxij,bj->notxab", at, m, at)          # (N, Cout, ty, tx, 2, 2)
    y = torch.floor(y4 * 0.25) if y4.is_floating_point() else torch.div(y4, 4, rounding_mode="floor")
    out_dtype = exact.exact_dtype(float(exact.largest_word_of(y)) + float(np.abs(preload).max(initial=0)) + 1)
    y = y.to(out_dtype) + torch.as_tensor(preload).to(out_dtype).view(1, -1, 1, 1, 1, 1)
    y = y.permute(0, 1, 2, 4, 3, 5).reshape(n, -1, 2 * tiles_y, 2 * tiles_x)[:, :, :hout, :wout]
    return y.contiguous(), events
