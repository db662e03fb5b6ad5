"""Ground-truth perception: the upper bound every other perception is compared to."""

from __future__ import annotations

from agents.perception.scene import InstanceEstimate, SceneEstimate


class OraclePerception:
    """Ground-truth meshes from the simulator (`env.unwrapped.ground_truth()`).

    Grasps are sampled on the visual mesh; the fingers' clearance is checked against the
    simulator's collision pieces (which fill shallow concavities), as a real oracle would know them.
    """

    name = "oracle"

    def __init__(self, env) -> None:
        self.env = env.unwrapped

    def perceive(self, obs: dict, info: dict) -> SceneEstimate:
        gt = self.env.ground_truth()
        instances = {i: InstanceEstimate(i, t.label, t.mesh, t.mesh.convex_hull) for i, t in gt.instances.items()}
        return SceneEstimate(instances, source=self.name)

    def segmented_views(self, obs: dict, info: dict):
        """The simulator's instance masks of the views (the oracle's ids are the simulator's), true labels."""
        from agents.perception.target import views_from_masks

        views = views_from_masks(obs, info, self.env.instance_masks())
        views.labels = {i: t.label for i, t in self.env.ground_truth().instances.items()}
        return views
