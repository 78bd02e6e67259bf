"""TEMOS's 64 "rifke" motion features of MMM joints, and their differentiable inverse.

All functions are torch, batched over any leading dims, differentiable, and
work in MMM units (millimetres, y up) like KIT-ML: this module is the one place where the
library handles motion in the model's frame, so the ``_mm`` suffix is implied throughout.

Layout ``FEATURE_LAYOUT = "temos-rifke64-v1"``, per frame (64 numbers, in this order)::

    [0]      root_y        root height above the floor (floor shifted to 0)
    [1:61]   local joints  the 20 non-root joints (MMM order 1..20), x y z each, with x/z
                           relative to the root and rotated into the frame's heading frame,
                           y the height above the floor
    [61]     heading angular velocity  theta_t - theta_{t-1}, wrapped into (-pi, pi]
    [62:64]  root velocity on the ground (x, z), r_t - r_{t-1}, in frame t's heading frame

Conventions (each a decision; TEMOS's behaviour noted where we differ):

- **Floor** = TEMOS's ``get_floor``: per frame the lowest of the 4 foot joints' heights
  (hard min), then TEMOS's "softmin" over time with ``softness=0.5``, which is
  ``min - log(0.5 + exp(min - max))`` of the per-frame heights (not a temperature softmin:
  it only looks at the lowest and highest frame, and for any real motion it equals the
  lowest foot height plus ln 2 ~ 0.69 mm). Kept exactly because the evaluation numbers
  (root height, global joints) depend on it. Computed per sequence over ALL its frames:
  call on unpadded motions.
- **Heading**: forward = normalize((-a_z, a_x)) with the across vector
  a = (RH - LH) + (RS - LS), i.e. the horizontal perpendicular of the hip and shoulder
  axes (the cross product of across with up); theta = atan2(f_x, f_z). In the heading
  frame the body faces +z.
  TEMOS itself evaluates that formula on the root-less 20-joint array with the 21-joint
  indices, so it really uses knees and elbows (``TEMOS_HEADING_JOINTS``); we use the hips
  and shoulders it meant (``HEADING_JOINTS``, the default) and offer TEMOS's as an option.
- **Heading angular velocity**: TEMOS takes a plain difference of atan2 angles, so a turn
  across +-pi puts a +-2pi jump into the features. FIXED here: the difference is wrapped
  into (-pi, pi]. The inverse integrates by cumulative sum; cos/sin make the result
  identical for any multiple of 2pi, so the inverse is consistent with both.
- **First frame**: both velocity terms are 0 at frame 0 (TEMOS's convention). The inverse
  ignores frame 0's velocities anyway (it re-anchors angle and trajectory at frame 0).
- **Inverse canonicalisation** (TEMOS's): the rebuilt motion starts with heading 0 and its
  root at x = z = 0, floor at y = 0. So ``features_to_joints(joints_to_features(j))`` is
  ``canonicalize(j)``: j with the floor subtracted from y (so the lowest foot joint sits
  ln 2 ~ 0.69 mm below y = 0, TEMOS's estimate), the first root position
  subtracted from x/z, and the whole motion rotated about y by the first frame's heading
  rotation. Frame t of the inverse depends only on frames <= t, so features padded at the
  end never change the valid frames.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from .io.kitml import KITML_FPS
from .skeletons import FOOT_MMM_INDICES, MMM_JOINTS, MODEL_FPS, N_MMM

FEATURE_LAYOUT = "temos-rifke64-v1"
N_FEATURES = 64

# Slices of the 64 features (see the module docstring).
ROOT_Y = 0
LOCAL_JOINTS = slice(1, 61)
VEL_ANGLE = 61
VEL_TRAJ = slice(62, 64)

# (LH, RH, LS, RS) indices into the 21 MMM joints used for the heading.
HEADING_JOINTS = tuple(MMM_JOINTS.index(n) for n in ("LH", "RH", "LS", "RS"))  # (11, 16, 5, 8)
# What TEMOS's code really picks (its indices applied to the root-less array): LK, RK, LE, RE.
TEMOS_HEADING_JOINTS = tuple(i + 1 for i in HEADING_JOINTS)  # (12, 17, 6, 9)
FLOOR_SOFTNESS = 0.5  # TEMOS's get_floor constant


def subsample_step(fps_in, fps_out=MODEL_FPS) -> int:
    """Frame step for subsampling, TEMOS's rule int(fps_in / fps_out): 100 -> 8, 120 -> 9."""
    fps_in = float(fps_in)
    fps_out = float(fps_out)
    if not (fps_in > 0 and fps_out > 0) or not math.isfinite(fps_in) or not math.isfinite(fps_out):
        raise ValueError(f"frame rates must be positive and finite, got {fps_in} -> {fps_out}")
    step = int(fps_in / fps_out)
    if step < 1:
        raise ValueError(f"cannot subsample {fps_in} fps to a higher rate {fps_out} fps")
    return step


