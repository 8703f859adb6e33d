"""Procedural noise for synthetic anomalies, vectorised in torch (no per-pixel Python loops).

- :func:`simplex3` / :func:`fractal_simplex3`: 3-D simplex noise (Perlin 2001, in the formulation of
  S. Gustavson, "Simplex noise demystified", 2005: skew F3 = 1/3, unskew G3 = 1/6, 12 edge gradients,
  radial kernel (0.6 - r^2)^4, output scaled by 32 to about [-1, 1]). RD++'s official code
  (``dataset/noise.py``, a copy of lmas/opensimplex) draws *OpenSimplex* noise, a close relative on a
  different lattice; the octave schedule (``frequency`` 32 halved per octave, amplitude times
  ``persistence``) follows its ``rand_3d_octaves``.
- :func:`perlin2`: 2-D Perlin gradient noise with the quintic fade 6t^5 - 15t^4 + 10t^3 (Perlin 2002),
  the mask generator of DRAEM (Zavrtanik et al. 2021, ``rand_perlin_2d_np``) that M2AD's RD++ wrapper uses.

Every function takes a ``torch.Generator`` so that a seeded run draws the same anomalies.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

_F3, _G3 = 1.0 / 3.0, 1.0 / 6.0
#: The 12 edge midpoints of a cube: simplex noise's gradient set.
_GRADIENTS3 = torch.tensor(
    [
        [1, 1, 0],
        [-1, 1, 0],
        [1, -1, 0],
        [-1, -1, 0],
        [1, 0, 1],
        [-1, 0, 1],
        [1, 0, -1],
        [-1, 0, -1],
        [0, 1, 1],
        [0, -1, 1],
        [0, 1, -1],
        [0, -1, -1],
    ],
    dtype=torch.float32,
)


def permutation_table(generator: torch.Generator | None = None) -> Tensor:
    """A random permutation of 0..255, repeated twice (512 entries, int64) — the noise's seed."""
    perm = torch.randperm(256, generator=generator)
    return torch.cat([perm, perm])


def simplex3(x: Tensor, y: Tensor, z: Tensor, perm: Tensor) -> Tensor:
    """3-D simplex noise at points (x, y, z) (tensors of one shape), in about [-1, 1]."""
    x, y, z = x.float(), y.float(), z.float()
    s = (x + y + z) * _F3
    i, j, k = torch.floor(x + s), torch.floor(y + s), torch.floor(z + s)
    t = (i + j + k) * _G3
    x0, y0, z0 = x - (i - t), y - (j - t), z - (k - t)
    # Corner offsets of the simplex that holds the point: the first step goes along the largest
    # coordinate, the second along the two largest.
    i1 = (x0 >= y0) & (x0 >= z0)
    j1 = (y0 > x0) & (y0 >= z0)
    k1 = ~(i1 | j1)
    i2 = (x0 >= y0) | (x0 >= z0)
    j2 = (y0 > x0) | (y0 >= z0)
    k2 = (z0 > x0) | (z0 > y0)
    offsets = [
        (torch.zeros_like(x0), torch.zeros_like(y0), torch.zeros_like(z0)),
        (i1.float(), j1.float(), k1.float()),
        (i2.float(), j2.float(), k2.float()),
        (torch.ones_like(x0), torch.ones_like(y0), torch.ones_like(z0)),
    ]
    ii, jj, kk = (i.long() & 255), (j.long() & 255), (k.long() & 255)
    gradients = _GRADIENTS3.to(x.device)
    total = torch.zeros_like(x0)
    for corner, (oi, oj, ok) in enumerate(offsets):
        dx, dy, dz = x0 - oi + corner * _G3, y0 - oj + corner * _G3, z0 - ok + corner * _G3
        index = perm[ii + oi.long() + perm[jj + oj.long() + perm[kk + ok.long()]]] % 12
        g = gradients[index]
        falloff = (0.6 - dx * dx - dy * dy - dz * dz).clamp_min(0.0)
        total = total + falloff.pow(4) * (g[..., 0] * dx + g[..., 1] * dy + g[..., 2] * dz)
    return 32.0 * total


def fractal_simplex3(
    shape: tuple[int, int, int],
    octaves: int = 6,
    persistence: float = 0.6,
    frequency: float = 32.0,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Layered simplex noise on the integer grid of ``shape`` = (depth, height, width).

    Octave ``o`` samples coordinates divided by ``frequency / 2**o`` with amplitude ``persistence**o``
    (RD++ ``rand_3d_octaves``: 6 octaves, persistence 0.6, frequency 32).
    """
    if len(shape) != 3 or min(shape) < 1:
        raise ValueError(f"fractal_simplex3 needs a (depth, height, width) shape of positive sizes, got {shape}")
    perm = permutation_table(generator)
    z, y, x = torch.meshgrid(*(torch.arange(n, dtype=torch.float32) for n in shape), indexing="ij")
    # All octaves in one call: octave o divides the coordinates by frequency / 2**o.
    scale = (2.0 ** torch.arange(octaves, dtype=torch.float32) / frequency).view(-1, 1, 1, 1)
    amplitude = (persistence ** torch.arange(octaves, dtype=torch.float32)).view(-1, 1, 1, 1)
    return (amplitude * simplex3(x * scale, y * scale, z * scale, perm)).sum(dim=0)


def _fade(t: Tensor) -> Tensor:
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def perlin2(shape: tuple[int, int], resolution: tuple[int, int], generator: torch.Generator | None = None) -> Tensor:
    """2-D Perlin noise of ``shape`` with ``resolution`` lattice cells per axis (values in about [-1, 1]).

    Random unit gradients at the (res + 1)^2 lattice points; any shape works (the lattice is sampled
    at ``shape`` points, so the shape need not be a multiple of the resolution).
    """
    (h, w), (ry, rx) = shape, resolution
    if ry < 1 or rx < 1:
        raise ValueError(f"perlin2 resolution must be >= 1 per axis, got {resolution}")
    angles = 2 * math.pi * torch.rand(ry + 1, rx + 1, generator=generator)
    gradients = torch.stack([torch.cos(angles), torch.sin(angles)], dim=-1)
    gy = torch.arange(h, dtype=torch.float32) * ry / h
    gx = torch.arange(w, dtype=torch.float32) * rx / w
    yy, xx = torch.meshgrid(gy, gx, indexing="ij")
    y0, x0 = yy.floor().long(), xx.floor().long()
    fy, fx = yy - y0, xx - x0

    def corner(dy: int, dx: int) -> Tensor:
        g = gradients[y0 + dy, x0 + dx]
        return g[..., 0] * (fy - dy) + g[..., 1] * (fx - dx)

    ty, tx = _fade(fy), _fade(fx)
    top = torch.lerp(corner(0, 0), corner(0, 1), tx)
    bottom = torch.lerp(corner(1, 0), corner(1, 1), tx)
    return math.sqrt(2.0) * torch.lerp(top, bottom, ty)
