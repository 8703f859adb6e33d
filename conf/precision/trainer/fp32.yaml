# The trainer's precision when the run's precision is fp32 (selected by conf/config.yaml's defaults list).
precision: 32
