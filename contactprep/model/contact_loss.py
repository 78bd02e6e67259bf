"""The foot-contact loss of the TEMOS trainer: presets, terms, units, and why the default is
what it is.

The terms (per decoder branch, text and motion; :func:`contact_terms`):

    bce = mean over real frames t and foot channels j of BCE(c_tj, y_tj)
    vel = mean over frames t (with a central difference) of sum_j p_tj * s_tj ** power

c the contact logits, p = sigmoid(c), y the labels, s_tj the speed of decoded foot joint j
by central differences (x[t+1] - x[t-1]) / 2 of the joints rebuilt from the decoded
features (``features_to_joints``), in the loss's unit. The loss adds
``bce_weight * (bce_text + bce_motion) + velocity_weight * (vel_text + vel_motion)`` to
TEMOS's (``temos.temos_losses``).

Presets (``contactprep train --contact-loss``; ``--contact-weight`` multiplies both weights):

- ``report``: Grislain & Plaud's loss as their report writes it, w (BCE + sum_j p_j ||v_j||)
  with w = 1e-6 and v in MMM units, millimetres per 12.5 fps frame: bce_weight =
  velocity_weight = 1e-6, power 1, unit "mm/frame".
- ``humor``: HuMoR's (Rempe et al. 2021, ``humor/losses/humor_loss.py``: BCE on the contact
  logits, and ``sigmoid(c) * ||v||**2`` with v the joint velocity in m/s, each averaged; its
  ``configs/train_humor.cfg``: ``--contacts-loss 0.01 --contacts-vel-loss 0.01``):
  bce_weight 0.01, power 2, unit "m/s", velocity_weight 0.01 / 4 (HuMoR averages over the
  foot joints, ``vel`` here sums them).
- ``normalised`` (the default): bce_weight 0.1, velocity_weight 0.005, power 2, unit
  "reference": speeds divided by the training set's RMS foot speed v_ref
  (:func:`reference_foot_speed`, measured when training starts and stored in the
  checkpoint), and the probabilities weigh the speeds as constants (weighting "detached").

Why the default is built this way:

1. Units. TEMOS's reconstruction is SmoothL1 on features standardised by their training
   std: dimensionless, O(0.1-0.5). A speed in mm/frame or m/s makes the velocity weight
   carry that unit (the report's 1e-6 on mm per 12.5 fps frame is 8e-5 on m/s). s / v_ref,
   with v_ref measured on the training data at the model's own frame rate, is the same
   number in any length unit and at any frame rate (both speeds scale alike) and is O(1)
   for a foot that moves as feet typically do; both terms are means over real frames, so
   neither the batch size nor the motion lengths enter the weights.
2. Power 2, as HuMoR: the pull on a foot, 2 velocity_weight p s / v_ref^2, fades as the foot
   stops, so the term does not fight the small motion a labelled contact keeps (heel-to-toe
   roll), and near its optimum it is quadratic like the SmoothL1 it is added to.
3. Detached weights. With p = sigmoid(c) differentiable, the logit's stationary point on a
   labelled contact, d/dc [bce_weight BCE / 4 + velocity_weight p q] = 0 with q = (s / v_ref)^2
   (the BCE is a mean over the 4 channels), is p = bce_weight / (4 velocity_weight q): where
   the decoded foot still moves the head is argued out of the contact; the report's loss
   does that to an extreme (equal weights, s in mm/frame: p < 1 once s > 0.25 mm/frame, i.e.
   3 mm/s). Measured on synthetic data (trainer defaults, bce_weight 1, predicted weights):
   velocity_weight 15 held the val BCE of both branches at 1.06-1.14 after 73 epochs, above
   the ln 2 = 0.69 of a constant p = 0.5; and the report preset's head predicts no contact
   at all (F1 0, BENCHMARKS.md). Detached, the head learns from the labels alone
   and the velocity term only slows the feet the head marks as planted.
4. Weights, calibrated with ``benchmarks/contact_effect.py`` (BENCHMARKS.md), CWV / APE
   root / AVE root as multiples of plain TEMOS's. Universe seed 11 (100 motions, 60 epochs
   at lr 1e-3, one seed), velocity_weight 0.003: 0.89 / 0.86 / 0.79; 0.01: 0.58 / 0.97 /
   1.39; 0.03: 0.27 / 1.14 / 1.85; 0.1: 0.13 / 1.23 / 1.93. Universe seed 7 (3 seeds,
   medians): 0.01: 0.48 / 1.16 / 1.69, and HuMoR's own loss 0.84 / 0.97 / 0.94. CWV falls
   only as fast as the body changes, so the weight sits between those two: 0.005. On a
   universe not used for tuning (seed 23, 3 seeds, scored under TEMOS's protocol) it gave
   0.67 / 0.88 / 1.25, the generated root covering 0.78x the references' distance (plain:
   1.04x), and with the trainer's own lr 1e-4 / batch 32 (150 motions, 200 epochs, one seed,
   scored before that protocol was the default) CWV 0.69 at APE 1.07. bce_weight 0.1 gave a
   contact F1 of 0.85-0.87 on val (Adam scales the steps of the head's own parameters, so a small weight still trains it,
   and the BCE does not compete with the reconstruction for the shared decoder).
   On the synthetic universe of 2026-12-21 (walks and runs start in step; seed 23, 3 seeds,
   TEMOS's protocol): 0.67 / 0.83 / 1.06, travel 0.80 against plain's 1.15; rerun
   2026-12-22 (the dropout masks of that day draw other numbers): 0.62 / 0.81 / 1.07, the
   in-place kinds' CWV 0.44x (their gliding cut from 0.56 to 0.24 m) and the walks' and
   runs' 0.78x at travel 0.79x. Rerun on the gaits of 2026-12-24 (the pelvis no longer
   drops at each strike; BENCHMARKS.md, Round 17): 0.61 / 0.84 / 1.22, so at that budget
   the root's AVE is 22 % over plain's.
5. What CWV sees. It weighs the generated feet by the *reference's* labels, so it falls
   where generated feet are slow in the reference's stance frames. The synthetic gaits start
   in step, but speed and cadence vary and the text seldom names them, so a generated walk
   keeps the reference's timing only in part (the references' joints score CWV 0.023 m/s
   with their own labels, 0.174 with their labels at a random phase; plain TEMOS 0.189 at
   60 epochs, 0.147 at 400); CWV then falls mostly with how far and how fast the generated
   feet move. On models that step
   (400 epochs at lr 1e-3, 2 seeds, benchmarks/contact_effect.py --epochs 400), the
   default gives CWV 0.82x, APE root 0.87x, AVE root 1.09x of plain, travel 0.84x.
   ``trajectory_gradient=False`` keeps the velocity term's gradient off the trajectory
   features (root heading and ground velocity), so the term can move a foot against the
   body but not slow the body: at velocity_weight 0.005 CWV 0.96x (travel 0.95x), at 0.02
   CWV 0.90x, APE root 0.94x, AVE root 1.05x (travel 0.96x), its generated feet as still
   on predicted contact as the default's (contact / free speed 0.21-0.23 against
   0.21-0.25); 0.1 and 0.3 reach CWV 0.83x / 0.80x at travel 0.98x / 0.95x but AVE root
   1.18x / 1.47x. It plants the feet the head marks without slowing the body, and CWV
   hardly sees it (no variant goes below 0.118 m/s), because those are the generated
   stances, not the reference's. It is not the default, whose CWV cut is what the
   benchmark's mark asks for. Weighting the speeds by the labels (``weighting="labels"``,
   the very weights CWV uses) buys no more on models that step: 0.91x at the default's
   weight, 0.77x at 0.02 with the body covering 0.74x the ground (the default there: 0.90x
   at 0.83x; the code's universe 23, 400 epochs, 2 seeds). Power 1 without the trajectory's
   gradient (1000 epochs at lr 1e-3, 2 seeds): velocity_weight 0.1 CWV 0.79x at travel
   0.99x, 0.3 CWV 0.70x, APE root 1.10x, AVE root 1.14x on universe 31; 0.2 on the fresh
   universe 41 CWV 0.78x with the walks slowed to 0.83x (through the shared layers): not
   the default either (BENCHMARKS.md, Round 8).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import torch
import torch.nn.functional as F

from contactprep.features import VEL_ANGLE, features_to_joints
from contactprep.skeletons import FOOT_MMM_INDICES, MM_PER_METRE, MODEL_FPS

# Speed units of the velocity term -> factor from millimetres per model frame.
# "reference": divided by ContactLoss.reference_speed (m/s), i.e. dimensionless.
SPEED_UNITS = {"m/s": MODEL_FPS / MM_PER_METRE, "mm/frame": 1.0, "reference": None}
# What weighs each foot's speed: the predicted probability (the report's and HuMoR's; the
# term's gradient also lowers the probability of a moving foot), the same probability as a
# constant (the head then learns from the labels only), or the labels.
WEIGHTINGS = ("predicted", "detached", "labels")
DEFAULT_CONTACT_LOSS = "normalised"
# The default's weights (calibrated by benchmarks/contact_effect.py, see the docstring).
NORMALISED_BCE_WEIGHT = 0.1
NORMALISED_VELOCITY_WEIGHT = 0.005


@dataclass(frozen=True)
class ContactLoss:
    """One contact loss: ``bce_weight * bce + velocity_weight * vel`` (module docstring).
    ``power`` 1 (|v|) or 2 (|v|^2); ``unit`` a key of SPEED_UNITS; ``reference_speed`` (m/s)
    the unit of "reference"; ``weighting`` one of WEIGHTINGS. Stored in checkpoints as
    :meth:`to_dict`."""

    name: str
    bce_weight: float
    velocity_weight: float
    power: int = 1
    unit: str = "m/s"
    reference_speed: float | None = None  # m/s, for unit "reference"
    weighting: str = "predicted"
    # False: the velocity term's gradient skips the trajectory features (root heading and
    # ground velocity), so it can move a foot against the body but not slow the body.
    trajectory_gradient: bool = True

    def __post_init__(self):
        if self.unit not in SPEED_UNITS:
            raise ValueError(f"contact loss unit {self.unit!r} is not one of {sorted(SPEED_UNITS)}")
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"contact loss weighting {self.weighting!r} is not one of {WEIGHTINGS}")
        if self.power not in (1, 2):
            raise ValueError(f"contact loss power must be 1 or 2, got {self.power!r}")
        for key in ("bce_weight", "velocity_weight"):  # NaN would pass a "< 0" test
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"contact loss {key} must be a finite number >= 0, got {value!r}")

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


CONTACT_LOSS_PRESETS = {
    "normalised": ContactLoss("normalised", bce_weight=NORMALISED_BCE_WEIGHT,
                              velocity_weight=NORMALISED_VELOCITY_WEIGHT, power=2, unit="reference",
                              weighting="detached"),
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


def contact_loss_from_spec(spec: str, *, scale: float = 1.0) -> ContactLoss:
    """A preset by name, with fields overridden: ``"normalised"``,
    ``"normalised:velocity_weight=0.02,trajectory_gradient=0"`` (what ``contactprep train
    --contact-loss`` takes). Values: numbers for the weights, 1 / 2 for ``power``, a name
    for ``unit`` and ``weighting``, 0 / 1 / true / false for ``trajectory_gradient``; the
    reference speed is always measured. ValueError names what is wrong."""
    name, _, rest = str(spec).partition(":")
    overrides = {}
    settable = {f.name for f in fields(ContactLoss)} - {"name", "reference_speed"}
    for item in rest.split(",") if rest else ():
        key, eq, value = (x.strip() for x in item.partition("="))
        if key not in settable or not eq:
            raise ValueError(f"contact loss {spec!r}: {item!r} is not field=value with a field "
                             f"of {sorted(settable)}")
        try:
            if key == "trajectory_gradient":
                flag = {"1": True, "true": True, "0": False, "false": False}.get(value.lower())
                if flag is None:
                    raise ValueError(value)
                overrides[key] = flag
            elif key == "power":
                overrides[key] = int(value)
            elif key in ("unit", "weighting"):
                overrides[key] = value
            else:
                overrides[key] = float(value)
        except ValueError:
            raise ValueError(f"contact loss {spec!r}: {value!r} is not a value for {key}") from None
    return contact_loss_preset(name, scale=scale, **overrides)


def decoded_foot_speeds(feats_denorm: torch.Tensor) -> torch.Tensor:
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
    sum_j w_j * s_j ** power, s the foot speed in the loss's unit, w = sigmoid(logit) (as a
    constant for weighting "detached") or the labels (weighting "labels")."""
    bce = _masked_mean(F.binary_cross_entropy_with_logits(logits, target, reduction="none"), mask)
    if feats.shape[1] < 3:
        return bce, feats.new_zeros(())
    denorm = feats * std + mean
    if not loss.trajectory_gradient:
        denorm = torch.cat([denorm[..., :VEL_ANGLE], denorm[..., VEL_ANGLE:].detach()], dim=-1)
    speed = decoded_foot_speeds(denorm) * loss.speed_factor()
    if loss.weighting == "labels":
        w = target[:, 1:-1]
    else:
        w = torch.sigmoid(logits[:, 1:-1])
        w = w.detach() if loss.weighting == "detached" else w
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
        s = decoded_foot_speeds(it.feats[None].float())[0] * SPEED_UNITS["m/s"]
        total += float((s.double() ** 2).sum())
        n += s.numel()
    if not n:
        raise ValueError("no motion of 3 frames or more to measure the reference foot speed on")
    return math.sqrt(total / n)
