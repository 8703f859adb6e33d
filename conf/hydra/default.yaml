# Single runs:  outputs/runs/<experiment>/<timestamp>/
#               task=predict: outputs/predict/<timestamp>/, task=export: outputs/export/<timestamp>/ (not runs of an
#               experiment: pico_lab.configs.TASK_FOLDERS)
# Sweeps:       outputs/multirun/<experiment>/<timestamp>/<override_dirname>/
# The timestamp has microseconds: two runs started in the same second get their own folders, and the names still
# sort by start time (resume=true continues the newest unfinished run: pico_lab/runs.py).
run:
  dir: ${paths.outputs_dir}/${pico_lab_run_folder:${task},${experiment_name}}/${now:%Y-%m-%d_%H-%M-%S.%f}
sweep:
  dir: ${paths.outputs_dir}/multirun/${experiment_name}/${now:%Y-%m-%d_%H-%M-%S.%f}
  subdir: ${pico_lab_job_dirname:${hydra.job.override_dirname}}   # shortened with a hash past 255 bytes
job:
  chdir: false
  config:
    override_dirname:
      kv_sep: "="
      item_sep: ","
      # not part of what a job computes, so not of its folder name (resume=true finds the same job folder)
      exclude_keys: [hydra.sweep.dir, hydra.run.dir, paths.root_dir, paths.outputs_dir, reuse.from, reuse.ignore, resume]
