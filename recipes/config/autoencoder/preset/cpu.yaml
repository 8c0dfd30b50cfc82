# @package _global_
# A laptop-CPU run: ~5 minutes on 2 cores.
preset_name: cpu
