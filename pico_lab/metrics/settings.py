"""``EvaluationSettings``: every choice of the evaluation protocol, declared once.

The evaluator (``callbacks.evaluator`` in ``conf/callbacks/default.yaml``) builds it from its YAML keys,
``predictions/meta.json`` stores it, ``task=report`` reads it back, and :func:`~pico_lab.metrics.suite.m2ad_suite`
builds its metrics from it. The defaults are M2AD's official evaluation (docs/design.md "Evaluation").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

from pico_lab.errors import ConfigError, did_you_mean


@dataclass(frozen=True)
class EvaluationSettings:
    """Every choice of the evaluation protocol (defaults: M2AD's official evaluation)."""

    pixel: bool = True  # P-AUROC, AUPRO (fused views) and pixel-level metrics
    legacy_aupro: bool = True  # also M2AD's official 200-threshold AUPRO
    per_image: bool = True  # image-/pixel-level metrics without view fusion
    fpr_limit: float = 0.3  # AUPRO integration limit (normalised by it)
    legacy_steps: int = 200  # thresholds of the legacy AUPRO
    connectivity: int = 2  # defect regions: 2 = 8-neighbourhood, 1 = 4-neighbourhood
    object_reduction: str = "mean"  # object score from image scores: mean | geometric
    bootstrap_samples: int = 1000  # 95 % intervals (0: off)
    confidence: float = 0.95
    seed: int = 0

    @classmethod
    def from_mapping(cls, values: object, where: str, error: type[ValueError] = ConfigError) -> EvaluationSettings:
        """The settings ``values`` holds (missing keys keep their defaults), else one ``error`` line starting
        with ``where`` (e.g. ``callbacks.evaluator``): not a mapping, an unknown key, or a value of the wrong type."""
        if not isinstance(values, Mapping):
            raise error(f"{where} is a {type(values).__name__}; expected a mapping")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for key, value in values.items():
            if key not in fields:
                raise error(f"{where}.{key} is not an evaluation setting{did_you_mean(str(key), fields)}; "
                            f"known: {sorted(fields)}")
            kind = type(fields[key].default)
            if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
                if not (kind is float and isinstance(value, int) and not isinstance(value, bool)):
                    raise error(f"{where}.{key}={value!r} is a {type(value).__name__}; expected {kind.__name__}")
        return cls(**values)
