"""Layer 4: the PixARMesh model (image encoder, point encoder, context aggregation, AR decoder),
grammar-constrained batched generation, weight files, `from_pretrained` and the importers of released
checkpoints (`pixarmesh.models.convert`)."""

from pixarmesh.models.generate import GeneratedObject, SamplingConfig, generate_objects, generate_tokens
from pixarmesh.models.pixarmesh import PixARMesh, build_model
from pixarmesh.models.pretrained import from_pretrained

__all__ = ["PixARMesh", "build_model", "from_pretrained", "generate_objects", "generate_tokens", "SamplingConfig",
           "GeneratedObject"]
