"""Layer 3: the packed 3D-FRONT reader, the toy world in the same schema, per-object samples, collate.

- `schema`: packed columns, class table, depth / panoptic / predicted-input encodings;
- `front3d`: the reader (save_to_disk folders or parquet files, evaluation subsets, predicted inputs);
- `toy`: the procedural toy world writer (`pixarmesh make-toy-data`);
- `dataset`, `sampling`, `augment`, `collate`: per-object training / inference samples and batches.
"""
