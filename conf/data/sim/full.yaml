# PiCo-Sim "full" (M2AD-like counts): 10 classes x 100 objects (70 Good, 30 NG) x 12 views x 10
# illuminations = 120,000 images. Hours on 2 CPU cores; resumable.
defaults:
  - small
  - _self_

name: full
categories: [Bird, Car, Cube, Dice, Doll, Holder, Motor, Ring, Teapot, Tube]
good_objects: 70
ng_objects: 30
views: [0, 30, 60, 90, 120, 150, 180, 210, 240, 270, 300, 330]
illuminations: [I01, I02, I03, I04, I05, I06, I07, I08, I09, I10]
