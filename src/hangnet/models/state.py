"""The state model: P(floor) from where the garment is held, with no image at all.

In simulation the pin vertex and the pin location decide the released
garment (the free-hanging shape is the vertex's, lowered onto the pin), and
the released garment decides the outcome up to the drop's own chaos. So a
model of (pin vertex, pin location) is the perception-free upper bound for
the image models, and the planner's tool: where should a garment held by a
known vertex be released?

Input: each trial in its canonical mirror form (`sim/symmetry.py`: the
paper's hanger and towel are symmetric, so four trials are one), the vertex
as a learned embedding beside its rest coordinates, and the pin location
standardised by the sampling distribution. Network: an MLP of three SiLU
layers. The mirror maps and the standardisation are buffers of the module,
so a model file alone predicts.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

HIDDEN = 256
EMBEDDING = 32


class HANGstate(nn.Module):
    """P(floor | pin vertex, pin location): the logit, from canonical inputs."""

    task = "state"

    def __init__(self, n_vertices: int, n_mirrors: int = 1):
        super().__init__()
        self.embedding = nn.Embedding(n_vertices, EMBEDDING)
        self.mlp = nn.Sequential(
            nn.Linear(EMBEDDING + 5, HIDDEN), nn.SiLU(),
            nn.Linear(HIDDEN, HIDDEN), nn.SiLU(),
            nn.Linear(HIDDEN, HIDDEN), nn.SiLU(),
            nn.Linear(HIDDEN, 1),
        )  # fmt: skip
        # Set from the dataset by `configure`; saved with the weights.
        self.register_buffer("rest_xy", torch.zeros(n_vertices, 2))  # vertex rest XY / extent
        self.register_buffer("mirror_signs", torch.ones(n_mirrors, 2))  # (sx, sy) per mirror
        self.register_buffer("mirror_perms", torch.arange(n_vertices).repeat(n_mirrors, 1))
        self.register_buffer("xyz_mean", torch.zeros(3))
        self.register_buffer("xyz_scale", torch.ones(3))

    def configure(self, rest_xy, mirrors: dict, xyz_mean, xyz_scale) -> HANGstate:
        """The garment's rest layout, the setup's mirrors and the sampling's scale."""
        extent = np.abs(rest_xy).max() or 1.0
        self.rest_xy.copy_(torch.as_tensor(rest_xy / extent, dtype=torch.float32))
        self.mirror_signs.copy_(torch.tensor(list(mirrors), dtype=torch.float32))
        self.mirror_perms.copy_(torch.as_tensor(np.stack(list(mirrors.values()))))
        self.xyz_mean.copy_(torch.as_tensor(xyz_mean, dtype=torch.float32))
        scale = np.where(np.asarray(xyz_scale) > 0, xyz_scale, 1.0)
        self.xyz_scale.copy_(torch.as_tensor(scale, dtype=torch.float32))
        return self

    def mirrors(self) -> dict:
        signs = self.mirror_signs.long().tolist()
        return {tuple(s): p.numpy() for s, p in zip(signs, self.mirror_perms.cpu())}

    def forward(self, vertex: torch.Tensor, xyz: torch.Tensor) -> dict[str, torch.Tensor]:
        """vertex [N] long and xyz [N, 3] metres, both already canonical."""
        z = (xyz - self.xyz_mean) / self.xyz_scale
        features = torch.cat([self.embedding(vertex), self.rest_xy[vertex], z], 1)
        return {"floor_logit": self.mlp(features).squeeze(1)}


def canonical_inputs(net: HANGstate, vertex, xyz) -> tuple[torch.Tensor, torch.Tensor]:
    """Tensors for `net` from raw trials: vertex [N] and pin location [N, 3], metres."""
    from hangnet.sim.symmetry import canonical

    v, p = canonical(np.asarray(vertex), np.asarray(xyz, np.float64), net.mirrors())
    return torch.from_numpy(v), torch.from_numpy(p.astype(np.float32))


class StateModel:
    """A trained state model, ready to predict P(floor) for (vertex, pin location) pairs."""

    task = "state"

    def __init__(self, net: HANGstate, meta: dict, directory):
        self.net, self.meta, self.directory = net.eval(), meta, directory

    def __repr__(self) -> str:
        return f"StateModel({self.directory})"

    @property
    def n_vertices(self) -> int:
        return self.net.embedding.num_embeddings

    @torch.inference_mode()
    def predict(self, vertex, xyz) -> dict[str, np.ndarray]:
        """vertex [N] (garment vertex indices) and xyz [N, 3] (pin locations, metres)
        -> {"p_floor": [N]}."""
        v, p = canonical_inputs(self.net, np.atleast_1d(vertex), np.atleast_2d(xyz))
        return {"p_floor": torch.sigmoid(self.net(v, p)["floor_logit"]).numpy()}
