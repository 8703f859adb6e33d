# Everything a run writes goes under output_dir (Hydra's run or job dir).
root_dir: ${pico_lab_home:}   # $PICO_LAB_HOME, else the checkout: the same data and outputs from any directory
outputs_dir: ${paths.root_dir}/outputs
data_dir: ${paths.root_dir}/data
cache_dir: ${oc.env:PICO_LAB_CACHE,${oc.env:HOME}/.cache/pico_lab}
output_dir: ${hydra:runtime.output_dir}
