# @package _global_
# precision=fp32: every backbone and the trainer in fp32, whatever the hardware. Adds no key itself.
