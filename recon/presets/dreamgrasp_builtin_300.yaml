# The former dreamgrasp_builtin_fast (until the belief-init schedule replaced it): dreamgrasp_fast with the
# built-in shelf prior, 300 coarse iterations from the visual hull + 300 refinement iterations. 85-120 s on the
# 4-object scene of benchmarks/recon_time.py on 2 cores; kept to compare against.
base: dreamgrasp_fast
guidance: builtin
prior:
  start: 30
instance_guidance: builtin
