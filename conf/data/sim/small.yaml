# PiCo-Sim "small" (the default): 6 classes x 48 objects (30 Good, 18 NG) x 6 views x 4 illuminations
# = 6,912 images; split 18 train / 12 + 18 test objects per class (30 test objects). Renders in minutes.
name: small
categories: [Cube, Dice, Ring, Tube, Holder, Car]
good_objects: 30
ng_objects: 18
views: [0, 60, 120, 180, 240, 300]     # turntable angles -> A000, A060, ...
illuminations: [I01, I04, I07, I10]    # soft fill, hard shadow spot, specular glare, coloured mix
seed: 0
image_size: 256
shadow_size: 1024
view_tilt_deg: 1.5
scale_jitter: 0.06
color_jitter: 0.08
color_variants: 1      # one product colour per class (jittered); null = every palette colour
grasp_yaw_deg: 6.0
grasp_tilt_deg: 4.0
min_mask_pixels: 12
min_visible_pixels: 200
defect_retries: 8
png_compression: 1
gl_backend: egl
defects:        # overrides of pico_lab.sim.defects.DefectConfig (calibration v5: ~1.6x the generator's sizes)
  scratch_length_mm: [20.0, 32.0]
  scratch_width_mm: [2.0, 3.0]
  crack_length_mm: [20.0, 34.0]
  crack_width_mm: [1.6, 2.4]
  stain_radius_mm: [8.0, 12.0]
  bump_radius_mm: [7.0, 10.0]
  bump_height_mm: [3.0, 5.0]
cell: {}        # overrides of pico_lab.sim.cell.CellConfig (e.g. {fovy_deg: 16, offsamples: 0})
ik: {}          # overrides of pico_lab.sim.ik.IKConfig (e.g. {position_tol: 1.0e-5})
