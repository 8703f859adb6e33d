"""MSFlow's normalising flows (Zhou et al., "MSFlow: Multiscale Flow-based Framework for Unsupervised
Anomaly Detection", TNNLS 2024, §III-B/C; official cool-xuan/msflow ``models/flow_models.py`` and
``models/freia_utils.py``), built on FrEIA (Ardizzone et al.), as the official code is.

- Parallel flows: per feature level, a FrEIA ``SequenceINN`` of ``blocks`` ``AllInOneBlock`` couplings
  (affine clamping 1.9, SOFTPLUS global affine), each conditioned on a 2-D sinusoidal positional
  encoding (:func:`positional_encoding_2d`, 64 channels) concatenated to the subnet input. Subnet:
  conv3x3 (C -> C) -> LayerNorm over channels -> ReLU -> conv3x3.
- Fusion flow: a FrEIA ``GraphINN``: a random channel permutation per level, then one
  :class:`FusionCoupling` that exchanges information across all levels at once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import FrEIA.framework as Ff
import FrEIA.modules as Fm
import torch
import torch.nn.functional as F
from torch import Tensor, nn


def positional_encoding_2d(channels: int, height: int, width: int) -> Tensor:
    """(channels, H, W) sin/cos encoding: the first half encodes x, the second y (Vaswani et al. 2017, eq. 5).

    Channel pair (2i, 2i+1) of each half holds sin / cos(pos / 10000^(2i / (channels / 2))).
    """
    if channels % 4:
        raise ValueError(f"positional encoding needs a channel count divisible by 4, got {channels}")
    half = channels // 2
    frequencies = torch.exp(torch.arange(0.0, half, 2) * -(math.log(1e4) / half))  # (half / 2,)
    xs = torch.arange(float(width))[:, None] * frequencies  # (W, half / 2)
    ys = torch.arange(float(height))[:, None] * frequencies  # (H, half / 2)
    encoding = torch.zeros(channels, height, width)
    encoding[0:half:2] = torch.sin(xs).T[:, None, :].expand(-1, height, -1)
    encoding[1:half:2] = torch.cos(xs).T[:, None, :].expand(-1, height, -1)
    encoding[half::2] = torch.sin(ys).T[:, :, None].expand(-1, -1, width)
    encoding[half + 1 :: 2] = torch.cos(ys).T[:, :, None].expand(-1, -1, width)
    return encoding


class ConvLNSubnet(nn.Module):
    """MSFlow's coupling subnet: conv3x3 (C_in -> C_in) -> LayerNorm (channels) -> ReLU -> conv3x3 (-> C_out)."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv1, self.norm, self.conv2 = (
            nn.Conv2d(c_in, c_in, 3, 1, 1),
            nn.LayerNorm(c_in),
            nn.Conv2d(c_in, c_out, 3, 1, 1),
        )

    def forward(self, x: Tensor) -> Tensor:
        x = self.conv1(x)
        x = self.norm(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)
        return self.conv2(F.relu(x))


def parallel_flow(channels: int, condition_channels: int, blocks: int, clamp: float) -> Ff.SequenceINN:
    """``blocks`` conditional AllInOne couplings on (channels, h, w) maps (any spatial size)."""
    flow = Ff.SequenceINN(channels, 1, 1)
    for _ in range(blocks):
        flow.append(
            Fm.AllInOneBlock,
            cond=0,
            cond_shape=(condition_channels, 1, 1),
            subnet_constructor=ConvLNSubnet,
            affine_clamping=clamp,
            global_affine_type="SOFTPLUS",
        )
    return flow


