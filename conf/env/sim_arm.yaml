# The PiCo-Sim robot cell in closed loop: mink IK + position actuators through physics, rendered live.
_target_: plugins.envs.sim_arm.SimArmEnv
angles: null             # null: the data set's capture views + per_gap interpolations between them
per_gap: 1               # A000, A060, ... -> also A030, A090, ... (12 candidate poses)
tilts: [[0.0, 0.0]]      # tilt offsets (deg) on top of the object's grasp tilt
max_tilt_deg: null       # null: 3 x data.sim.view_tilt_deg (the training jitter)
rigs: [I04, I07]         # the light per case: the data set's hard spotlight and glare rigs, which its detectors
                         # were trained under (outputs/reference/active_survey: there turning the object helps);
                         # X01 / X02 (never trained on) are the unseen-light study's; "I01+I07": both on
categories: null         # null: every class the model was trained on
object_seed: 1000        # seed namespace of the case objects (never the data set's seed)
criteria:                # pico_lab.active.hard_cases.HardCaseCriteria (fixed before any model runs; part of
                         # the case cache key, so cached cases made under other criteria are never reused)
  saturation_level: 250  # a pixel with any channel or its luma >= this is saturated (pico_lab/sim/well_lit.py)
  brightness_floor: 10.0 # luma below this: too dark to carry the defect (absolute floor)
  shadow_irradiance: 0.1 # in shadow: white-albedo direct irradiance < this share of the key light's
                         # (orientation to the light and occluders, never the surface's colour)
  well_lit_pixels: 200   # solvable: some candidate pose shows at least this many well-lit defect pixels
  washed_out_fraction: 0.5  # washed out (kind washed_out): >= this share of the visible defect not well lit
  hidden_pixels: 20      # fewer visible defect pixels: hidden (kind hidden)
  object_glare_fraction: 0.03   # normal object (kind nuisance): this share of its pixels saturated ...
  object_shadow_fraction: 0.3   # ... or this share dark or in shadow
defect_type_shares: null # share per defect type of the defective cases; null: the data set's own proportions
                         # (its manifest's NG objects of these classes; no manifest: the sampler's)
max_objects_per_case: 20 # give up after surveying this many objects per wanted case
move_seconds: 6.0        # physics budget of one move
joint_tolerance: 2.0e-3  # rad: settled when every joint is this close to its target ...
speed_tolerance: 1.0e-2  # rad/s: ... and this slow
orientation_tolerance_deg: 1.0   # a settled move counts as reached within these errors
position_tolerance_mm: 5.0
hold_seconds: 0.2        # physics after the case set-up so the grasp settles
sim: null                # null: the checkpoint's data.sim (same cell, objects and lights as training)
surface_points: 1500     # points on the class's defect-free template: the evidence-seeking surface model
