# INP-Former's INP coherence loss: mean over tokens of min_k (1 - cos(token, INP_k)).
_target_: baselines.inpformer.losses.INPCoherence
weight: 0.2
