# PiCo's official code is not public; it builds on Dinomaly, so it takes Dinomaly's schedule.
defaults:
  - dinomaly
