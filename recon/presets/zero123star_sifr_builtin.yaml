# zero123star_sifr with the built-in shelf prior (recon.priors.shelf) in place of the diffusion weights:
# runs on a CPU with no downloads.
base: zero123star_sifr
guidance: builtin
