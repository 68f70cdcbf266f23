"""Video while training (``train.py --video``): world 0 of the training env, ``length`` env steps every
``interval`` iterations, as ``<run>/videos/iteration_<N>.mp4``, and in tensorboard as an animated GIF
(``videos/iteration_<N>`` in its Images tab).

Isaac Lab and mjlab record the same way. Only the recorded steps cost anything: after each of them the
state of world 0 (qpos, qvel) is copied to the host and drawn by MuJoCo's offscreen renderer, off the
device's hot path; the steps of every other iteration run as they would without a video.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import TYPE_CHECKING, Any

from asap_robotics.render import EnvRenderer, video_writer

if TYPE_CHECKING:
    import torch

    from asap_robotics.camera import Camera
    from asap_robotics.env import Env


class TrainingVideo:
    """Wraps ``env.step`` so that every ``interval`` iterations the next ``length`` steps are recorded.

    Args:
        env: The training env (its world 0 is drawn).
        camera: The task's camera.
        folder: Where the mp4 files go (created when the first one starts).
        interval: Iterations from the start of one recording to the start of the next (≥ 1).
        length: Env steps per recording (≥ 1); it may run past the end of its iteration.
        steps_per_iteration: The rollout length (``num_steps_per_env``).
        first_iteration: Iterations already done when training starts (a resume goes on counting).
        on_written: Called with each finished mp4's path and the iteration it started at.
    """

    def __init__(
        self,
        env: Env,
        camera: Camera,
        folder: str,
        interval: int,
        length: int,
        steps_per_iteration: int,
        first_iteration: int = 0,
        width: int = 640,
        height: int = 480,
        on_written: Callable[[str, int], None] | None = None,
    ) -> None:
        if interval < 1 or length < 1:
            raise ValueError(f"video interval and length must be at least 1, got {interval} and {length}")
        self.folder = folder
        self.interval, self.length = interval, length
        self.steps_per_iteration = steps_per_iteration
        self.first_iteration = first_iteration
        self.renderer = EnvRenderer(env, camera, width, height)  # a RenderError here, before any training
        self.fps = 1.0 / env.step_dt
        self.written: list[str] = []
        """The mp4 files finished so far."""
        self.on_written = on_written
        self._steps = 0
        self._frames_left = 0
        self._writer: AbstractContextManager[Any] | None = None
        self._video: Any = None
        self._env_step: Callable[[torch.Tensor], Any] = env.step
        env.step = self._step  # type: ignore[method-assign]

    def _step(self, actions: torch.Tensor) -> Any:
        result = self._env_step(actions)
        if self._frames_left == 0 and self._steps % (self.interval * self.steps_per_iteration) == 0:
            self._start(self.first_iteration + self._steps // self.steps_per_iteration)
        self._steps += 1
        if self._frames_left > 0:
            self._video.append_data(self.renderer.frame())
            self._frames_left -= 1
            if self._frames_left == 0:
                self._finish()
        return result

    def _start(self, iteration: int) -> None:
        path = os.path.join(self.folder, f"iteration_{iteration}.mp4")
        self._writer = video_writer(path, fps=self.fps, quality=5.0)
        self._video = self._writer.__enter__()
        self._path, self._iteration = path, iteration
        self._frames_left = self.length

    def _finish(self) -> None:
        assert self._writer is not None
        self._writer.__exit__(None, None, None)
        self._writer = self._video = None
        self.written.append(self._path)
        if self.on_written is not None:
            self.on_written(self._path, self._iteration)

    def close(self) -> None:
        """Finish a recording that training stopped in the middle of, and free the renderer."""
        if self._writer is not None:
            self._finish()
            self._frames_left = 0
        self.renderer.close()


def tensorboard_gif(writer: Any, tag: str, video: str, step: int, fps: float, shrink: int = 2) -> None:
    """Add the mp4 ``video`` to a tensorboard ``SummaryWriter`` as an animated GIF image at ``step``.

    torch's ``add_video`` would make the same GIF through moviepy 1.x, which this project does not depend
    on; the frames are read back with imageio, shrunk ``shrink`` times on each side, encoded by Pillow and
    written as the image summary ``add_video`` writes.
    """
    import imageio.v3 as iio
    from PIL import Image
    from tensorboard.compat.proto.summary_pb2 import Summary

    frames = [Image.fromarray(frame[::shrink, ::shrink]) for frame in iio.imiter(video)]
    buffer = io.BytesIO()
    frames[0].save(
        buffer, format="GIF", save_all=True, append_images=frames[1:], duration=1000.0 / fps, loop=0
    )
    image = Summary.Image(
        height=frames[0].height, width=frames[0].width, colorspace=3, encoded_image_string=buffer.getvalue()
    )
    # SummaryWriter's own add_* methods write through this file writer.
    writer._get_file_writer().add_summary(Summary(value=[Summary.Value(tag=tag, image=image)]), step)
