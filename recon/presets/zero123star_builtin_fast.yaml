# zero123star_fast with the built-in shelf prior: runs on a CPU with no downloads.
base: zero123star_fast
guidance: builtin
prior:
  start: 30
