# zero123star_sifr_fast with the built-in shelf prior: runs on a CPU with no downloads.
base: zero123star_sifr_fast
guidance: builtin
prior:
  start: 30
