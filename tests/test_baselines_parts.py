"""The baselines' building blocks against their definitions (no training; a few seconds)."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from baselines.inpformer.losses import SoftMiningCosine, coherence_distance
from baselines.msflow.flows import FusionCoupling, fusion_flow, positional_encoding_2d
from baselines.msflow.model import msflow_maps
from baselines.msflow.schedule import warmup_multistep
from baselines.rdpp.anomalies import AnomalySynthesizer
from baselines.rdpp.decoder import ReverseDecoder
from baselines.rdpp.losses import ProjectionLoss, half_squared_distances
from baselines.rdpp.noise import fractal_simplex3, perlin2, permutation_table, simplex3
from baselines.rdpp.ocbe import OneClassBottleneck
from baselines.rdpp.optim import grouped_adam


def test_simplex_noise_is_seeded_bounded_and_smooth():
    a = fractal_simplex3((3, 40, 40), generator=torch.Generator().manual_seed(1))
    b = fractal_simplex3((3, 40, 40), generator=torch.Generator().manual_seed(1))
    c = fractal_simplex3((3, 40, 40), generator=torch.Generator().manual_seed(2))
    assert torch.equal(a, b) and not torch.equal(a, c)
    single = simplex3(*torch.rand(3, 5000).unbind(0), permutation_table(torch.Generator().manual_seed(0)))
    assert single.abs().max() <= 1.0 and single.std() > 0.1  # one octave lies in [-1, 1]
    # Band-limited: neighbouring pixels (1/32 of a lattice cell apart at frequency 32) are highly correlated.
    fine = fractal_simplex3((1, 64, 64), octaves=1, generator=torch.Generator().manual_seed(0))[0]
    assert torch.corrcoef(torch.stack([fine[:, :-1].flatten(), fine[:, 1:].flatten()]))[0, 1] > 0.9


def test_perlin_noise_vanishes_on_lattice_points():
    noise = perlin2((64, 64), (4, 4), torch.Generator().manual_seed(0))
    assert noise.shape == (64, 64) and noise[::16, ::16].abs().max() < 1e-6 and noise.std() > 0.05


def test_simplex_anomaly_changes_only_its_rectangle():
    synth = AnomalySynthesizer(kind="simplex", seed=0)
    images = torch.full((4, 3, 256, 256), 0.5)
    noisy, masks = synth(images)
    for image, mask in zip(noisy, masks):
        changed = (image - 0.5).abs().sum(0) > 0
        assert changed.any() and not changed[~mask[0].bool()].any()
        rows, cols = mask[0].any(1).sum().item(), mask[0].any(0).sum().item()
        assert 10 <= rows < 32 and 10 <= cols < 32  # [10, 256/8) px as the official generator
        assert (image - 0.5).abs().max() <= 0.2 * 2.0  # amplitude 0.2 x fractal noise (|noise| < 2)


def test_draem_anomaly_pastes_texture_inside_the_mask_only():
    synth = AnomalySynthesizer(kind="draem", seed=3, anomaly_probability=1.0)
    images = torch.full((3, 3, 64, 64), 0.5)
    noisy, masks = synth(images)
    assert masks.sum() > 0
    outside = ~masks.bool().expand_as(noisy)
    assert torch.equal(noisy[outside], images[outside])
    with pytest.raises(ValueError, match="textures"):
        AnomalySynthesizer(kind="draem", textures=["dtd"])


def test_ocbe_and_decoder_match_the_official_wide_resnet_sizes():
    ocbe = OneClassBottleneck([256, 512, 1024])
    assert (ocbe.width, ocbe.embed_dim) == (1024, 2048)
    decoder = ReverseDecoder(2048, [256, 512, 1024])
    widths = [stage[0].body[0].out_channels for stage in decoder.stages]
    assert widths == [512, 256, 128] and [len(s) for s in decoder.stages] == [3, 4, 6]
    small = OneClassBottleneck([8, 16, 32], depth=1)
    features = [torch.rand(2, 8, 16, 16), torch.rand(2, 16, 8, 8), torch.rand(2, 32, 4, 4)]
    embedding = small(features)
    outputs = ReverseDecoder(small.embed_dim, [8, 16, 32], depths=(1, 1, 1))(embedding)
    assert embedding.shape == (2, 64, 2, 2) and [o.shape for o in outputs] == [f.shape for f in features]


def test_projection_loss_terms_follow_their_definitions():
    loss = ProjectionLoss(ssot=0.0)
    p = [torch.rand(4, 8, 4, 4)]
    same = loss.terms({"projected": p, "projected_noisy": [p[0].clone()], "teacher_noisy": [-p[0]]})
    assert same["reconstruction"].abs() < 1e-6  # projected noisy == projected normal
    assert same["contrast"] == 0  # cos = -1 < margin 0.5
    pushed = loss.terms({"projected": p, "projected_noisy": p, "teacher_noisy": [p[0] * 3]})
    assert torch.isclose(pushed["contrast"], torch.tensor(0.5), atol=1e-5)  # cos = 1: 1 - 0.5
    x, y = torch.rand(1, 3, 5), torch.rand(1, 4, 5)
    assert torch.allclose(half_squared_distances(x, y), torch.cdist(x, y).pow(2) / 2, atol=1e-6)


def test_grouped_adam_gives_the_projection_its_own_learning_rate():
    a, b = nn.Parameter(torch.zeros(2)), nn.Parameter(torch.zeros(3))
    a.lr_group = "projection"
    optimizer = grouped_adam([a, b], lr=5e-3, group_lrs={"projection": 1e-3})
    lrs = {len(g["params"][0]): g["lr"] for g in optimizer.param_groups}
    assert lrs == {2: 1e-3, 3: 5e-3} and optimizer.defaults["betas"] == (0.5, 0.999)
    with pytest.raises(ValueError, match="lr_group"):
        grouped_adam([a], lr=1.0)


def test_positional_encoding_matches_the_sinusoid_formula():
    pe = positional_encoding_2d(8, 3, 5)
    half = 4
    for i in (0, 2):
        frequency = math.exp(-i * math.log(1e4) / half)
        assert math.isclose(pe[i, 1, 3].item(), math.sin(3 * frequency), abs_tol=1e-6)
        assert math.isclose(pe[half + i + 1, 2, 0].item(), math.cos(2 * frequency), abs_tol=1e-6)
    with pytest.raises(ValueError, match="divisible by 4"):
        positional_encoding_2d(6, 2, 2)


def test_fusion_flow_is_invertible_and_its_log_det_is_exact():
    torch.manual_seed(0)
    flow = fusion_flow([2, 4], clamp=1.9)
    for p in flow.parameters():  # non-trivial couplings (the permutations are integer buffers-as-parameters)
        if p.is_floating_point():
            nn.init.normal_(p, std=0.3)
    xs = [torch.randn(1, 2, 2, 2, dtype=torch.float64), torch.randn(1, 4, 1, 1, dtype=torch.float64)]
    flow = flow.double()
    with torch.no_grad():
        zs, log_det = flow(xs)
        back, log_det_rev = flow(list(zs), rev=True)
    assert all(torch.allclose(a, b, atol=1e-9) for a, b in zip(xs, back))
    assert torch.allclose(log_det, -log_det_rev)
    flat = torch.cat([x.flatten() for x in xs])

    def f(v):
        parts = [v[:8].view(1, 2, 2, 2), v[8:].view(1, 4, 1, 1)]
        return torch.cat([z.flatten() for z in flow(parts)[0]])

    jacobian = torch.autograd.functional.jacobian(f, flat)
    assert torch.allclose(torch.linalg.slogdet(jacobian).logabsdet, log_det[0], atol=1e-8)
    with pytest.raises(ValueError, match="even"):
        FusionCoupling([(3, 1, 1), (4, 1, 1)])


def test_fusion_flow_state_dict_layout_is_the_same_in_every_build():
    """FrEIA orders nodes through a set (memory addresses): checkpoints must still load in a new process."""
    reference = {k: v.shape for k, v in fusion_flow([24, 40, 112], clamp=1.9).state_dict().items()}
    keep = []  # keep earlier builds alive so that new ones land at other addresses
    for _ in range(8):
        keep.append(fusion_flow([24, 40, 112], clamp=1.9))
        assert {k: v.shape for k, v in keep[-1].state_dict().items()} == reference
        assert [n.name for n in keep[-1].node_list][:3] == ["input0", "input1", "input2"]


def test_msflow_maps_are_zero_at_the_likeliest_pixel():
    log_p = [torch.tensor([[[0.0, -1.0], [-2.0, -3.0]]]), torch.tensor([[[-1.0]]])]
    maps = msflow_maps(log_p, (2, 2))
    assert torch.allclose(maps["mul"][0, 0], 1 - torch.exp(torch.tensor([[0.0, -1.0], [-2.0, -3.0]])))
    assert maps["add"][0, 0, 0, 0] == 0 and (maps["add"] >= 0).all() and maps["add"][0, 0, 1, 1] > 0


def test_warmup_multistep_schedule_shape():
    optimizer = torch.optim.SGD([nn.Parameter(torch.zeros(1))], lr=1.0)
    schedule = warmup_multistep(optimizer, total_steps=100)
    factors = [schedule.lr_lambdas[0](s) for s in (0, 6, 12, 69, 70, 90, 99)]
    assert factors == pytest.approx([0.1, 0.55, 1.0, 1.0, 0.33, 0.33**2, 0.33**2])


def test_soft_mining_scales_each_tokens_gradient_by_its_relative_distance():
    torch.manual_seed(0)
    enc, leaf = torch.randn(2, 5, 4), torch.randn(2, 5, 4, requires_grad=True)
    SoftMiningCosine(exponent=3.0)({"encoder_groups": [enc], "decoder_groups": [leaf * 1]}, {}, 0).backward()
    mined, leaf.grad = leaf.grad.clone(), None
    plain = (1 - torch.nn.functional.cosine_similarity(enc.flatten(1), leaf.flatten(1), dim=1)).mean()
    plain.backward()
    distance = 1 - torch.nn.functional.cosine_similarity(enc, leaf.detach(), dim=-1)
    assert not torch.allclose(mined, leaf.grad)
    assert torch.allclose(mined, leaf.grad * ((distance / distance.mean()) ** 3).unsqueeze(-1), atol=1e-6)


def test_coherence_distance():
    tokens = torch.tensor([[[1.0, 0.0], [0.0, 1.0]]])
    prototypes = torch.tensor([[[1.0, 0.0], [-1.0, 0.0]]])
    assert torch.allclose(coherence_distance(tokens, prototypes), torch.tensor([[0.0, 1.0]]))
