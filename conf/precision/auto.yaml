# @package _global_
# precision=auto (default): bf16 where the hardware runs it natively (CPU flag amx_bf16 or avx512_bf16; a CUDA GPU
# of compute capability >= 8.0 when trainer is not cpu), else fp32 (pico_lab/hardware.py). The chosen value, not
# the word auto, is what backbone/ and trainer/ put into the composed config. Adds no key itself.