def _as_tensor(x) -> torch.Tensor:
    # A tensor stays where it is (as_tensor would move it to a default-device context's device).
    t = x if isinstance(x, torch.Tensor) else torch.as_tensor(x)
    if not torch.is_floating_point(t):
        t = t.to(torch.get_default_dtype())
    return t


def _check_joints(j: torch.Tensor) -> None:
    if j.ndim < 3 or j.shape[-2:] != (N_MMM, 3) or j.shape[-3] < 1:
        raise ValueError(f"expected joints of shape (..., T, {N_MMM}, 3) with T >= 1, got {tuple(j.shape)}")


def temos_softmin(x: torch.Tensor, softness: float = FLOOR_SOFTNESS, dim: int = -1) -> torch.Tensor:
    """TEMOS's softmin along ``dim``: ``min - log(softness + exp(min - max))``. Shape: x minus dim."""
    mini = x.min(dim=dim).values
    maxi = x.max(dim=dim).values
    return mini - torch.log(softness + torch.exp(mini - maxi))


def floor_height(joints_mm) -> torch.Tensor:
    """Floor height (mm) of each motion: (..., T, 21, 3) -> (...,). See module docstring."""
    j = _as_tensor(joints_mm)
    _check_joints(j)
    per_frame = j[..., list(FOOT_MMM_INDICES), 1].min(dim=-1).values  # (..., T)
    return temos_softmin(per_frame, FLOOR_SOFTNESS, dim=-1)


def forward_direction(joints_mm, heading_joints=HEADING_JOINTS) -> torch.Tensor:
    """Unit forward direction on the ground (f_x, f_z) per frame: (..., T, 21, 3) -> (..., T, 2)."""
    j = _as_tensor(joints_mm)
    lh, rh, ls, rs = heading_joints
    across = j[..., rh, :] - j[..., lh, :] + j[..., rs, :] - j[..., ls, :]
    # forward = across x up (y up): (-a_z, a_x) on the (x, z) ground plane.
    forward = torch.stack((-across[..., 2], across[..., 0]), dim=-1)
    return torch.nn.functional.normalize(forward, dim=-1)


def heading_angles(joints_mm, heading_joints=HEADING_JOINTS) -> torch.Tensor:
    """Heading angle theta = atan2(f_x, f_z) per frame, radians: (..., T, 21, 3) -> (..., T)."""
    f = forward_direction(joints_mm, heading_joints)
    return torch.atan2(f[..., 0], f[..., 1])


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angles wrapped into (-pi, pi] (same shape); gradient 1 almost everywhere."""
    return math.pi - torch.remainder(math.pi - a, 2 * math.pi)


def _to_local(xz: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate ground vectors (..., 2) into the heading frame given cos/sin theta (broadcast)."""
    x, z = xz[..., 0], xz[..., 1]
    return torch.stack((x * cos - z * sin, x * sin + z * cos), dim=-1)


