"""PixARMesh: single-image indoor scene reconstruction as one autoregressive token stream per object.

Each object is predicted as `<bos> pose <sep> mesh <eos>`: its gravity-aligned box as 8 corners in the
mesh vertex vocabulary, then its artist-style canonical mesh (EdgeRunner or BPT tokens). Layers, from
the bottom: geometry -> tokenizers -> data, preprocess -> models -> train, infer, eval, perception ->
cli. A layer imports only the layers below it; `config`, `schema` and `io` sit under all of them.
"""

__version__ = "0.1.0"
