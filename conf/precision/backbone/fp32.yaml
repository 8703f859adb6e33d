# A backbone's precision when the run's precision is fp32 (selected by conf/backbone/*.yaml's defaults list).
precision: fp32
