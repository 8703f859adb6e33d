# tientrandinh/Revisiting-Reverse-Distillation main.py sets epochs per MVTec class (10 to 300: carpet/leather 10,
# wood 100, hazelnut/metal_nut 160, bottle/pill 200, cable 240, grid/tile 260, screw/toothbrush 280,
# capsule/transistor/zipper 300) and has no unified setting: the median over its 15 classes, 240 epochs.
official_budget:
  max_epochs: 240
  max_steps: -1
