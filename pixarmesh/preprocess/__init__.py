"""Layer 3: turn high-poly assets into artist-compatible meshes (paper, supplementary "Data Pre-processing").

Per mesh and quantization level q in {128, 256, 512, 1024}: merge vertices closer than 1/q in the
canonical frame, planar decimation, quadric-error edge collapse to 800 / 2000 / 4000 faces; the
Hausdorff distance of every candidate to the original picks one (tau = 0.01: fewest faces under tau,
else the lowest distance). `process_mesh` does one mesh, `run_preprocess` a folder or list of files.
"""

from __future__ import annotations

__all__ = ["process_mesh", "run_preprocess", "select_candidate", "planar_decimate"]


def __getattr__(name: str):
    # lazy: importing the package must not pull in pymeshlab
    if name == "process_mesh":
        from pixarmesh.preprocess.pipeline import process_mesh

        return process_mesh
    if name == "run_preprocess":
        from pixarmesh.preprocess.runner import run_preprocess

        return run_preprocess
    if name == "select_candidate":
        from pixarmesh.preprocess.select import select_candidate

        return select_candidate
    if name == "planar_decimate":
        from pixarmesh.preprocess.planar import planar_decimate

        return planar_decimate
    raise AttributeError(f"module 'pixarmesh.preprocess' has no attribute {name!r}")
