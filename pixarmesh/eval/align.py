"""7-DoF alignment of a predicted point cloud onto a GT one (rotation, translation, uniform scale).

The reference protocol: Euler-angle rotation, translation and a uniform scale, optimized with Adam
(lr 0.05) on the symmetric squared Chamfer loss, from `restarts` random initial yaws (20), for 50
steps (objects) or 200 (scenes); the restart with the lowest final loss wins. All restarts run as one
batch. Nearest neighbours are found without gradients (KD-trees on the CPU, the target's built once;
one distance matrix per block of restarts on CUDA) and the loss is differentiated through the matched
pairs, which is the gradient of the Chamfer loss.

Rotation convention: R = R_y(yaw) @ R_x(pitch) @ R_z(roll); the transform maps x -> s * R x + t.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

__all__ = ["AlignSettings", "AlignResult", "align_7dof", "euler_to_matrix"]


@dataclass(frozen=True)
class AlignSettings:
    restarts: int = 20  # random initial yaws, optimized together
    steps: int = 50  # Adam steps (reference: 50 for objects, 200 for scenes)
    lr: float = 0.05  # Adam learning rate
    seed: int = 0  # seeds the initial yaws


@dataclass
class AlignResult:
    transform: np.ndarray  # (4, 4) maps source points onto the target
    loss: float  # symmetric squared Chamfer loss of the winning restart
    restart_losses: np.ndarray  # (R,) final loss of every restart


def euler_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """(R, 3, 3) rotations from (R, 3) angles (yaw about Y, pitch about X, roll about Z)."""
    yaw, pitch, roll = angles.unbind(-1)
    c, s = torch.cos, torch.sin
    one, zero = torch.ones_like(yaw), torch.zeros_like(yaw)
    ry = torch.stack([c(yaw), zero, s(yaw), zero, one, zero, -s(yaw), zero, c(yaw)], -1).view(-1, 3, 3)
    rx = torch.stack([one, zero, zero, zero, c(pitch), -s(pitch), zero, s(pitch), c(pitch)], -1).view(-1, 3, 3)
    rz = torch.stack([c(roll), -s(roll), zero, s(roll), c(roll), zero, zero, zero, one], -1).view(-1, 3, 3)
    return ry @ rx @ rz


_DENSE_LIMIT = 16_000_000  # distance-matrix entries per block on the GPU


def _nearest_pairs(moved: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest-neighbour indices both ways: (R, N) into target (M, 3), (R, M) into each moved (R, N, 3).

    On CUDA one distance matrix per block of restarts gives both directions; on the CPU (where dense
    argmins are slower) a KD-tree of the target and one per moved cloud.
    """
    r, n, _ = moved.shape
    m = target.shape[0]
    if moved.is_cuda:
        per = max(1, _DENSE_LIMIT // (n * m))
        fwd, bwd = [], []
        for i in range(0, r, per):
            d = torch.cdist(moved[i : i + per], target.expand(min(per, r - i), -1, -1))  # (r', N, M)
            fwd.append(d.argmin(dim=2))
            bwd.append(d.argmin(dim=1))
        return torch.cat(fwd), torch.cat(bwd)
    q = moved.detach().cpu().numpy()
    t = target.detach().cpu().numpy()
    tree = cKDTree(t)
    fwd = np.stack([tree.query(q[i], k=1)[1] for i in range(r)])
    bwd = np.stack([cKDTree(q[i]).query(t, k=1)[1] for i in range(r)])
    return torch.as_tensor(fwd, device=moved.device), torch.as_tensor(bwd, device=moved.device)


def _chamfer_per_restart(moved: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(R,) symmetric squared Chamfer between each moved (R, N, 3) cloud and target (M, 3)."""
    with torch.no_grad():
        fwd, bwd = _nearest_pairs(moved, target)  # (R, N), (R, M)
    d_fwd = (moved - target[fwd]).square().sum(-1).mean(-1)  # (R,)
    d_bwd = (torch.gather(moved, 1, bwd[..., None].expand(-1, -1, 3)) - target).square().sum(-1).mean(-1)
    return d_fwd + d_bwd


def align_7dof(source, target, settings: AlignSettings = AlignSettings(), device=None) -> AlignResult:
    """Fit x -> s R x + t taking `source` (N, 3) onto `target` (M, 3); see the module docstring."""
    device = torch.device(device) if device is not None else torch.device("cpu")
    src = torch.as_tensor(np.asarray(source, dtype=np.float32), device=device)  # (N, 3)
    tgt = torch.as_tensor(np.asarray(target, dtype=np.float32), device=device)  # (M, 3)
    r = settings.restarts
    gen = torch.Generator().manual_seed(settings.seed)
    angles = torch.zeros(r, 3)
    angles[:, 0] = (torch.rand(r, generator=gen) * 2 - 1) * torch.pi
    angles = angles.to(device).requires_grad_()
    log_scale = torch.zeros(r, 1, 1, device=device, requires_grad=True)
    shift = (tgt.mean(0) - src.mean(0)).expand(r, 1, 3).clone().requires_grad_()
    opt = torch.optim.Adam([angles, log_scale, shift], lr=settings.lr)

    def moved() -> torch.Tensor:  # (R, N, 3)
        rot = euler_to_matrix(angles)  # (R, 3, 3)
        return log_scale.exp() * (src @ rot.transpose(1, 2)) + shift

    for _ in range(settings.steps):
        opt.zero_grad(set_to_none=True)
        _chamfer_per_restart(moved(), tgt).sum().backward()
        opt.step()
    with torch.no_grad():
        final = _chamfer_per_restart(moved(), tgt)  # (R,)
        best = int(final.argmin())
        t = np.eye(4)
        t[:3, :3] = (log_scale[best].exp() * euler_to_matrix(angles[best : best + 1])[0]).cpu().double().numpy()
        t[:3, 3] = shift[best, 0].cpu().double().numpy()
    return AlignResult(transform=t, loss=float(final[best]), restart_losses=final.cpu().double().numpy())
