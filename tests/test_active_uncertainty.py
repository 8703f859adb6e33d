"""The scale-free uncertainty: reduced from the detector's own map over the object's pixels."""

from __future__ import annotations

import pytest
import torch
from hydra.utils import instantiate

from pico_lab.active.uncertainty import map_uncertainty
from pico_lab.configs import compose_config


def test_reductions_over_the_foreground():
    maps = torch.tensor([[[[0.0, 1.0], [3.0, 4.0]]]])
    fg = torch.tensor([[[[False, True], [True, False]]]])
    assert map_uncertainty(maps, fg).item() == pytest.approx(2.0)
    assert map_uncertainty(maps, fg, reduction="top", top_fraction=0.5).item() == pytest.approx(3.0)
    assert map_uncertainty(maps).item() == pytest.approx(2.0)
    empty = torch.zeros_like(fg)
    assert map_uncertainty(maps, empty).item() == pytest.approx(2.0), "no object pixel: the whole view"
    with pytest.raises(ValueError, match="reduction"):
        map_uncertainty(maps, fg, reduction="median")


def test_invariant_to_scaling_the_decoder_output_unlike_eq7(tmp_path):
    torch.manual_seed(0)
    cfg = compose_config(["model=dinomaly", f"paths.output_dir={tmp_path}", "model.input_size=56"])
    model = instantiate(cfg.model, _convert_="all").eval()
    batch = {"image": torch.rand(2, 3, 56, 56, generator=torch.Generator().manual_seed(1)),
             "mask": torch.zeros(2, 1, 56, 56)}
    fg = torch.zeros(2, 1, 56, 56, dtype=torch.bool)
    fg[:, :, 10:40, 12:44] = True
    with torch.no_grad():
        plain = model.predict(batch)
        handle = model.decoder.register_forward_hook(lambda module, args, out: [5.0 * o for o in out])
        scaled = model.predict(batch)
        handle.remove()
    assert torch.allclose(map_uncertainty(plain["anomaly_map"], fg), map_uncertainty(scaled["anomaly_map"], fg),
                          rtol=1e-4, atol=1e-6)
    assert not torch.allclose(plain["uncertainty"], scaled["uncertainty"], rtol=0.1), "Eq. 7 follows the scale"
