"""Reconstruction-based perception: two RGB views -> `recon.reconstruct` -> one mesh and hull per instance."""

from __future__ import annotations

from dataclasses import replace

from agents.perception.geometry import region_box
from agents.perception.scene import InstanceEstimate, LostInstance, SceneEstimate
from agents.perception.views import carved_points, recon_input
from agents.perception.visibility import UNSEEN_MARGIN, grow_unseen, seen_faces, seen_fraction, with_alternatives


class ReconPerception:
    """The DreamGrasp interface: the observation's masks and the env's labels are recon's input (as the
    paper does in simulation), or, on `obs_mode="rgb"`, the masks and labels `segmenter` (default
    `ShelfSegmenter`) finds in the two images; the shelf's inner space is the workspace. Instances recon could not
    separate or lost, or whose mesh cannot be planned with, are listed in `SceneEstimate.lost_instances`
    with the reason and the box their masks allow (the planners keep out of it), never silently dropped. The last
    reconstruction is kept in `last` (timings, backend, Gaussians) for logs and pictures.

    What the views did not see is reported (`agents.perception.visibility`): each instance's `seen_faces`
    (grasps on seen surface are preferred) and a hull grown by `unseen_margin` where no view saw it, and
    over the other shapes the prior found the views allow.

    recon works on canonical ids (`recon_input`), so the same scene named differently is the same reconstruction
    and the same plan; the returned scene is keyed by the observation's ids again (the env's with masks), in
    the canonical order. `last` is the reconstruction renamed the same way (`Reconstruction.renamed`), so no
    consumer sees a canonical id; `last_input` is recon's input, in canonical ids.

    `preset`: a preset name or YAML path (with `overrides` merged), or a resolved `recon.ReconConfig`.
    """

    def __init__(
        self,
        preset="cgc",
        overrides: dict | None = None,
        progress: bool = False,
        segmenter=None,
        unseen_margin: float = UNSEEN_MARGIN,
    ) -> None:
        import copy

        from recon import ReconConfig, load_preset

        if isinstance(preset, ReconConfig):  # resolved already (an EpisodeSpec's): overrides belong in it
            if overrides:
                raise ValueError("ReconPerception: overrides go with a preset name, not a resolved ReconConfig")
            self.config = copy.deepcopy(preset)
        else:
            self.config = load_preset(preset, overrides)  # fails now, with the list of presets, if unknown
        self.name = f"recon:{self.config.name}"
        self.progress = progress
        self.segmenter = segmenter  # used only when the observation has no masks (obs_mode="rgb")
        self.unseen_margin = unseen_margin
        self.last = None
        self.last_input = None

    def perceive(self, obs: dict, info: dict) -> SceneEstimate:
        from recon import reconstruct

        if "masks" not in obs and self.segmenter is None:
            from agents.perception.segmentation import ShelfSegmenter

            self.segmenter = ShelfSegmenter()  # kept: its empty-shelf render serves every decision
        given = recon_input(obs, info, self.segmenter)
        self.last_input = given
        result = reconstruct(
            given.views, given.labels, given.workspace, self.config, progress=self.progress, shared_ids=True
        )
        self.last = result.renamed(given.source_ids)
        instances, lost, alternatives = {}, {}, {}
        for inst in result.instances:
            if inst.id not in given.labels:
                continue
            if inst.lost:
                lost[inst.id] = self._lost(given, inst.id, "reconstruction lost it")
            else:
                instances[inst.id] = InstanceEstimate(inst.id, inst.label, inst.mesh, inst.hull)
                alternatives[inst.id] = inst.alternatives
        for i in given.labels:
            if i not in instances and i not in lost:
                lost[i] = self._lost(given, i, "reconstruction returned no instance for it")
        scene = SceneEstimate(instances, source=self.name, lost_instances=lost).checked()
        for i, inst in scene.instances.items():
            faces = seen_faces(inst.mesh, i, given.views)
            hull = with_alternatives(grow_unseen(inst.hull, i, given.views, self.unseen_margin), alternatives.get(i))
            scene.instances[i] = replace(
                inst, hull=hull, seen_faces=faces, seen_fraction=seen_fraction(inst.mesh, faces)
            )
        for i, gone in scene.lost_instances.items():  # a mesh the planners cannot use: keep out of its hull
            if gone.region is None:
                scene.lost_instances[i] = self._lost(given, i, gone.reason)
        return scene.renamed(given.source_ids)

    def segmented_views(self, obs: dict, info: dict):
        """The views as the last `perceive` segmented them, in the ids its scene is keyed by (target resolution)."""
        from agents.perception.target import views_from_masks
        from agents.perception.views import renamed_masks

        given = self.last_input if self.last_input is not None else recon_input(obs, info, self.segmenter)
        views = views_from_masks(obs, info, renamed_masks(given.views["masks"], given.source_ids))
        views.labels = {given.source_id(i): label for i, label in given.labels.items()}
        return views

    @staticmethod
    def _lost(given, instance_id: int, reason: str) -> LostInstance:
        return LostInstance(instance_id, reason, region_box(carved_points(given, instance_id)))
