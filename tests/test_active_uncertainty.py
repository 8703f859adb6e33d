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


def test_the_reduction_is_fixed_and_no_calibration_truth_picks_it():
    """The map U's reduction comes from the config alone (the former rule read the calibration objects' glare
    truth); ``use_reduction`` then sets each start's ``map`` U to the chosen one."""
    from types import SimpleNamespace

    from pico_lab.active import uncertainty
    from pico_lab.active.calibration import REDUCTIONS, resolve_reduction, use_reduction

    def start(k, mean, top):
        step = SimpleNamespace(uncertainties={"map_mean": mean, "map_top": top, "map": top})
        return SimpleNamespace(case_id=f"c{k}", failure=None, steps=[step])

    starts = [start(0, 0.9, 0.1), start(1, 0.2, 0.3), start(2, 0.3, 0.2), start(3, 0.8, 0.4)]
    chosen = resolve_reduction("auto")  # a committed run's legacy value: the fixed default, no case is consulted
    assert chosen["chosen"] == "top" and "no ground truth" in chosen["rule"]
    assert resolve_reduction("mean") == {"chosen": "mean", "configured": "mean", "rule": "configured"}
    with pytest.raises(ValueError, match="active.uncertainty.reduction='median'"):
        resolve_reduction("median")
    assert REDUCTIONS == uncertainty.REDUCTIONS
    use_reduction(starts, "mean")
    assert [s.steps[0].uncertainties["map"] for s in starts] == [0.9, 0.2, 0.3, 0.8]


def test_the_default_reduction_is_fixed_and_committed_auto_configs_still_read(tmp_path):
    """A new run gets a fixed reduction; a committed run's ``auto`` reads as that default."""
    import json
    from pathlib import Path

    from pico_lab.active.calibration import REDUCTION_DEFAULT, resolve_reduction

    cfg = compose_config(["+experiment=active", f"paths.output_dir={tmp_path}"])
    assert cfg.active.uncertainty.reduction == REDUCTION_DEFAULT == "top"
    # the committed runs (their calibration.json is tracked; their .hydra/ is not): those made with the former rule
    # say "max AUROC" and their configs ``auto``, which still resolves, to the fixed default; later ones record the
    # configured reduction, the default
    committed = Path(__file__).resolve().parents[1] / "outputs" / "reference" / "active"
    reductions = [env["reduction"] for p in sorted(committed.glob("*/calibration.json"))
                  for env in json.loads(p.read_text()).values()]
    assert {r["rule"].split(" of ")[0] for r in reductions} <= {"max AUROC", "configured"}, reductions
    assert all(r["chosen"] == REDUCTION_DEFAULT for r in reductions if r["rule"] == "configured"), reductions
    assert resolve_reduction("auto")["chosen"] == REDUCTION_DEFAULT
