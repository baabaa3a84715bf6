"""The Taichi engine: static model, evolving state, and the kernels of one time step."""

from .engine import GEAR_CORRECTOR, Engine
from .model import BATCH_SHARED, Model, SampleSpec, assemble

__all__ = ["Engine", "Model", "SampleSpec", "assemble", "GEAR_CORRECTOR", "BATCH_SHARED"]
