"""A synthetic KIT-ML + AMASS + SMPL-H universe with known foot contacts (``contactprep synth``).

The real datasets and body models are licensed, so tests, the demo and the benchmarks run on
files this package makes, in exactly the real on-disk layouts::

    OUT/body_models/smplh/{male,female,neutral}/model.npz   synthetic SMPL-H, AMASS key layout
    OUT/amass/{KIT,CMU,EKUT}/<subject>/<name>_poses.npz     SMPL+H G sequences (KIT, EKUT 100 fps;
                                                            CMU 120 fps), real relative paths
    OUT/kitml/XXXXX_{fke.csv,meta.json,annotations.json}    the same motions as MMM joints
    OUT/truth/XXXXX.npz                                     ground truth: contacts, kind
    OUT/truth/expected.json                                 what each later stage must report

How a motion is made, one module per step (read them in this order):

- ``body_model``: the synthetic SMPL-H model (a human-proportioned rest skeleton, a tube mesh
  whose regressed joints are exactly the designed ones, shape and pose blend shapes);
- ``gaits``: a plan per motion kind (``KINDS``: walk, walk_backwards, run, jump, stand, turn,
  kick, crouch), continuous in time, so the same seed at any frame rate is the same motion;
- ``feet``: each foot's stances (planted at a fixed spot: strike, flat, push-off, with the
  heel and toe contacts known by construction) and the swings between them;
- ``legs`` and ``motion``: the pelvis lowered to keep planted feet in reach, analytic leg IK,
  poses in the AMASS SMPL+H layout (``rotations`` holds the shared rotation helpers);
- ``texts``: 1-3 English descriptions per motion from templates filled with the plan's facts;
- ``universe``: the id choice from the bundled manifest, and writing AMASS, KIT-ML (MMM joints
  from forward kinematics of the same poses) and the ground truth;
- ``faults`` (``--with-faults``): one extra id per fault real downloads have (missing or
  truncated AMASS file, NaN poses, frame count mismatch, empty annotations, id not in the
  manifest, inconsistent meta), each a small edit of the motion's files.

Each motion is generated from its own seed ``(seed, id)``, so universes of different sizes
share what they have in common only through the id choice, and the clean motions of
``--with-faults`` are the same as without it.

For benchmarks and tests, :func:`make_sequence` makes one motion of any kind, rate and length
without writing files; :func:`synthetic_model` gives the body model in memory.
"""
from contactprep.synth.body_model import (HEEL_BACK, N_FACES, N_VERTS, SOLE_Y, body_model_arrays,
                                          make_body_model, rest_skeleton, synthetic_model)
from contactprep.synth.faults import FAULT_STATUS, FAULTS, LENGTH_OFFSET, NOT_IN_MANIFEST_ID
from contactprep.synth.gaits import KINDS
from contactprep.synth.motion import make_sequence, random_betas
from contactprep.synth.universe import (FPS, GENDER_P, SECONDS, MotionCountError, choose_motions,
                                        make_universe, mmm_from_fk)

__all__ = ["HEEL_BACK", "N_FACES", "N_VERTS", "SOLE_Y", "body_model_arrays", "make_body_model",
           "rest_skeleton", "synthetic_model", "FAULT_STATUS", "FAULTS", "LENGTH_OFFSET",
           "NOT_IN_MANIFEST_ID", "KINDS", "make_sequence", "random_betas", "FPS", "GENDER_P",
           "SECONDS", "MotionCountError", "choose_motions", "make_universe", "mmm_from_fk"]
