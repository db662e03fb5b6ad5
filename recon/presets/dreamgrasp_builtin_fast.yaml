# dreamgrasp_fast with the built-in shelf prior: runs on a CPU with no downloads.
base: dreamgrasp_fast
guidance: builtin
prior:
  start: 30
instance_guidance: builtin
