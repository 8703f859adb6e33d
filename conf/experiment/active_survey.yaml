# @package _global_
# The lighting survey of the active cell (pico_lab/active/survey.py), made from ground truth before any
# detector scores a case: every defective object of the data set x each of its lights x each reachable
# candidate pose of the arm -> defect pixels, washed-out share, well-lit defect pixels, and the rule
# "use the data set's own lights" (survey.json, survey.md, pairs.csv.gz, poses.csv.gz in survey.out_dir).
#   python -m pico_lab +experiment=active_survey
#   python -m pico_lab +experiment=active_survey survey.objects_per_category=3   # a deterministic subset
defaults:
  - /env@survey.env: sim_arm      # the cell's candidate poses and the hard-case criteria (the same as the cases')
  - override /data: pico_sim
  - _self_

task: active_survey
experiment_name: active_survey
survey:
  out_dir: ${paths.outputs_dir}/reference/active_survey
  lights: null                 # null: the data set's illuminations (data.sim.illuminations); e.g. [I01, ..., I10]
  categories: null             # null: every class of the data set
  objects_per_category: null   # null: every NG object; N: the first N of each class
  split_shadows: true          # also render without shadows to tell attached from cast shadow (1 render more)
  rule:
    lights: [I04, I07]         # the pairs under these lights decide ...
    min_share: 0.2             # ... the data set's lights serve when at least this share shows the case
