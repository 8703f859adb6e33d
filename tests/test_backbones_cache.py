"""Feature cache: each training image is encoded once per cache key, in memory or on disk."""

from __future__ import annotations

import lightning as L
import pytest
import torch
from torch import nn

from pico_lab.backbones.cache import FeatureCache, cache_key
from pico_lab.backbones.efficientnet_lite import EfficientNetLite0
from pico_lab.backbones.imgfocus import Dinov2ViTS14ImgFocus
from pico_lab.data.synthetic import SyntheticDataModule


class EncodeCounter:
    """Counts the images that really go through a backbone's forward (a forward pre-hook)."""

    def __init__(self, backbone: nn.Module) -> None:
        self.images = 0
        backbone.register_forward_pre_hook(self._count)

    def _count(self, module: nn.Module, args: tuple) -> None:
        self.images += args[0].shape[0]


class CachedProbe(L.LightningModule):
    """A trainable head on cached encoder features, as the pipeline uses them (keys = batch['path'])."""

    def __init__(self, backbone: nn.Module, counter: EncodeCounter) -> None:
        super().__init__()
        self.backbone = backbone
        self.cache = FeatureCache(backbone, storage="memory", key=cache_key({"image_size": 224}))
        self.head = nn.Linear(backbone.out_channels[-1], 1)
        self.counter = counter
        self.encoded_per_epoch: dict[int, int] = {}
        self.features_seen: dict[tuple[int, str], torch.Tensor] = {}

    def on_train_epoch_start(self) -> None:
        self._start = self.counter.images

    def training_step(self, batch, batch_idx):
        features = self.cache(batch["image"], batch["path"])
        for path, tokens in zip(batch["path"], features[-1]):
            self.features_seen[(self.current_epoch, path)] = tokens
        return self.head(features[-1]).square().mean()

    def on_train_epoch_end(self) -> None:
        self.encoded_per_epoch[self.current_epoch] = self.counter.images - self._start

    def configure_optimizers(self):
        return torch.optim.SGD(self.head.parameters(), lr=0.01)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:Found .* module\\(s\\) in eval mode:UserWarning")
def test_memory_cache_encodes_each_training_image_once_over_two_epochs() -> None:
    backbone = Dinov2ViTS14ImgFocus(layers=[2, 3])
    counter = EncodeCounter(backbone)
    data = SyntheticDataModule(
        image_size=224, categories=("stripes",), train_objects=2, views=2, illuminations=2, batch_size=4
    )
    probe = CachedProbe(backbone, counter)
    trainer = L.Trainer(
        accelerator="cpu", max_epochs=2, logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, limit_val_batches=0, num_sanity_val_steps=0,
    )  # fmt: skip
    trainer.fit(probe, datamodule=data)
    assert probe.encoded_per_epoch == {0: 8, 1: 0}  # 8 training images (shuffled batches), then all hits
    assert probe.cache.stats()["hits"] == 8 and probe.cache.stats()["memory_items"] == 8
    paths = {path for _, path in probe.features_seen}
    assert len(paths) == 8
    for path in paths:  # the second epoch sees exactly the first epoch's features
        assert torch.equal(probe.features_seen[(0, path)], probe.features_seen[(1, path)])
    assert probe.cache.dtype == torch.float16
    with torch.no_grad():  # cached features are the encoder's, rounded to float16
        x = torch.stack([data.train_set[i]["image"] for i in range(2)])
        keys = [data.train_set[i]["path"] for i in range(2)]
        torch.testing.assert_close(probe.cache(x, keys)[-1], backbone(x)[-1], rtol=2e-3, atol=2e-3)


@pytest.fixture(scope="module")
def cnn() -> EfficientNetLite0:
    return EfficientNetLite0(precision="fp32")


def batches(count: int = 3, size: int = 64) -> list[tuple[torch.Tensor, list[str]]]:
    generator = torch.Generator().manual_seed(0)
    return [
        (torch.rand(2, 3, size, size, generator=generator), [f"img/{b}_{i}.png" for i in range(2)])
        for b in range(count)
    ]


