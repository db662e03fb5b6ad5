# dreamgrasp with the built-in shelf prior (recon.priors.shelf) in place of the diffusion weights:
# runs on a CPU with no downloads.
base: dreamgrasp
guidance: builtin
instance_guidance: builtin
