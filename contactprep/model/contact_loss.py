"""The foot-contact loss of the TEMOS trainer: its presets, terms and units.

DRAFT: the derivation is written once the calibration benchmark has run.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import torch
import torch.nn.functional as F

from contactprep.features import VEL_ANGLE, VEL_TRAJ, features_to_joints
from contactprep.skeletons import FOOT_MMM_INDICES

FPS = 12.5  # the model's frame rate (TEMOS subsamples KIT-ML's 100 Hz to it)
MM_PER_METRE = 1000.0  # MMM units are millimetres
# Speed units of the velocity term -> factor from millimetres per model frame.
# "reference": divided by ContactLoss.reference_speed (m/s), i.e. dimensionless.
SPEED_UNITS = {"m/s": FPS / MM_PER_METRE, "mm/frame": 1.0, "reference": None}
WEIGHTINGS = ("predicted", "labels")
DEFAULT_CONTACT_LOSS = "normalised"
TRAJECTORY = [VEL_ANGLE, *range(VEL_TRAJ.start, VEL_TRAJ.stop)]  # feature channels
# The default's weights (calibrated by benchmarks/contact_effect.py, see the docstring).
NORMALISED_BCE_WEIGHT = 1.0
NORMALISED_VELOCITY_WEIGHT = 1.0


@dataclass(frozen=True)
class ContactLoss:
    name: str
    bce_weight: float
    velocity_weight: float
    power: int = 1
    unit: str = "m/s"
    reference_speed: float | None = None  # m/s, for unit "reference"
    weighting: str = "predicted"
    # False: the velocity term's gradient skips the trajectory features (root velocity and
    # heading rate), so it can only move the legs relative to the body, not slow the body.
    through_trajectory: bool = True

    def __post_init__(self):
        if self.unit not in SPEED_UNITS:
            raise ValueError(f"contact loss unit {self.unit!r} is not one of {sorted(SPEED_UNITS)}")
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"contact loss weighting {self.weighting!r} is not one of {WEIGHTINGS}")
        if self.power not in (1, 2):
            raise ValueError(f"contact loss power must be 1 or 2, got {self.power!r}")
        if self.bce_weight < 0 or self.velocity_weight < 0:
            raise ValueError("contact loss weights must be >= 0")

    @property
    def active(self) -> bool:
        return self.bce_weight > 0 or self.velocity_weight > 0

    def speed_factor(self) -> float:
        """Factor turning millimetres per model frame into this loss's speed unit."""
        if self.unit != "reference":
            return SPEED_UNITS[self.unit]
        if not self.reference_speed or not math.isfinite(self.reference_speed) or self.reference_speed <= 0:
            raise ValueError(f"contact loss {self.name!r} needs a positive reference_speed (m/s), "
                             f"got {self.reference_speed!r}")
        return SPEED_UNITS["m/s"] / self.reference_speed

    def scaled(self, scale: float) -> "ContactLoss":
        return replace(self, bce_weight=self.bce_weight * scale,
                       velocity_weight=self.velocity_weight * scale)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ContactLoss":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


CONTACT_LOSS_PRESETS = {
    "normalised": ContactLoss("normalised", bce_weight=NORMALISED_BCE_WEIGHT,
                              velocity_weight=NORMALISED_VELOCITY_WEIGHT, power=2, unit="reference"),
    "report": ContactLoss("report", bce_weight=1e-6, velocity_weight=1e-6, power=1, unit="mm/frame"),
    "humor": ContactLoss("humor", bce_weight=0.01, velocity_weight=0.01 / 4, power=2, unit="m/s"),
}


def contact_loss_preset(name: str = DEFAULT_CONTACT_LOSS, *, scale: float = 1.0,
                        reference_speed: float | None = None, **overrides) -> ContactLoss:
    if name not in CONTACT_LOSS_PRESETS:
        raise ValueError(f"unknown contact loss {name!r}: choose one of {sorted(CONTACT_LOSS_PRESETS)}")
    loss = replace(CONTACT_LOSS_PRESETS[name], **overrides).scaled(scale)
    if loss.unit == "reference":
        loss = replace(loss, reference_speed=reference_speed)
    return loss


def foot_speeds(feats_denorm: torch.Tensor) -> torch.Tensor:
    """Decoded foot-joint speeds, central differences (x[t+1] - x[t-1]) / 2, in millimetres
    per model frame: (B, T, 64) de-normalised features -> (B, T-2, 4) for frames 1..T-2,
    FOOT_JOINTS order."""
    feet = features_to_joints(feats_denorm)[..., list(FOOT_MMM_INDICES), :]  # (B, T, 4, 3) mm
    return torch.linalg.vector_norm((feet[:, 2:] - feet[:, :-2]) / 2, dim=-1)


def _masked_mean(x, mask):
    """Mean of x (B, T, ...) over frames where mask (B, T) is True and all trailing dims."""
    m = mask.to(x.dtype).reshape(mask.shape + (1,) * (x.ndim - mask.ndim))
    return (x * m).sum() / (m.sum() * (x[0, 0].numel() if x.ndim > 2 else 1)).clamp_min(1)


def contact_terms(feats, logits, target, mask, mean, std, loss: ContactLoss):
    """(bce, vel) of one branch. feats (B, T, 64) normalised, logits / target (B, T, 4),
    mask (B, T). bce: mean over real frames and channels; vel: mean over frames 1..len-2 of
    sum_j w_j * s_j ** power, s the foot speed in the loss's unit, w = sigmoid(logit)."""
    bce = _masked_mean(F.binary_cross_entropy_with_logits(logits, target, reduction="none"), mask)
    if feats.shape[1] < 3:
        return bce, feats.new_zeros(())
    x = feats * std + mean
    if not loss.through_trajectory:
        keep = torch.zeros(x.shape[-1], dtype=torch.bool, device=x.device)
        keep[TRAJECTORY] = True
        x = torch.where(keep, x.detach(), x)
    speed = foot_speeds(x) * loss.speed_factor()
    w = torch.sigmoid(logits[:, 1:-1]) if loss.weighting == "predicted" else target[:, 1:-1]
    weighted = (w * speed ** loss.power).sum(-1)  # (B, T-2)
    # Frame t has a central difference when t+1 is real.
    return bce, _masked_mean(weighted, mask[:, 2:])


def reference_foot_speed(items) -> float:
    """Root mean square of the ground-truth foot speed (m/s) over ``items`` (data.MotionItem:
    un-normalised features), every frame with a central difference and the 4 foot joints."""
    total, n = 0.0, 0
    for it in items:
        if it.feats.shape[0] < 3:
            continue
        s = foot_speeds(it.feats[None].float())[0] * SPEED_UNITS["m/s"]
        total += float((s.double() ** 2).sum())
        n += s.numel()
    if not n:
        raise ValueError("no motion of 3 frames or more to measure the reference foot speed on")
    return math.sqrt(total / n)
