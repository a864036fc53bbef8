"""The toy world: procedural furniture and rooms, ray-cast rendering, written in the packed schema."""

from pixarmesh.data.toy.writer import generate_toy_world

__all__ = ["generate_toy_world"]
