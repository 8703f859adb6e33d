# PatchCore is training-free: one pass over the training images fits its memory banks.
official_budget:
  max_epochs: 1
  max_steps: -1
