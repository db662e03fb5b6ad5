"""Planners over a SceneEstimate: one-shot sequential declutter, sampling-based MPC for retrieval."""
