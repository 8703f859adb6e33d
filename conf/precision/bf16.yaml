# @package _global_
# precision=bf16: bf16 backbones and a bf16-mixed trainer, whatever the hardware (emulated, so slow, on a CPU without
# amx_bf16/avx512_bf16: the run warns). Adds no key itself.
