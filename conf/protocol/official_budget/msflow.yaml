# cool-xuan/msflow default.py: meta_epochs 25 x sub_epochs 4 = 100 epochs (of batch 8 there; here 16 images a
# step, so the same images seen in half the steps).
official_budget:
  max_epochs: 100
  max_steps: -1
