"""Layer 4: the PixARMesh model (image encoder, point encoder, context aggregation, AR decoder)
and grammar-constrained batched generation."""

from pixarmesh.models.generate import GeneratedObject, SamplingConfig, generate_objects, generate_tokens
from pixarmesh.models.pixarmesh import PixARMesh, build_model

__all__ = ["PixARMesh", "build_model", "generate_objects", "generate_tokens", "SamplingConfig", "GeneratedObject"]
