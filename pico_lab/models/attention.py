"""Transformer decoder blocks shared by Dinomaly-style decoders (attention is a plugin argument).

A block is the ViT block of Dinomaly's decoder (guojiajeremy/Dinomaly, ``models/vision_transformer.py``):
pre-norm attention and MLP (ratio 4, GELU), both with residuals, LayerNorm eps 1e-8, qkv bias.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint


class GeluLinear(torch.autograd.Function):
    """``linear(gelu(h), weight, bias)`` that keeps only ``h`` for backward and recomputes ``gelu(h)`` there.

    Autograd would keep both the MLP's hidden activation and its GELU (4x the width each): on a PiCo training
    step (16 images, 8 decoder blocks) the GELU outputs are 108 of the 675 MiB kept for backward. Recomputing
    an elementwise GELU is cheap; the matmuls and their dtypes are autocast's (the weight in the compute
    dtype, its gradient returned in the parameter's), so values and gradients equal the plain modules'.
    """

    @staticmethod
    def forward(ctx, h: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
        out = F.linear(F.gelu(h), weight, bias)  # autocast applies here as in nn.Linear
        ctx.save_for_backward(h, weight, bias)
        ctx.compute_dtype = out.dtype
        return out

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        h, weight, bias = ctx.saved_tensors
        dtype = ctx.compute_dtype
        grad_out = grad_out.to(dtype)
        flat = grad_out.flatten(0, -2)
        need_h, need_w, need_b = ctx.needs_input_grad
        grad_h = grad_w = grad_b = None
        if need_h:
            grad_a = (flat @ weight.to(dtype)).reshape(h.shape)
            grad_h = torch.ops.aten.gelu_backward(grad_a.to(h.dtype), h)
        if need_w:
            grad_w = (flat.t() @ F.gelu(h).to(dtype).flatten(0, -2)).to(weight.dtype)
        if need_b and bias is not None:
            grad_b = flat.sum(0).to(bias.dtype)
        return grad_h, grad_w, grad_b


class Mlp(nn.Module):
    """fc1, GELU, dropout, fc2, dropout; without dropout the GELU is recomputed in backward
    (:class:`GeluLinear`), with dropout the plain modules run."""

    def __init__(self, dim: int, hidden: int, drop: float = 0.0) -> None:
        super().__init__()
        self.fc1, self.act, self.fc2 = nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim)
        self.drop = nn.Dropout(drop)

    def forward(self, x: Tensor) -> Tensor:
        h = self.fc1(x)
        if self.drop.p == 0 or not self.training:
            if torch.is_grad_enabled() and (h.requires_grad or self.fc2.weight.requires_grad):
                return GeluLinear.apply(h, self.fc2.weight, self.fc2.bias)
            return self.fc2(self.act(h))
        return self.drop(self.fc2(self.drop(self.act(h))))


class DecoderBlock(nn.Module):
    """x + attn(norm(x)), then x + mlp(norm(x)); ``attention`` builds the token mixer."""

    def __init__(
        self,
        dim: int,
        attention: Callable[[int], nn.Module],
        mlp_ratio: float = 4.0,
        norm_eps: float = 1e-8,
        drop: float = 0.0,
    ) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=norm_eps)
        self.attn = attention(dim)
        self.norm2 = nn.LayerNorm(dim, eps=norm_eps)
        self.mlp = Mlp(dim, int(dim * mlp_ratio), drop)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class StackedDecoder(nn.Module):
    """``depth`` decoder blocks; returns every block's output, deepest first (Dinomaly's order).

    Dinomaly reverses the decoder outputs so that decoder output ``i`` reconstructs encoder layer
    ``i``; the layer-group fusion then pairs them.
    """

    def __init__(
        self,
        dim: int,
        attention: Callable[[int], nn.Module],
        depth: int = 8,
        mlp_ratio: float = 4.0,
        norm_eps: float = 1e-8,
        drop: float = 0.0,
    ) -> None:
        super().__init__()
        self.dim = dim
        self.blocks = nn.ModuleList(DecoderBlock(dim, attention, mlp_ratio, norm_eps, drop) for _ in range(depth))

    def forward(self, x: Tensor) -> list[Tensor]:
        outputs = []
        for block in self.blocks:
            x = block(x)
            outputs.append(x)
        return outputs[::-1]


def init_weights(module: nn.Module, std: float = 0.01) -> None:
    """Dinomaly's init: truncated normal (std 0.01) linear weights, zero biases, unit LayerNorms."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.trunc_normal_(m.weight, std=std, a=-2 * std, b=2 * std)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


