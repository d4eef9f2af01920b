"""HANGres, beyond the paper: a residual CNN on the garment's crop, read as a point
map, for the whole trajectory and P(floor) at once; with its blocks and the
camera's rays that turn depth into world points."""

from __future__ import annotations

import torch
from torch import nn

from hangnet.models.nets import N_FRAMES


class ResBlock(nn.Module):
    """Two 3x3 convolutions with batch norm; a 1x1 projection where the shape changes."""

    def __init__(self, c_in: int, c_out: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.shortcut = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False),
                                          nn.BatchNorm2d(c_out))  # fmt: skip

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        return torch.relu(self.bn2(self.conv2(y)) + self.shortcut(x))


class HANGres(nn.Module):
    """Beyond the paper: a residual CNN for the whole trajectory and P(floor) at once.

        crop: `crop` x `crop` pixels centred on the garment (the pixels nearer
              than the empty scene, whose depth the model holds), at full resolution
        area downsample by `downsample` (the mean over d x d pixels)
        -> point map: each pixel's world X, Y, Z (m) and its share of garment
        stem: conv 3x3 x w + batch norm, in float32
        4 residual blocks of stride 2: 2w, 4w, 8w, 16w channels
        1x1 conv to 32 channels, flatten (where things are matters), dense 256
        + 16 keypoints after the second block: softmax-weighted means of the
          point map, so that positions reach the heads at full precision
        heads: trajectory 51 x 3 (linear) and the logit of P(floor)
        with `anchor`: the trajectory is read as offsets from the visible
          garment's centroid (`visible_centroid`), measured at full resolution

    Why a crop: a hanging garment covers a tenth of the image, and its shape
    (which vertex it hangs from, how it lies on the bar) decides the drop.
    The crop spends the network on the garment at the camera's full
    resolution; the point map keeps where the crop was (its X, Y, Z are world
    coordinates), so nothing about the position is lost. The stem runs in
    float32 even under bf16 autocast: bfloat16 has 8 bits of mantissa, so a
    depth of 1-2 m would be rounded to 7.8 mm steps, while the pin's offset
    across the bar, which decides many drops, has a spread of 10 mm.

    Why an anchor: at release the CoM is in plain view, and the centroid of
    the garment's pixels (each weighted by the area it covers) finds it to
    about a centimetre with no learning at all, while a head that must
    carry the absolute position through the dense layers, beside 50 chaotic
    later frames, reads it to 1.5 cm. From the centroid the head only
    learns what the camera cannot see: the cloth behind the bar and in the
    folds.

    With `mirror`, evaluation averages each image's outputs with those of its
    left-right flip, read back as the mirror trial's (Y negated). That is exact
    only where the setup is mirror-symmetric as the camera sees it
    (`sim.symmetry.image_mirror`); training then also flips images at random.
    """

    task = "multi"
    KEYPOINTS = 16

    def __init__(self, input_hw: tuple[int, int], camera: dict, width: int = 16,
                 crop: int = 112, downsample: int = 1, mirror: bool = False,
                 anchor: bool = False, garment_mm: float = 3.0,
                 scene_window: int = 1):  # fmt: skip
        super().__init__()
        h = w = crop // downsample
        if h < 16 or crop > min(input_hw):
            raise ValueError(
                f"a crop of {crop} downsampled by {downsample} does not fit "
                f"images of {input_hw[0]}x{input_hw[1]} (16 to the image's side)"
            )
        self.crop, self.mirror, self.anchor = crop, mirror, anchor
        # The garment is the pixels at least `garment_mm` nearer than the empty
        # scene, taken as its nearest depth over `scene_window` x `scene_window`
        # pixels. 3 mm and 1 pixel suit exact renders; a sensor's noise and its
        # lateral shift of the bar's edges need more (`data.sensors.garment_margin`).
        if garment_mm < 0 or scene_window < 1 or scene_window % 2 == 0:
            raise ValueError("garment_mm must be 0 or more, and scene_window an odd count")
        self.garment_mm, self.scene_window = float(garment_mm), int(scene_window)
        self.downsample = nn.AvgPool2d(downsample) if downsample > 1 else nn.Identity()
        rays, eye = camera_rays(camera, input_hw, margin=crop // 2)
        self.register_buffer("rays", rays, persistent=False)  # [3, H + crop, W + crop]
        self.register_buffer("eye", eye, persistent=False)  # [3]
        axis = torch.tensor(camera["world_from_camera"], dtype=torch.float32)[:3, 2]
        self.register_buffer("axis", axis, persistent=False)  # [3] the optical axis
        # The empty scene's preprocessed depth, set from the dataset (`set_scene`).
        self.register_buffer("scene", torch.ones(input_hw))
        self.stem = nn.Sequential(nn.Conv2d(4, width, 3, 1, 1, bias=False), nn.BatchNorm2d(width))
        widths = [width * 2**k for k in range(5)]
        self.early = nn.Sequential(ResBlock(widths[0], widths[1], 2),
                                   ResBlock(widths[1], widths[2], 2))  # fmt: skip
        self.late = nn.Sequential(ResBlock(widths[2], widths[3], 2),
                                  ResBlock(widths[3], widths[4], 2))  # fmt: skip
        for _ in range(4):
            h, w = (h + 1) // 2, (w + 1) // 2
        self.keypoints = nn.Conv2d(widths[2], self.KEYPOINTS, 1)
        self.reduce = nn.Sequential(nn.Conv2d(widths[4], 32, 1, bias=False), nn.BatchNorm2d(32),
                                    nn.ReLU(), nn.Flatten())  # fmt: skip
        self.dense = nn.Sequential(nn.Linear(32 * h * w, 256), nn.ReLU(), nn.Dropout(0.2))
        self.keypoint_dense = nn.Linear(3 * self.KEYPOINTS, 256)
        self.trajectory_head = nn.Linear(256, N_FRAMES * 3)
        self.floor_head = nn.Linear(256, 1)

    def set_scene(self, scene: torch.Tensor) -> HANGres:
        """The empty scene's depth, preprocessed as the images are [H, W]; held as
        its nearest value over `scene_window` pixels, so computed once, not per image."""
        scene = torch.as_tensor(scene, dtype=torch.float32)
        if self.scene_window > 1:
            pool = nn.functional.max_pool2d
            scene = -pool(-scene[None, None], self.scene_window, 1, self.scene_window // 2)[0, 0]
        self.scene.copy_(scene)
        return self

    def point_map(self, x: torch.Tensor) -> torch.Tensor:
        """Preprocessed depth [N, 1, H, W] -> the garment's crop as [N, 4, S, S], at the
        image's full resolution: world X, Y, Z (m) and 1 where the pixel is garment."""
        garment = x[:, 0] < self.scene - self.garment_mm / 2000.0  # preprocessing halves metres
        rows, cols = self._crop_indices(garment)
        n = torch.arange(x.shape[0], device=x.device)[:, None, None]
        r, c = rows[:, :, None], cols[:, None, :]
        half = self.crop // 2
        depth = nn.functional.pad(x[:, 0], (half, half, half, half), value=1.0)[n, r, c]
        mask = nn.functional.pad(garment.to(x.dtype), (half, half, half, half))[n, r, c]
        rays = self.rays[:, r, c].permute(1, 0, 2, 3)  # [N, 3, S, S]
        points = self.eye[None, :, None, None] + (2.0 * depth[:, None]) * rays
        return torch.cat([points, mask[:, None]], 1)

    def visible_centroid(self, full: torch.Tensor) -> torch.Tensor:
        """The full-resolution point map [N, 4, S, S] -> the centroid [N, 3] of the
        garment's visible surface.

        Each garment pixel counts by the area it covers. On a surface facing
        the camera that is (depth / f)^2 for every pixel, wherever it lies in
        the image (a hanging garment mostly faces this camera), so the weight
        is the depth squared; the depth is the point's distance along the
        optical axis (`rays` have unit depth). Without garment pixels (a
        garment wholly out of the picture) it is the mean point of the crop:
        no information, but a finite place to start from.
        """
        points, mask = full[:, :3], full[:, 3:]
        depth = torch.einsum("nchw,c->nhw", points - self.eye[None, :, None, None], self.axis)
        area = mask * depth[:, None].pow(2)
        total = area.sum((2, 3))
        centroid = (points * area).sum((2, 3)) / total.clamp_min(1e-12)
        return torch.where(total > 0, centroid, points.mean((2, 3)))

    def _crop_indices(self, garment: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Row and column indices [N, S] into the image padded by S/2 on every side:
        the crop centred on the garment's bounding box (the image's centre if none)."""

        def centre(any_along: torch.Tensor) -> torch.Tensor:  # [N, L] bool
            length = any_along.shape[1]
            at = torch.arange(length, device=any_along.device)
            first = torch.where(any_along, at, length).amin(1)
            last = torch.where(any_along, at, -1).amax(1)
            return torch.where(last < 0, length // 2, (first + last) // 2)

        steps = torch.arange(self.crop, device=garment.device)
        rows = centre(garment.any(2))[:, None] + steps  # padded: centre - S/2 + S/2 + k
        cols = centre(garment.any(1))[:, None] + steps
        return rows, cols

    def features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The dense features [N, 256], and the trajectory's base [N, 3]: the visible
        centroid with `anchor`, else zeros."""
        with torch.autocast(x.device.type, enabled=False):
            full = self.point_map(x.float())
            # zeros_like keeps the batch axis symbolic for ONNX export; len() would fix it.
            base = (
                self.visible_centroid(full) if self.anchor else torch.zeros_like(full[:, :3, 0, 0])
            )
            points = self.downsample(full)
            y = torch.relu(self.stem(points))
        mid = self.early(y)
        z = self.dense(self.reduce(self.late(mid)))
        with torch.autocast(x.device.type, enabled=False):
            attention = torch.softmax(self.keypoints(mid.float()).flatten(2), -1)  # [N, K, P]
            grid = nn.functional.adaptive_avg_pool2d(points[:, :3], mid.shape[-2:]).flatten(2)
            keypoints = torch.einsum("nkp,ncp->nkc", attention, grid).flatten(1)
        return z + self.keypoint_dense(keypoints), base

    def heads(self, z: torch.Tensor, base: torch.Tensor) -> dict[str, torch.Tensor]:
        # In float32 under bf16 autocast too: bfloat16 would round a CoM height
        # of 1.3 m to 7.8 mm steps. The heads are two small matrix products.
        with torch.autocast(z.device.type, enabled=False):
            z = z.float()
            trajectory = self.trajectory_head(z).view(-1, N_FRAMES, 3) + base[:, None]
            return {"trajectory": trajectory, "floor_logit": self.floor_head(z).squeeze(1)}

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        if self.training or not self.mirror:
            return self.heads(*self.features(x))
        n = x.shape[0]
        out = self.heads(*self.features(torch.cat([x, x.flip(-1)])))
        flipped = out["trajectory"][n:] * out["trajectory"].new_tensor([1.0, -1.0, 1.0])
        return {"trajectory": (out["trajectory"][:n] + flipped) / 2,
                "floor_logit": (out["floor_logit"][:n] + out["floor_logit"][n:]) / 2}  # fmt: skip


def camera_rays(camera: dict, input_hw: tuple[int, int], margin: int = 0):
    """World directions [3, H + 2m, W + 2m] through pixel centres at unit depth, and
    the eye [3]; `margin` pixels beyond each edge continue the pinhole's rays.

    `camera` is a dataset's camera attribute (docs/dataset.md): depth d along
    the optical axis at pixel (u, v) is the world point eye + d * ray(u, v).
    """
    h, w = input_hw
    if (camera["height"], camera["width"]) != (h, w):
        raise ValueError(f"camera {camera['width']}x{camera['height']} for input {w}x{h}")
    v, u = torch.meshgrid(torch.arange(-margin, h + margin) + 0.5,
                          torch.arange(-margin, w + margin) + 0.5, indexing="ij")  # fmt: skip
    cam = torch.stack([(u - camera["cx"]) / camera["fx"], (v - camera["cy"]) / camera["fy"],
                       torch.ones_like(u)]).double()  # fmt: skip
    pose = torch.tensor(camera["world_from_camera"], dtype=torch.float64)
    rays = torch.einsum("ij,jhw->ihw", pose[:3, :3], cam)
    return rays.float(), pose[:3, 3].float()
