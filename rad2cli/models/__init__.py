"""Models: scene encoders, the diffusion generator G_θ, the discriminator D_φ, checkpoints."""

from rad2cli.models.checkpoint import (
    load_discriminator,
    load_generator,
    load_model,
    save_checkpoint,
)
from rad2cli.models.discriminator import Discriminator
from rad2cli.models.encoders import ModelConfig, SceneEncoder
from rad2cli.models.generator import Generator

__all__ = [
    "Discriminator",
    "Generator",
    "ModelConfig",
    "SceneEncoder",
    "load_discriminator",
    "load_generator",
    "load_model",
    "save_checkpoint",
]
