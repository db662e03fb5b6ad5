"""Priors behind the Guidance hook: the built-in shelf prior, Zero123 and text score distillation."""
