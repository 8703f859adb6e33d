# PiCo's official code is not public; it builds on Dinomaly, so it takes Dinomaly's 10,000 iterations of 16 images.
official_budget:
  max_epochs: -1
  max_steps: 10000
