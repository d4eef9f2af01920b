"""Depth images from a real camera, brought to a model's camera and predicted.

A model has only seen images of the camera it was trained with. A real
camera may differ in its intrinsics (`reproject` remaps the pixels) and in
its pose (`align_to_model` meshes the garment and renders it from the
training camera). `CameraFit` does whichever of the two the caller knows
about; `predict_files` reads depth files through it into the rows that
`hangnet predict` prints.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from hangnet.errors import HangnetError
from hangnet.models.background import model_empty_scene, on_model_scene
from hangnet.models.depth_input import as_batch, check_plausible, read_depth_file
from hangnet.models.predict_text import describe
from hangnet.models.reproject import (
    align_to_model,
    model_intrinsics,
    read_camera_pose,
    read_intrinsics,
    reproject,
)


class CameraFit:
    """Depth images of a camera (`intrinsics`, `camera_pose`) as the camera that
    `model`'s training images came from would have taken them.

    `intrinsics`: the images' fx, fy, cx, cy (and width, height), a JSON file's
    path (OpenCV's convention, `read_intrinsics`) or a dict as `read_intrinsics`
    returns it (hangnet's convention); None: the model's camera's. `camera_pose`:
    where the camera stood in the hanger's frame, [4, 4] world from camera, or a
    JSON file's path (`read_camera_pose`); None: the model's camera's pose.
    `background`: that camera's picture of the scene with no garment and no
    robot, uint16 mm [H, W] or a depth file's path (models/background.py);
    None: the model's simulated scene stands behind the garment. With none of
    them, images pass through unchanged.
    """

    def __init__(self, model, intrinsics: str | Path | dict | None = None,
                 camera_pose: str | Path | np.ndarray | None = None,
                 background: str | Path | np.ndarray | None = None):  # fmt: skip
        self.model = model
        self.background = _background(background)
        self.source = _intrinsics(intrinsics)
        # Read (and checked) even beside a pose: the model must name its camera.
        self.target = model_intrinsics(model) if self.source is not None else None
        self.pose = _camera_pose(camera_pose)

    def __call__(self, depth_mm: np.ndarray, name: str = "the image") -> np.ndarray:
        """uint16 mm [H, W] or [N, H, W] of this camera -> the model's camera's."""
        if self.pose is not None:
            return align_to_model(depth_mm, self.model, self.pose, self.source, self.background)
        background = self.background
        if self.source is not None:
            depth_mm = reproject(depth_mm, self.source, self.target)
            if background is not None:
                background = reproject(background, self.source, self.target)
        if background is not None:
            return on_model_scene(depth_mm, background, self.model, name)
        return depth_mm


def _intrinsics(intrinsics: str | Path | dict | None) -> dict | None:
    return read_intrinsics(intrinsics) if isinstance(intrinsics, str | Path) else intrinsics


def _background(background: str | Path | np.ndarray | None) -> np.ndarray | None:
    if isinstance(background, str | Path):
        return read_depth_file(background)
    return None if background is None else np.asarray(background)


def _camera_pose(pose: str | Path | np.ndarray | None) -> np.ndarray | None:
    return read_camera_pose(pose) if isinstance(pose, str | Path) else pose


def predict_files(model, files: Iterable[str | Path], fit: CameraFit,
                  errors: str = "raise") -> Iterator[dict]:  # fmt: skip
    """One row per image (`predict_text.describe`'s, with its "file" first), each file
    read, fitted to the model's camera, checked (`check_plausible`) and predicted as
    the rows are asked for. An .npy stack's images are named FILE[i]. A file that
    cannot be predicted raises its HangnetError, or with `errors="row"` gives the
    row {"file", "error"} and the files after it go on."""
    scene = model_empty_scene(model)
    for path in files:
        try:
            depth = as_batch(fit(read_depth_file(path), str(path)), model.input_hw, str(path))
            check_plausible(depth, scene, str(path))
            result = model.predict_mm(depth)
        except HangnetError as exc:
            if errors != "row":
                raise
            yield {"file": str(path), "error": str(exc)}
            continue
        for i, row in enumerate(describe(result)):
            name = str(path) if len(result[next(iter(result))]) == 1 else f"{path}[{i}]"
            yield {"file": name, **row}


def predict(model, files: Iterable[str | Path], *, intrinsics: str | Path | dict | None = None,
            camera_pose: str | Path | np.ndarray | None = None,
            background: str | Path | np.ndarray | None = None,
            errors: str = "raise") -> Iterator[dict]:  # fmt: skip
    """Predict from depth files (`hangnet predict`): one row per image, with its
    "file", "text" (the line the command prints) and by task "label" and
    "p_floor", "com" and "t", or "trajectory". `model`: a directory or a loaded
    image model. A 16-bit PNG is millimetres; an .npy is float metres or uint16
    millimetres, and may hold a stack [N, H, W] (rows "FILE[i]"). Images from
    a camera of other `intrinsics` or at another `camera_pose` are first
    brought to the model's camera (`CameraFit`, docs/real-camera.md); with
    that camera's `background` (the scene captured without garment or robot),
    whatever else it sees behind the garment is replaced by the model's scene. Rows come
    as the files are read, so a bad file (not millimetres, no garment in view,
    `depth_input.check_plausible`) raises when it is reached; with
    `errors="row"` it gives the row {"file", "error"} instead.

    >>> rows = predict("pretrained/paper-classify", ["pretrained/examples/hanged-3.png"])
    >>> [(row["file"], row["label"]) for row in rows]
    [('pretrained/examples/hanged-3.png', 'hanged')]
    """
    loaded = _image_model(_loaded(model))
    fit = CameraFit(loaded, intrinsics, camera_pose, background)
    return predict_files(loaded, files, fit, errors)


def align_depth(depth_mm: np.ndarray, model, *, intrinsics: str | Path | dict | None = None,
                camera_pose: str | Path | np.ndarray | None = None,
                background: str | Path | np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """A depth image (uint16 mm, [H, W] or [N, H, W]) of a camera of `intrinsics` at
    `camera_pose` (as for `predict`), as the camera that `model` (a directory or a
    loaded model) was trained with would have taken it: what `predict` feeds it.

    >>> import hangnet
    >>> from hangnet.sim.camera import Camera
    >>> pose = Camera.from_config(hangnet.preset("paper").camera).world_from_camera.copy()
    >>> pose[:3, 3] += [0.02, 0.0, 0.01]  # the camera 2 cm to the side and 1 cm up
    >>> depth_mm = read_depth_file("pretrained/examples/hanged-3.png")
    >>> align_depth(depth_mm, "pretrained/paper-classify", camera_pose=pose).shape
    (240, 320)
    """
    loaded = _image_model(_loaded(model))
    return CameraFit(loaded, intrinsics, camera_pose, background)(depth_mm)


def _image_model(model):
    """`model`, refused in one line where it reads no images (a state model)."""
    if getattr(model, "task", None) == "state":
        raise HangnetError(
            f"{model.directory} is a state model: it rates a grasp and a release point, not a "
            "depth image; give an image model (hangnet plan uses state models)"
        )
    return model


def _loaded(model):
    """A model from itself or its directory."""
    from hangnet.models.files import load_model

    return load_model(model) if isinstance(model, str | Path) else model