class CrossScaleMixer(nn.Module):
    """MSFlow's ``FusionNet`` + per-level heads (``FusionSTNets``): the coupling subnet of the fusion flow.

    All levels are average-pooled to the smallest level's size, concatenated, passed through conv3x3
    (-> C/4) -> LayerNorm -> ReLU -> conv3x3 (-> C) -> ReLU, split back per level, upsampled
    (bilinear, align_corners=True) and added to the inputs; then a conv3x3 per level gives the scale
    and another the shift (output: [scale, shift] concatenated per level).
    """

    def __init__(self, channels: Sequence[int]) -> None:
        super().__init__()
        self.channels = [int(c) for c in channels]
        total = sum(self.channels)
        mid = max(1, total // 4)
        self.conv1, self.norm, self.conv2 = (
            nn.Conv2d(total, mid, 3, 1, 1),
            nn.LayerNorm(mid),
            nn.Conv2d(mid, total, 3, 1, 1),
        )
        self.scale = nn.ModuleList(nn.Conv2d(c, c, 3, 1, 1) for c in self.channels)
        self.shift = nn.ModuleList(nn.Conv2d(c, c, 3, 1, 1) for c in self.channels)

    def forward(self, xs: Sequence[Tensor]) -> list[Tensor]:
        smallest = xs[-1].shape[-2:]
        mixed = torch.cat([F.adaptive_avg_pool2d(x, smallest) for x in xs], dim=1)
        mixed = self.norm(self.conv1(mixed).permute(0, 2, 3, 1)).permute(0, 3, 1, 2)
        mixed = F.relu(self.conv2(F.relu(mixed)))
        parts = torch.split(mixed, self.channels, dim=1)
        xs = [x + F.interpolate(p, size=x.shape[-2:], mode="bilinear", align_corners=True) for x, p in zip(xs, parts)]
        return [torch.cat([s(x), t(x)], dim=1) for x, s, t in zip(xs, self.scale, self.shift)]


class FusionCoupling(Fm.InvertibleModule):
    """An affine coupling across all levels (MSFlow's ``FusionCouplingLayer``, unconditional).

    Each level's channels split into halves (a, b). b_all -> subnet_2 -> (s2, t2) transform a:
    a' = exp(log_e(s2)) * a + t2; then a'_all -> subnet_1 -> (s1, t1) transform b likewise. The soft clamp
    log_e(s) = clamp * 0.636 * atan(s / clamp) bounds the log-scales; log|det J| = sum of log_e(s).
    """

    def __init__(self, dims_in, dims_c=None, clamp: float = 1.9) -> None:
        super().__init__(dims_in, dims_c)
        channels = [d[0] for d in dims_in]
        self.split1 = [c // 2 for c in channels]
        self.split2 = [c - c // 2 for c in channels]
        if any(a != b for a, b in zip(self.split1, self.split2)):
            raise ValueError(f"MSFlow fusion coupling needs even channel counts per level, got {channels}")
        self.clamp = float(clamp)
        self.subnet_1 = CrossScaleMixer(self.split1)
        self.subnet_2 = CrossScaleMixer(self.split2)

    def log_e(self, s: Tensor) -> Tensor:
        return self.clamp * 0.636 * torch.atan(s / self.clamp) if self.clamp > 0 else s

    @staticmethod
    def _scale_shift(subnet: CrossScaleMixer, xs: Sequence[Tensor], splits: Sequence[int]):
        pairs = [st.split([n, n], dim=1) for st, n in zip(subnet(xs), splits)]
        return [p[0] for p in pairs], [p[1] for p in pairs]

    def forward(self, x_or_z, c=None, rev: bool = False, jac: bool = True):
        halves = [x.split([a, b], dim=1) for x, a, b in zip(x_or_z, self.split1, self.split2)]
        first, second = [h[0] for h in halves], [h[1] for h in halves]
        if not rev:
            s2, t2 = self._scale_shift(self.subnet_2, second, self.split1)
            first = [torch.exp(self.log_e(s)) * a + t for a, s, t in zip(first, s2, t2)]
            s1, t1 = self._scale_shift(self.subnet_1, first, self.split2)
            second = [torch.exp(self.log_e(s)) * b + t for b, s, t in zip(second, s1, t1)]
            sign = 1.0
        else:
            s1, t1 = self._scale_shift(self.subnet_1, first, self.split2)
            second = [(b - t) * torch.exp(-self.log_e(s)) for b, s, t in zip(second, s1, t1)]
            s2, t2 = self._scale_shift(self.subnet_2, second, self.split1)
            first = [(a - t) * torch.exp(-self.log_e(s)) for a, s, t in zip(first, s2, t2)]
            sign = -1.0
        log_det = sum(self.log_e(s).sum(dim=(1, 2, 3)) for s in [*s1, *s2])
        outputs = tuple(torch.cat([a, b], dim=1).clamp(-1e6, 1e6) for a, b in zip(first, second))
        return outputs, sign * log_det

    def output_dims(self, input_dims):
        return input_dims


def fusion_flow(channels: Sequence[int], clamp: float) -> Ff.GraphINN:
    """Random per-level permutations, then one :class:`FusionCoupling` over all levels."""
    inputs = [Ff.InputNode(int(c), 1, 1, name=f"input{i}") for i, c in enumerate(channels)]
    permutes = [Ff.Node(node, Fm.PermuteRandom, {}, name=f"permute{i}") for i, node in enumerate(inputs)]
    fusion = Ff.Node([(p, 0) for p in permutes], FusionCoupling, {"clamp": clamp}, name="fusion")
    outputs = [Ff.OutputNode((fusion, i), name=f"output{i}") for i in range(len(channels))]
    inn = Ff.GraphINN([*inputs, *permutes, fusion, *outputs])
    # FrEIA's topological sort walks a set, so its node order (and the state-dict keys of
    # module_list) follows memory addresses; fix it to the construction order, also topological,
    # so that checkpoints load in any process.
    inn.node_list = [*inputs, *permutes, fusion, *outputs]
    inn.module_list = nn.ModuleList(n.module for n in inn.node_list if n.module is not None)
    return inn
