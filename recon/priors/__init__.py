"""The priors behind the `Guidance` interface (`base`): the built-in shelf prior (`shelf`, its belief geometry
in `beliefs`), Zero123 and text score distillation (`zero123`, `text`, sharing `sds`), and random-weight model
folders for tests and benchmarks (`random_weights`). `recon.guidance.make_guidance` picks one by name."""