def split_heads(x: Tensor, heads: int) -> Tensor:
    b, n, c = x.shape
    return x.reshape(b, n, heads, c // heads).transpose(1, 2)


def merge_heads(x: Tensor) -> Tensor:
    b, h, n, d = x.shape
    return x.transpose(1, 2).reshape(b, n, h * d)


class _EluPlusOne(torch.autograd.Function):
    """ELU(x) + 1 that keeps only its output for backward: d phi / dx = min(phi(x), 1) (1 for x > 0, exp(x) = phi(x)
    below). Input and incoming gradient are made contiguous: q and k are head-split views of the qkv projection,
    and ``aten::elu_backward`` on mixed memory layouts ran ~10x slower than on contiguous ones (3-6 ms instead of
    0.5 ms per call, 12 % of a Dinomaly training step on this CPU).

    Forward as exp(min(x, 0)) + max(x, 0), the same function (1 + x above 0, exp(x) below; within one ulp of
    ``elu(x) + 1`` in fp32): with torch 2.14 on a 2-core AVX-512 host ``aten::elu`` took 13-18 ms against 1.3-2.4 ms
    for this on a (16, 8, 257, 48) head-split q (bf16 / fp32), and was 12-26 % of a PiCo or Dinomaly step's self
    CPU time at bf16 (the roofline suite's profile)."""

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        x = x.contiguous()
        phi = torch.exp(x.clamp(max=0.0)).add_(x.clamp(min=0.0))
        ctx.save_for_backward(phi)
        return phi

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (phi,) = ctx.saved_tensors
        return grad.contiguous() * phi.clamp(max=1.0)


def elu_feature_map(x: Tensor) -> Tensor:
    """phi(x) = ELU(x) + 1 (Katharopoulos et al. 2020; Dinomaly's LinearAttention2; PiCo eq. LA3)."""
    return _EluPlusOne.apply(x)


def linear_attention(q: Tensor, k: Tensor, v: Tensor, eps: float = 0.0) -> Tensor:
    """phi(Q) (phi(K)^T V) / (phi(Q) (phi(K)^T 1) + eps) in O(N d^2); q, k, v are (B, H, N, d).

    When it is part of a graph to differentiate, only q, k and v are kept for backward and the rest is
    recomputed there (``torch.utils.checkpoint``): the feature maps, their contiguous copies and the
    products are ~3x the size of q, k, v, while recomputing them costs O(N d^2) — ~2 % of a decoder
    block's FLOPs at 256 tokens. Values and gradients are those of the plain computation.
    """
    if torch.is_grad_enabled() and (q.requires_grad or k.requires_grad or v.requires_grad):
        return checkpoint(_linear_attention, q, k, v, eps, use_reentrant=False)
    return _linear_attention(q, k, v, eps)


def _linear_attention(q: Tensor, k: Tensor, v: Tensor, eps: float) -> Tensor:
    q, k = elu_feature_map(q), elu_feature_map(k)
    kv = torch.einsum("bhnd,bhne->bhde", k, v)
    normaliser = torch.einsum("bhnd,bhd->bhn", q, k.sum(dim=2)) + eps
    # times the reciprocal of the (B, H, N) normaliser: its backward is cheaper than a broadcast division's
    return torch.einsum("bhnd,bhde->bhne", q, kv) * normaliser.reciprocal().unsqueeze(-1)


class MultiHeadAttention(nn.Module):
    """qkv projection, a head-wise token mixer ``attend(q, k, v)`` on (B, H, N, d), output projection.

    ``attend``: :func:`linear_attention` (Dinomaly's LinearAttention2) or
    ``torch.nn.functional.scaled_dot_product_attention`` (softmax); subclasses may post-process
    :meth:`mix` (LA3's clamp and gate).
    """

    def __init__(
        self, dim: int, heads: int = 8, qkv_bias: bool = True, attend: Callable[..., Tensor] = linear_attention
    ) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"attention width {dim} is not divisible by heads={heads}")
        self.heads, self.attend = heads, attend
        self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)

    def mix(self, x: Tensor) -> Tensor:
        """The mixed tokens, heads merged, before the output projection."""
        q, k, v = (split_heads(t, self.heads) for t in self.qkv(x).chunk(3, dim=-1))
        return merge_heads(self.attend(q, k, v))

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(self.mix(x))


class AttentionDecoder(StackedDecoder):
    """``depth`` pre-norm blocks whose token mixer is :class:`MultiHeadAttention` with ``attend``."""

    attend: Callable[..., Tensor] = staticmethod(linear_attention)

    def __init__(
        self,
        dim: int = 384,
        depth: int = 8,
        heads: int = 8,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        norm_eps: float = 1e-8,
    ) -> None:
        attention = partial(MultiHeadAttention, heads=heads, qkv_bias=qkv_bias, attend=type(self).attend)
        super().__init__(dim, attention, depth=depth, mlp_ratio=mlp_ratio, norm_eps=norm_eps)
        init_weights(self)
