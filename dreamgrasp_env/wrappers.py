"""Gymnasium wrappers for the shelf envs.

`RecordVideo` is Gymnasium's, plus the frames an env made with `render_substeps=N` renders inside each step
(one every N physics steps), so the video shows the arm moving rather than one frame per pick-and-place:

    env = gym.make("DreamGrasp/ShelfDeclutter-v1", render_mode="rgb_array", render_substeps=24)
    env = RecordVideo(env, "videos", episode_trigger=lambda e: True)

It needs moviepy (the `video` extra: `pip install 'dreamgrasp[video]'`). The video's frame rate is the env's
`metadata["render_fps"]`, which `render_substeps` sets to the physics rate over N (real time).
"""

from __future__ import annotations

from gymnasium.wrappers import RecordVideo as _GymRecordVideo


class RecordVideo(_GymRecordVideo):
    """Gymnasium's RecordVideo that also records the env's `substep_frames` of each step, before its last frame."""

    def _capture_frame(self) -> None:
        if self.recording:
            self.recorded_frames.extend(getattr(self.env.unwrapped, "substep_frames", None) or [])
        super()._capture_frame()
