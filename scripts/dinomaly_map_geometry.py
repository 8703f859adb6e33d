"""task=test of a checkpoint with anomalib's map geometry swapped into our pipeline's predict (a check, not code):
each token map upsampled to the input size with align_corners=True (anomalib's calculate_anomaly_maps), then to
the mask size (bilinear, as anomalib's adapter does), then our sigma-4 smoothing and top-1 % score.
Usage: python scripts/dinomaly_map_geometry.py <overrides of python -m pico_lab task=test ...> (run at 3dc2b23,
before the pipeline adopted this geometry in 4b9ff97; its outputs: outputs/reference/dinomaly_vs_anomalib_ramp/
map_geometry/)."""

import torch
import torch.nn.functional as F

from pico_lab.__main__ import cli
from pico_lab.models import pipeline
from pico_lab.models.base import top_k_mean


def predict(self, batch):
    outputs = self(batch)
    gh, gw = outputs["grid"]
    distances = [
        1 - F.cosine_similarity(e.float(), d.float(), dim=-1)
        for e, d in zip(outputs["encoder_groups"], outputs["decoder_groups"])
    ]
    token_map = torch.stack(distances).mean(dim=0).reshape(-1, 1, gh, gw)
    size = batch["mask"].shape[-2:] if "mask" in batch else batch["image"].shape[-2:]
    at_input = F.interpolate(token_map, size=outputs["image"].shape[-2:], mode="bilinear", align_corners=True)
    anomaly_map = pipeline.gaussian_smooth(
        F.interpolate(at_input, size=size, mode="bilinear", align_corners=False), self.blur_sigma
    )
    return {
        "anomaly_map": anomaly_map,
        "pred_score": top_k_mean(anomaly_map, self.score_fraction),
        "uncertainty": anomaly_map.flatten(1).mean(dim=1),
    }


if __name__ == "__main__":
    pipeline.CanonicalizationPipeline.predict = predict
    cli()