def _from_local(xz: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Inverse of _to_local."""
    x, z = xz[..., 0], xz[..., 1]
    return torch.stack((x * cos + z * sin, -x * sin + z * cos), dim=-1)


def joints_to_features(joints_mm, *, heading_joints=HEADING_JOINTS) -> torch.Tensor:
    """MMM joints (..., T, 21, 3) mm y up -> features (..., T, 64) (layout in module docstring).

    Accepts tensors or numpy arrays (returns a tensor). Each motion's floor is taken over all
    its T frames: pass unpadded motions (one at a time, or equal lengths).
    """
    j = _as_tensor(joints_mm)
    _check_joints(j)
    floor = floor_height(j)
    height = j[..., 1] - floor[..., None, None]  # (..., T, 21)
    traj = j[..., 0, :][..., [0, 2]]  # (..., T, 2) root on the ground
    root_y = height[..., 0]  # (..., T)

    forward = forward_direction(j, heading_joints)  # (..., T, 2) = (sin, cos) of theta
    angles = torch.atan2(forward[..., 0], forward[..., 1])
    # cos/sin of the angle rather than the vector itself: identical for unit vectors, and a
    # degenerate (zero) across vector then gives heading 0 instead of collapsing the pose.
    sin, cos = torch.sin(angles), torch.cos(angles)

    rel = j[..., 1:, :][..., [0, 2]] - traj[..., None, :]  # (..., T, 20, 2)
    rel_local = _to_local(rel, cos[..., None], sin[..., None])
    local = torch.stack((rel_local[..., 0], height[..., 1:], rel_local[..., 1]), dim=-1)

    zero = torch.zeros_like(traj[..., :1, :])
    vel = torch.cat((zero, torch.diff(traj, dim=-2)), dim=-2)  # frame 0 -> 0
    vel_local = _to_local(vel, cos, sin)
    vel_angle = torch.cat((torch.zeros_like(angles[..., :1]), wrap_angle(torch.diff(angles, dim=-1))), dim=-1)

    return torch.cat(
        (root_y[..., None], local.flatten(-2), vel_angle[..., None], vel_local), dim=-1
    )


class SplitFeatures(NamedTuple):
    root_y: torch.Tensor  # (..., T)
    local_joints: torch.Tensor  # (..., T, 20, 3)
    vel_angle: torch.Tensor  # (..., T)
    vel_local: torch.Tensor  # (..., T, 2)


def split_features(feats) -> SplitFeatures:
    """Unpack (..., T, 64) features into their four parts (shapes in ``SplitFeatures``)."""
    f = _as_tensor(feats)
    if f.ndim < 2 or f.shape[-1] != N_FEATURES:
        raise ValueError(f"expected features of shape (..., T, {N_FEATURES}), got {tuple(f.shape)}")
    return SplitFeatures(
        f[..., ROOT_Y],
        f[..., LOCAL_JOINTS].unflatten(-1, (N_MMM - 1, 3)),
        f[..., VEL_ANGLE],
        f[..., VEL_TRAJ],
    )


class Motion(NamedTuple):
    """A motion rebuilt from features, mm y up (what TEMOS's evaluation compares)."""

    joints: torch.Tensor  # (..., T, 21, 3) global joints
    local_joints: torch.Tensor  # (..., T, 20, 3) the features' root-relative heading-frame joints
    root: torch.Tensor  # (..., T, 3) root (x, y, z)
    trajectory: torch.Tensor  # (..., T, 2) root on the ground (x, z), starts at 0
    heading: torch.Tensor  # (..., T) heading angle, 0 at frame 0, unwrapped


def rebuild_motion(feats) -> Motion:
    """Invert the features: (..., T, 64) -> ``Motion`` (shapes there). Differentiable."""
    root_y, local, vel_angle, vel_local = split_features(feats)
    angles = torch.cumsum(vel_angle, dim=-1)
    angles = angles - angles[..., :1]  # heading 0 at frame 0, whatever frame 0 holds
    cos, sin = torch.cos(angles), torch.sin(angles)

    vel = _from_local(vel_local, cos, sin)
    traj = torch.cumsum(vel, dim=-2)
    traj = traj - traj[..., :1, :]  # trajectory starts at 0

    rel = _from_local(local[..., [0, 2]], cos[..., None], sin[..., None]) + traj[..., None, :]
    others = torch.stack((rel[..., 0], local[..., 1], rel[..., 1]), dim=-1)  # (..., T, 20, 3)
    root = torch.stack((traj[..., 0], root_y, traj[..., 1]), dim=-1)  # (..., T, 3)
    joints = torch.cat((root[..., None, :], others), dim=-2)
    return Motion(joints, local, root, traj, angles)


def features_to_joints(feats) -> torch.Tensor:
    """Features (..., T, 64) -> MMM joints (..., T, 21, 3) mm y up; root starts at x=z=0,
    heading 0 at frame 0, floor at 0. Differentiable."""
    return rebuild_motion(feats).joints


def canonicalize(joints_mm, *, heading_joints=HEADING_JOINTS) -> torch.Tensor:
    """What the round trip gives: (..., T, 21, 3) -> (..., T, 21, 3) mm, floor at 0, first
    root at x=z=0, rotated about y so the first frame's heading is 0 (module docstring)."""
    j = _as_tensor(joints_mm)
    _check_joints(j)
    y = j[..., 1] - floor_height(j)[..., None, None]
    xz = j[..., [0, 2]] - j[..., :1, :1, :][..., [0, 2]]
    theta0 = heading_angles(j[..., :1, :, :], heading_joints)[..., None]  # (..., 1, 1)
    sin0, cos0 = torch.sin(theta0), torch.cos(theta0)
    xz = _to_local(xz, cos0, sin0)
    return torch.stack((xz[..., 0], y, xz[..., 1]), dim=-1)


def subsample(joints, fps_in, fps_out=MODEL_FPS):
    """Every ``subsample_step(fps_in, fps_out)``-th frame from frame 0 along axis 0 (numpy or
    torch, any trailing shape): (T, ...) -> (ceil(T / step), ...)."""
    return joints[:: subsample_step(fps_in, fps_out)]


def upsample(motion, fps_in=MODEL_FPS, fps_out=KITML_FPS) -> np.ndarray:
    """TEMOS's upsampler (``temos.data.sampling.upsample``, what its ``sample.py`` saves):
    between consecutive frames a and b, ``step = int(fps_out / fps_in)`` frames
    ``(1 - alpha_s) a + alpha_s b`` with alpha = linspace(0, 1, step + 1)[:step], then the
    last frame. (L, ...) -> ((L - 1) * step + 1, ...) float64, computed in float64 as TEMOS's
    float64 blend weights make it; frame ``i * step`` is frame i exactly, so
    ``upsample(m)[::step]`` gives ``m`` back. An L = 1 motion stays one frame."""
    m = np.asarray(motion, dtype=np.float64)
    step = int(float(fps_out) / float(fps_in))
    if step < 1:
        raise ValueError(f"cannot upsample {fps_in} fps to a lower rate {fps_out} fps")
    if len(m) < 1:
        raise ValueError("cannot upsample an empty motion")
    alpha = np.linspace(0.0, 1.0, step + 1)[:step].reshape((1, step) + (1,) * (m.ndim - 1))
    blend = (1 - alpha) * m[:-1, None] + alpha * m[1:, None]  # (L - 1, step, ...)
    return np.concatenate([blend.reshape((-1,) + m.shape[1:]), m[-1:]])


def as_numpy(x) -> np.ndarray:
    """Detached float32 numpy copy of a tensor/array (same shape)."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float32)


__all__ = [
    "FEATURE_LAYOUT", "N_FEATURES", "ROOT_Y", "LOCAL_JOINTS", "VEL_ANGLE", "VEL_TRAJ",
    "HEADING_JOINTS", "TEMOS_HEADING_JOINTS", "FLOOR_SOFTNESS",
    "subsample_step", "subsample", "upsample", "temos_softmin", "floor_height", "forward_direction",
    "heading_angles", "wrap_angle", "joints_to_features", "split_features", "SplitFeatures",
    "rebuild_motion", "Motion", "features_to_joints", "canonicalize", "as_numpy",
]
