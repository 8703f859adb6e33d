# The PiCo-Sim robot cell in closed loop: mink IK + position actuators through physics, rendered live.
_target_: pico_lab.active.sim_arm.SimArmEnv
angles: null             # null: the data set's capture views + per_gap interpolations between them
per_gap: 1               # A000, A060, ... -> also A030, A090, ... (12 candidate poses)
tilts: [[0.0, 0.0]]      # tilt offsets (deg) on top of the object's grasp tilt
max_tilt_deg: null       # null: 3 x data.sim.view_tilt_deg (the training jitter)
rigs: [X01, X02]         # adversarial light per case: extreme glare, deep shadow (never trained on; "I01+I07": both on)
categories: null         # null: every class the model was trained on
object_seed: 1000        # seed namespace of the case objects (never the data set's seed)
criteria: {}             # overrides of pico_lab.active.hard_cases.HardCaseCriteria
max_objects_per_case: 20 # give up after surveying this many objects per wanted case
move_seconds: 6.0        # physics budget of one move
joint_tolerance: 2.0e-3  # rad: settled when every joint is this close to its target ...
speed_tolerance: 1.0e-2  # rad/s: ... and this slow
orientation_tolerance_deg: 1.0   # a settled move counts as reached within these errors
position_tolerance_mm: 5.0
hold_seconds: 0.2        # physics after the case set-up so the grasp settles
sim: null                # null: the checkpoint's data.sim (same cell, objects and lights as training)
surface_points: 1500     # points on the class's defect-free template: the evidence-seeking surface model
reference_rig: I01        # neutral light the ground-truth survey compares with (attached shadow vs dark surface)