def test_disk_cache_is_reused_by_a_new_run_and_keyed_by_config(cnn, tmp_path) -> None:
    counter = EncodeCounter(cnn)
    data = batches()
    first = FeatureCache(cnn, storage="disk", directory=str(tmp_path), key="data-a")
    for _ in range(2):
        outputs = [first(x, keys) for x, keys in data]
    assert counter.images == 6 and first.encoded == 6 and first.hits == 6
    assert len(list(tmp_path.rglob("*.pt"))) == 6
    with torch.no_grad():
        direct = cnn(data[0][0])
    for cached, exact in zip(outputs[0], direct):
        torch.testing.assert_close(cached, exact, rtol=2e-3, atol=2e-3)
    counter.images = 6  # not counting the direct call above

    again = FeatureCache(cnn, storage="disk", directory=str(tmp_path), key="data-a")  # a new run, same config
    for (x, keys), previous in zip(data, outputs):
        for a, b in zip(again(x, keys), previous):
            assert torch.equal(a, b)
    assert again.encoded == 0 and counter.images == 6

    other = FeatureCache(cnn, storage="disk", directory=str(tmp_path), key="data-b")  # another config
    other(*data[0])
    assert other.encoded == 2 and counter.images == 8


def test_file_cache_round_trips_features_and_leaves_no_file(cnn, tmp_path) -> None:
    """The "file" storage (the pipelines' default): the values the memory storage returns, from a file
    that is never linked in the directory and is closed when the cache is cleared."""
    counter = EncodeCounter(cnn)
    data = batches()
    in_file = FeatureCache(cnn, storage="file", directory=str(tmp_path), key="k")
    in_memory = FeatureCache(cnn, storage="memory", key="k")
    for _ in range(2):
        for x, keys in data:
            for a, b in zip(in_file(x, keys), in_memory(x, keys)):
                assert a.dtype == torch.float32 and torch.equal(a, b)
    assert in_file.encoded == 6 and in_file.hits == 6 and counter.images == 12
    assert in_file.stats()["file_items"] == 6 and in_file.stats()["memory_items"] == 0
    assert list(tmp_path.rglob("*")) == []  # unlinked at creation: nothing to leave behind
    with pytest.raises(RuntimeError, match="differs from the one cached under that key"):
        in_file(torch.rand_like(data[0][0]), data[0][1])  # the fingerprint check covers this storage too
    in_file.clear()
    assert in_file.stats()["file_items"] == 0
    in_file(*data[0])  # a new file after clear(): encodes again
    assert in_file.encoded == 8


def test_file_cache_keeps_an_image_beyond_float16_in_memory(tmp_path) -> None:
    cache = FeatureCache(Amplifier(), storage="file", directory=str(tmp_path))
    small, large = torch.rand(1, 3, 8, 8) * 1e-3, torch.rand(1, 3, 8, 8)
    cache(small, ["small"])  # 1e3 x: float16, in the file
    cache(large, ["large"])  # 1e6 x: float32, in memory
    assert cache.stats()["file_items"] == 1 and cache.stats()["memory_items"] == 1
    torch.testing.assert_close(cache(large, ["large"])[0], large * 1e6)
    torch.testing.assert_close(cache(small, ["small"])[0], small * 1e6, rtol=1e-3, atol=0)


def test_cache_off_or_without_keys_always_encodes(cnn) -> None:
    counter = EncodeCounter(cnn)
    off = FeatureCache(cnn, enabled=False)
    on = FeatureCache(cnn)
    x, keys = batches(1)[0]
    for _ in range(2):
        off(x, keys)
        on(x, None)
    assert counter.images == 8


def test_cache_refuses_what_would_give_wrong_features(cnn) -> None:
    cache = FeatureCache(cnn)
    x, keys = batches(1)[0]
    cache(x, keys)
    with pytest.raises(RuntimeError, match="differs from the one cached under that key"):
        cache(torch.rand_like(x), keys)  # same paths, other images: not deterministic per path
    with pytest.raises(RuntimeError, match="require grad"):
        cache(x.clone().requires_grad_(True), keys)
    with pytest.raises(ValueError, match="1 keys for a batch of 2"):
        cache(x, keys[:1])
    with pytest.raises(ValueError, match="storage='ram'"):
        FeatureCache(cnn, storage="ram")


class Amplifier(nn.Module):
    """A deterministic 'encoder' whose outputs exceed float16's range."""

    precision = "fp32"
    name = "amplifier"
    layers = [0]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        return [x * 1e6]


def test_values_beyond_float16_are_stored_in_float32() -> None:
    cache = FeatureCache(Amplifier())
    x = torch.rand(2, 3, 8, 8)
    cache(x, ["a", "b"])
    (again,) = cache(x, ["a", "b"])
    assert cache.encoded == 2 and torch.isfinite(again).all()
    torch.testing.assert_close(again, x * 1e6)
