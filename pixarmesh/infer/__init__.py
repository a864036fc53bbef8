"""Scene inference: one image -> all its objects placed in the scene, written as PLY / GLB / PNG + JSON.

- `scene`: one image's objects generated in one batched constrained call, placed by box fit;
- `baseline`: the reference baseline (class mean box at the observed centroid, class medoid mesh);
- `runner`: either method over a split, resumable, writing the fixed prediction format;
- `export`: PLY and GLB writing; `preview`: the input image beside a render of the reconstruction;
- `prediction`: the prediction.json format (writer and reader).
"""
