"""`make demo`: the main job on the embedded toy world, run stage by stage.

Each stage runs only once the piece it needs exists; stages that are not built yet are listed as
such, never faked. The full chain (toy world -> preprocessing -> stage-1 and stage-2 training ->
inference with GT and predicted-like inputs -> evaluation table) is the target of the demo issue.
"""

from __future__ import annotations

from pathlib import Path

from pixarmesh.config import load_config, save_config

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs" / "toy"

# (stage, what it needs) for the stages that do not exist yet, in pipeline order
_PENDING = [
    ("toy world", "pixarmesh.data (make-toy-data)"),
    ("mesh preprocessing", "pixarmesh.preprocess"),
    ("stage-1 and stage-2 training", "pixarmesh.train"),
    ("inference on the test split", "pixarmesh.infer"),
    ("evaluation and the paper's tables", "pixarmesh.eval"),
]


def run_demo(out: str | Path) -> int:
    out = Path(out)
    print(f"PixARMesh demo -> {out}")
    for name in ("stage1", "stage2"):
        cfg = load_config(CONFIG_DIR / f"{name}.yaml")
        path = save_config(cfg, out / f"{name}.config.yaml")
        print(f"  [done] resolved configs/toy/{name}.yaml -> {path}")
    for stage, needs in _PENDING:
        print(f"  [not built yet] {stage} (needs {needs})")
    return 0
