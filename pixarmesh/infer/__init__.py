"""Scene inference: one image -> all its objects placed in the scene, written as PLY / GLB / PNG + JSON.

- `scene`: one image's objects generated in one batched constrained call, placed by box fit;
- `baseline`: the reference baseline (class mean box at the observed centroid, class medoid mesh);
- `runner`: either predictor over a split, resumable, writing the fixed prediction format + summary;
- `prediction`: the prediction.json format (writer and checking reader);
- `export`: PLY and GLB writing; `preview`: the input image beside a render of the reconstruction;
- `loading`: a checkpoint's model and its run config; `commands`: what `pixarmesh infer` / `baseline` do.
"""
