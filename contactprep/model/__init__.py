"""TEMOS with the foot-contact head (``temos``) and its frozen text encoder (``text``).

``contactprep.model.checkpoint.load_checkpoint(path)`` gives a ready model; ``model.sample(texts,
lengths)`` generates (documented in ``temos``).
"""
from contactprep.model.temos import Temos, TemosConfig, build_model, temos_losses
from contactprep.model.text import DEFAULT_TEXT_ENCODER, FrozenTextEncoder, TextEncoderError

__all__ = ["Temos", "TemosConfig", "build_model", "temos_losses", "FrozenTextEncoder",
           "DEFAULT_TEXT_ENCODER", "TextEncoderError"]
