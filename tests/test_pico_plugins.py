"""Maths and shapes of PiCo's and Dinomaly's stage and loss plugins."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from baselines.dinomaly.stages import LinearAttentionDecoder, NoisyBottleneckMLP
from pico_lab.models.attention import MultiHeadAttention, elu_feature_map, linear_attention
from pico_lab.models.pipeline import CanonicalizationPipeline
from plugins.losses.cib import ConditionalInformationBottleneck, kl_from_uniform
from plugins.losses.dir import DisentangledInvarianceRegulariser
from plugins.losses.global_cosine_hm import GlobalCosineHardMining
from plugins.losses.retinex import quantize_8bit, render
from plugins.stages.dual_bmlp import DualPathBottleneck, eca_kernel_size
from plugins.stages.la3 import LA3Attention, LA3Decoder
from plugins.stages.retinex import RetinexStage

torch.manual_seed(0)


def test_linear_attention_equals_explicit_quadratic_formula():
    q, k, v = torch.randn(3, 2, 4, 10, 8, dtype=torch.float64).unbind(0)
    attn = elu_feature_map(q) @ elu_feature_map(k).transpose(-1, -2)  # (B, H, N, N)
    explicit = (attn @ v) / attn.sum(dim=-1, keepdim=True)
    assert torch.allclose(linear_attention(q, k, v), explicit, atol=1e-10)


def test_elu_feature_map_gradient_equals_autograd_of_elu_plus_one_on_head_split_views():
    qkv = torch.randn(2, 10, 3 * 16, dtype=torch.float64, requires_grad=True)
    q = qkv[..., :16].reshape(2, 10, 4, 4).transpose(1, 2)  # a non-contiguous view, as in the attention
    grad = torch.randn(2, 10, 4, 4, dtype=torch.float64).transpose(1, 2)  # and a non-contiguous gradient
    (ours,) = torch.autograd.grad(elu_feature_map(q), qkv, grad)
    (plain,) = torch.autograd.grad(F.elu(q) + 1, qkv, grad)
    assert torch.allclose(elu_feature_map(q), F.elu(q) + 1)
    assert torch.allclose(ours, plain, atol=1e-12)
    assert torch.autograd.gradcheck(elu_feature_map, (torch.randn(3, 5, dtype=torch.float64, requires_grad=True),))


@pytest.mark.parametrize("module", [LA3Attention(64, heads=4), MultiHeadAttention(64, heads=4)])
def test_attention_cost_grows_linearly_in_tokens(module):
    def flops(n: int) -> int:
        with FlopCounterMode(display=False) as counter:
            module(torch.randn(1, n, 64))
        return counter.get_total_flops()

    ratio = flops(1024) / flops(256)
    assert 3.5 < ratio < 4.5, f"4x tokens should cost ~4x FLOPs, got {ratio:.2f}x"

    def softmax_flops(n: int) -> int:  # reference: explicit softmax attention, QK^T is N x N
        x = torch.randn(1, 4, n, 16)
        with FlopCounterMode(display=False) as counter:
            torch.softmax(x @ x.transpose(-1, -2), dim=-1) @ x
        return counter.get_total_flops()

    assert softmax_flops(1024) / softmax_flops(256) > 6, "reference: softmax attention grows super-linearly"


def test_la3_clamps_and_gates_and_stays_finite_on_extremes():
    attn = LA3Attention(32, heads=4, clamp=0.5)
    x = torch.randn(2, 16, 32) * 100
    with torch.no_grad():
        inner = linear_attention(
            *(t.reshape(2, 16, 4, 8).transpose(1, 2) for t in attn.qkv(x).chunk(3, -1)), eps=attn.eps
        )
        assert inner.abs().max() > 0.5  # the clamp has work to do
        out = attn(x)
    assert out.shape == x.shape and torch.isfinite(out).all()
    for value in (0.0, 1.0, 1e4):
        assert torch.isfinite(attn(torch.full((1, 16, 32), value))).all()
    gate = attn.gate(torch.randn(2, 1, 32))
    assert gate.shape == (2, 1, 32) and (gate >= 0).all() and (gate <= 1).all()


def test_decoders_return_depth_outputs_deepest_first():
    for decoder in (LA3Decoder(dim=32, depth=3, heads=4), LinearAttentionDecoder(dim=32, depth=3, heads=4)):
        x = torch.randn(2, 9, 32)
        outs = decoder(x)
        assert len(outs) == 3 and all(o.shape == x.shape for o in outs)
        assert torch.allclose(outs[-1], decoder.blocks[0](x))  # reversed: last item is the first block


def test_dual_bmlp_gate_paths_and_shapes():
    assert eca_kernel_size(384) == 5 and eca_kernel_size(768) == 5 and eca_kernel_size(64) == 3
    stage = DualPathBottleneck(dim=32, expansion=4, compression=4, dropout=0.2, drop_path=0.1).eval()
    z = torch.randn(3, 10, 32)
    g = stage.gate(z)
    assert g.shape == (3, 1, 32) and ((g > 0) & (g < 1)).all()
    h = stage.norm(z)
    expected = g * stage.high(h) + (1 - g) * stage.low(h)
    assert torch.allclose(stage(z), expected, atol=1e-6)
    assert stage.high[0].out_features == 128 and stage.low[0].out_features == 8
    stage.train()
    assert not torch.allclose(stage(z), stage(z)), "dropout/drop-path must perturb in training"


def test_noisy_bmlp_is_dinomalys_mlp_with_three_dropouts():
    stage = NoisyBottleneckMLP(dim=16, dropout=0.2)
    x = torch.randn(4, 5, 16)
    stage.eval()
    assert torch.allclose(stage(x), stage.fc2(F.gelu(stage.fc1(x))), atol=1e-6)
    stage.train()
    zeros = (stage(torch.ones(1000, 1, 16)) == 0).float().mean()
    assert zeros > 0.15, "dropout after fc2 zeroes ~20 % of outputs"


def test_global_cosine_value_ramp_and_easy_point_gradient_scaling():
    loss = GlobalCosineHardMining(p_final=0.9, ramp_fraction=0.1, easy_factor=0.1)
    assert loss.p_at(0) == 0
    with pytest.raises(ValueError, match="set_schedule_steps"):
        loss.p_at(1)
    loss.schedule_steps = 10_000  # the official run: the ramp is 1,000 iterations
    assert loss.p_at(0) == 0 and loss.p_at(500) == pytest.approx(0.45) and loss.p_at(5000) == 0.9
    enc = torch.randn(2, 50, 8)
    dec0 = enc + 0.3 * torch.randn(2, 50, 8)
    expected = (1 - F.cosine_similarity(enc.flatten(1), dec0.flatten(1))).mean()

    def grad_at(step: int) -> tuple[torch.Tensor, torch.Tensor]:
        dec = dec0.clone().requires_grad_(True)
        value = loss({"encoder_groups": [enc], "decoder_groups": [dec]}, {}, step)
        value.backward()
        return value.detach(), dec.grad

    v0, g0 = grad_at(0)  # p = 0: no mining
    v1, g1 = grad_at(5000)  # p = 0.9: the 90 % easiest points get 0.1x gradient
    assert torch.allclose(v0, expected) and torch.allclose(v1, expected)
    point = 1 - F.cosine_similarity(enc, dec0, dim=-1)
    threshold = point.flatten().topk(int(point.numel() * (1 - 0.9))).values[-1]  # as the official code
    easy = point < threshold
    assert torch.allclose(g1[easy], 0.1 * g0[easy], atol=1e-7)
    assert torch.allclose(g1[~easy], g0[~easy], atol=1e-7)
    assert easy.float().mean() == pytest.approx(0.9, abs=0.02)


def _pair_batch():
    return {
        "category": ["c"] * 4,
        "object": ["o1", "o1", "o1", "o2"],
        "view": ["A000", "A000", "A030", "A000"],
        "illumination": ["I01", "I02", "I01", "I01"],
    }


#: _pair_batch's condition labels as the CIB loss indexes them: A000 A000 A030 A000; I01 I02 I01 I01
PAIR_BATCH_VIEWS, PAIR_BATCH_LIGHTS = torch.tensor([0, 0, 1, 0]), torch.tensor([0, 1, 0, 0])


def test_dir_penalises_condition_changes_only_within_an_object():
    loss = DisentangledInvarianceRegulariser(weight=0.1)
    batch = _pair_batch()
    z = torch.randn(1, 6, 8).repeat(4, 1, 1)
    z[3] = torch.randn(6, 8)  # another object: never paired
    assert loss({"latent": z}, batch, 0).item() == pytest.approx(0.0, abs=1e-6)
    z2 = z.clone()
    z2[1] = torch.randn(6, 8)  # same object+view, other light: token-wise term
    assert loss({"latent": z2}, batch, 0).item() > 0.1
    lonely = {k: v[3:] for k, v in batch.items()}
    assert loss({"latent": z[3:]}, lonely, 0).item() == 0.0


def test_cib_trains_the_classifier_on_a_detached_latent_and_the_model_only_through_the_confusion_term():
    loss = ConditionalInformationBottleneck(dim=8, hidden=16, num_views=12, view_step=30, num_illuminations=10)
    z = torch.randn(4, 6, 8, requires_grad=True)
    value = loss({"latent": z}, _pair_batch(), 0)
    value.backward()
    assert value.item() > 0 and loss.classifier[0].weight.grad is not None and z.grad is not None
    # the classifier's gradient is that of its own cross-entropy alone; z's that of the KL term alone
    pooled = z.detach().mean(dim=1).requires_grad_()
    logits = loss.classifier(pooled)
    views, lights = PAIR_BATCH_VIEWS, PAIR_BATCH_LIGHTS
    kl = kl_from_uniform(logits[:, :12]) + kl_from_uniform(logits[:, 12:])
    (z_grad,) = torch.autograd.grad(kl, pooled, retain_graph=True)
    assert torch.allclose(z.grad, z_grad.unsqueeze(1).expand(-1, 6, -1) / 6, atol=1e-6)
    classifier_grad = loss.classifier[0].weight.grad.clone()
    loss.classifier.zero_grad()
    ce = F.cross_entropy(logits[:, :12], views) + F.cross_entropy(logits[:, 12:], lights)
    ce.backward()
    assert torch.allclose(loss.classifier[0].weight.grad, classifier_grad, atol=1e-6)
    assert kl_from_uniform(torch.zeros(3, 12)).item() == pytest.approx(0.0, abs=1e-6)
    bad = dict(_pair_batch(), view=["front"] * 4)
    with pytest.raises(ValueError, match="cannot parse view/illumination"):
        loss({"latent": z}, bad, 0)


def test_cib_model_side_has_its_optimum_at_chance_not_at_a_confidently_wrong_classifier():
    """Descending on the loss with the classifier fixed (the model's move in the game) must make the classifier's
    prediction uniform. A gradient-reversal bound instead lets the model drive the cross-entropy up without limit
    (z far out where the classifier is confidently wrong: condition information still readable), which is how
    ablation (e) ran away."""
    torch.manual_seed(0)
    loss = ConditionalInformationBottleneck(dim=8, hidden=16, num_views=12, view_step=30, num_illuminations=10)
    for p in loss.classifier.parameters():
        p.requires_grad_(False)
    with torch.no_grad():  # a classifier that reads the conditions confidently
        loss.classifier[2].weight.mul_(20)
    z = torch.randn(4, 6, 8, requires_grad=True)
    views, lights = PAIR_BATCH_VIEWS, PAIR_BATCH_LIGHTS

    def read(z: torch.Tensor) -> tuple[float, float]:  # (KL from uniform, the classifier's cross-entropy)
        logits = loss.classifier(z.detach().mean(dim=1))
        kl = kl_from_uniform(logits[:, :12]) + kl_from_uniform(logits[:, 12:])
        ce = F.cross_entropy(logits[:, :12], views) + F.cross_entropy(logits[:, 12:], lights)
        return kl.item(), ce.item()

    kl_before, _ = read(z)
    optimizer = torch.optim.Adam([z], lr=0.05)
    for _ in range(300):
        optimizer.zero_grad()
        loss({"latent": z}, _pair_batch(), 0).backward()
        optimizer.step()
    kl_after, ce_after = read(z)
    assert kl_after < 0.25 * kl_before, (kl_before, kl_after)
    chance = math.log(12) + math.log(10)
    assert ce_after < 1.5 * chance, (ce_after, chance)  # a reversal layer: 495 here
    assert z.detach().abs().max().item() < 20  # no run-away in |z|


def test_retinex_forward_model_quantises_clips_and_division_is_finite():
    x = torch.tensor([0.1001, 0.5, 0.9999], requires_grad=True)
    q = quantize_8bit(x)
    assert torch.allclose(q, torch.round(x * 255) / 255)
    q.sum().backward()
    assert torch.allclose(x.grad, torch.ones(3)), "straight-through gradient"
    assert render(torch.tensor([0.9]), torch.tensor([2.0])).item() == 1.0  # clipped
    stage = RetinexStage(frozen=True, pretrain_steps=0)
    for value in (0.0, 1.0):
        out = stage(torch.full((1, 3, 32, 32), value))
        assert torch.isfinite(out).all() and (out >= 0).all() and (out <= 1).all()
    saturated = torch.rand(1, 3, 32, 32) * 4  # over-range input
    assert torch.isfinite(stage(saturated)).all()
    assert not any(p.requires_grad for p in stage.parameters())


def test_retinex_pretraining_makes_reflectance_illumination_invariant():
    torch.manual_seed(1)
    texture = 0.2 + 0.6 * torch.rand(4, 3, 32, 32)
    ramp = torch.linspace(0.4, 1.2, 32).view(1, 1, 1, 32)
    bright, dark = (texture * ramp).clamp(0, 1), (texture * 0.5 * ramp.flip(-1)).clamp(0, 1)
    batch = {
        "image": torch.cat([bright, dark]),
        "category": ["c"] * 8,
        "object": [f"o{i}" for i in range(4)] * 2,
        "view": ["A000"] * 8,
        "illumination": ["I01"] * 4 + ["I02"] * 4,
    }
    stage = RetinexStage(grid=4, width=16, pretrain_steps=150, pretrain_lr=3e-3)

    def disagreement() -> tuple[float, float]:
        """Relative disagreement of the two lightings' reflectance (scale-free) and mean R."""
        with torch.no_grad():
            r = stage(batch["image"])
        return ((r[:4] - r[4:]).abs().sum() / (0.5 * (r[:4] + r[4:])).sum()).item(), r.mean().item()

    before, _ = disagreement()
    stage.pretrain([batch])
    after, mean_reflectance = disagreement()
    assert bool(stage.pretrained) and not any(p.requires_grad for p in stage.parameters())
    assert after < 0.5 * before, f"reflectance of the two lightings should agree better: {before:.3f} -> {after:.3f}"
    # No collapse to R -> 0 (L -> inf), which an absolute |R_a - R_b| rewards: R keeps the images' mean intensity.
    assert float(stage.exposure) == pytest.approx(batch["image"].mean().item(), abs=1e-6)
    assert mean_reflectance == pytest.approx(float(stage.exposure), abs=0.03), f"mean R {mean_reflectance:.3f}"


class _PatchBackbone(nn.Module):
    """A small stand-in encoder for shape tests: 8 'layers' of patch tokens of width ``dim``."""

    def __init__(self, dim: int = 32, patch: int = 8) -> None:
        super().__init__()
        self.patch, self.out_channels = patch, [dim] * 8
        self.embed = nn.Conv2d(3, dim, patch, stride=patch)
        self.requires_grad_(False)

    def grid(self, h: int, w: int) -> tuple[int, int]:
        return h // self.patch, w // self.patch

    def forward(self, x):
        tokens = self.embed(x).flatten(2).transpose(1, 2)
        return [tokens * (i + 1) for i in range(8)]


def test_pipeline_shapes_and_scorer():
    model = CanonicalizationPipeline(
        backbone=_PatchBackbone(),
        bottleneck=DualPathBottleneck(dim=32),
        decoder=LA3Decoder(dim=32, heads=4),
        losses={"cosine": GlobalCosineHardMining()},
        feature_cache=False,
    ).eval()
    batch = {"image": torch.rand(2, 3, 64, 64), "mask": torch.zeros(2, 1, 96, 96), "path": ["a", "b"]}
    out = model.predict(batch)
    assert out["anomaly_map"].shape == (2, 1, 96, 96)
    assert out["pred_score"].shape == (2,) and out["uncertainty"].shape == (2,)
    flat = out["anomaly_map"].flatten(1)
    top = flat.topk(int(flat.shape[1] * 0.01 + 0.5), dim=1).values.mean(1)
    assert torch.allclose(out["pred_score"], top)
    model.train()
    losses = model.compute_losses(batch, step=0)
    assert set(losses) == {"cosine"} and losses["cosine"].requires_grad


def test_pipeline_rejects_stages_whose_shapes_do_not_fit():
    with pytest.raises(ValueError, match=r"decoder width 64 \(all must be 32\)"):
        CanonicalizationPipeline(
            backbone=_PatchBackbone(32),
            bottleneck=NoisyBottleneckMLP(dim=32),
            decoder=LinearAttentionDecoder(dim=64, heads=4),
        )
    with pytest.raises(ValueError, match=r"bottleneck does not accept encoder tokens of shape \(1, 4, 32\)"):
        CanonicalizationPipeline(
            backbone=_PatchBackbone(32),
            bottleneck=NoisyBottleneckMLP(dim=48),
            decoder=LinearAttentionDecoder(dim=32, heads=4),
        )


@pytest.mark.parametrize("shape, sigma", [((3, 1, 256, 256), 4.0), ((2, 1, 64, 80), 4.0), ((2, 1, 20, 20), 4.0)])
def test_gaussian_smooth_matches_torchvision_blur(shape, sigma):
    from torchvision.transforms.functional import gaussian_blur

    from pico_lab.models.pipeline import gaussian_smooth

    maps = torch.rand(*shape, generator=torch.Generator().manual_seed(0))
    kernel = 2 * int(4 * sigma + 0.5) + 1
    expected = gaussian_blur(maps, [kernel, kernel], [sigma, sigma])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        smoothed = gaussian_smooth(maps, sigma)
    assert smoothed.dtype == torch.float32
    assert torch.allclose(smoothed, expected, atol=1e-5)


@pytest.mark.filterwarnings("ignore:Found .* module\\(s\\) in eval mode:UserWarning")
def test_fit_end_frees_the_feature_cache():
    import functools

    import lightning as L

    from pico_lab.data.synthetic import SyntheticDataModule
    from pico_lab.models.module import AnomalyModule

    model = CanonicalizationPipeline(
        backbone=_PatchBackbone(),
        bottleneck=DualPathBottleneck(dim=32),
        decoder=LA3Decoder(dim=32, heads=4, depth=2),
        losses={"cosine": GlobalCosineHardMining()},
        decoder_groups=[[0], [1]],
    )
    seen = []
    module = AnomalyModule(model, functools.partial(torch.optim.AdamW, lr=1e-3))
    module.on_train_epoch_end = lambda: seen.append(model._cache.stats()["file_items"])  # the default storage
    data = SyntheticDataModule(image_size=64, categories=("stripes",), train_objects=2, views=2, illuminations=2,
                               batch_size=4)  # fmt: skip
    trainer = L.Trainer(
        accelerator="cpu", max_epochs=1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, limit_val_batches=0, num_sanity_val_steps=0,
    )  # fmt: skip
    trainer.fit(module, datamodule=data)
    assert seen == [8]  # every training image was cached during the epoch ...
    assert model._cache is None  # ... and dropped when fit ended


def test_token_maps_reach_pixels_with_dinomalys_geometry():
    """cal_anomaly_maps: align_corners=True to the input size puts the corner tokens on the corner pixels, so a
    column ramp 0..15 over 16 tokens reads x * 15 / 223 at pixel column x of a 224-px input (a half-token shift at
    the borders against align_corners=False); then a plain bilinear resize to the mask size."""
    from pico_lab.models.pipeline import tokens_to_pixels

    ramp = torch.arange(16, dtype=torch.float32).expand(1, 1, 16, 16)
    at_input = tokens_to_pixels(ramp, (224, 224), (224, 224))
    columns = torch.arange(224, dtype=torch.float32)
    assert torch.allclose(at_input[0, 0, 5], columns * 15 / 223, atol=1e-5)
    assert at_input[0, 0, 0, 7].item() == pytest.approx(7 * 15 / 223, abs=1e-5)  # align_corners=False: 0.036
    at_mask = tokens_to_pixels(ramp, (224, 224), (256, 256))
    expected = F.interpolate(at_input, size=(256, 256), mode="bilinear", align_corners=False)
    assert at_mask.shape == (1, 1, 256, 256) and torch.allclose(at_mask, expected)


@pytest.mark.parametrize("decoder", [LinearAttentionDecoder(64, depth=2, heads=4), LA3Decoder(64, depth=2, heads=4)])
def test_decoder_under_bf16_autocast_matches_fp32_within_a_stated_tolerance(decoder):
    """The training precision (bf16 autocast) against fp32 on a small decoder: outputs agree to 0.1 % and the weight
    gradients of a cosine loss to 1 % relative (measured: 3e-5 and 0.3 %; bf16 keeps 8 mantissa bits)."""
    torch.manual_seed(3)
    x, target = torch.randn(2, 2, 16, 64).unbind(0)

    def run(autocast: bool):
        decoder.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            out = decoder(x)[0]
        loss = (1 - F.cosine_similarity(out.float(), target, dim=-1)).mean()
        loss.backward()
        return out.float(), torch.cat([p.grad.flatten() for p in decoder.parameters()])

    out32, grad32 = run(False)
    out16, grad16 = run(True)
    assert (out16 - out32).norm() / out32.norm() < 1e-3
    assert (grad16 - grad32).norm() / grad32.norm() < 1e-2
