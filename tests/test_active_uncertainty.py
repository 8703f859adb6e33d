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


def test_the_reduction_is_the_one_that_flags_the_calibration_nuisances():
    from types import SimpleNamespace

    from pico_lab.active.calibration import choose_reduction, use_reduction

    def start(k, mean, top):
        step = SimpleNamespace(uncertainties={"map_mean": mean, "map_top": top, "map": top})
        return SimpleNamespace(case_id=f"c{k}", failure=None, steps=[step])

    glare = [0.2, 0.0, 0.0, 0.1]  # cases 0 and 3 are under glare (their ground truth, non-test objects)
    cases = [SimpleNamespace(case_id=f"c{k}", truth={"start": {"object_glare": g, "object_shadow": 0.0}})
             for k, g in enumerate(glare)]
    starts = [start(0, 0.1, 0.9), start(1, 0.3, 0.2), start(2, 0.2, 0.3), start(3, 0.4, 0.8)]
    chosen = choose_reduction(starts, cases)
    assert chosen["chosen"] == "top" and chosen["auroc_nuisance"] == {"mean": 0.5, "top": 1.0}
    use_reduction(starts, "mean")
    assert [s.steps[0].uncertainties["map"] for s in starts] == [0.1, 0.3, 0.2, 0.4]
    assert choose_reduction(starts, cases[1:3])["rule"].startswith("default")  # clean starts only: one class
