"""`make demo`: the whole pipeline on the embedded toy world, on the CPU, from nothing.

It runs the same `pixarmesh` subcommands a user would, printing each one:

1. `make-toy-data`: a toy world in the packed 3D-FRONT schema (data/toy);
2. `preprocess`: artist-compatible canonical meshes (data/toy/processed);
3. `train` stage 1 (the pose prefix and the first 48 mesh tokens), then stage 2 (full sequence) from
   the stage-1 weights;
4. `infer` on the test split with GT inputs and with predicted-like inputs (depth with a scale/shift
   error, imperfect masks), its decoded boxes grown to hold each object's observed points
   (`--grow-boxes`, see `DEMO_INFER`), and on the same inputs two baselines: `baseline --no-classes`
   (the all-classes mean box and medoid mesh for every object: the information the model has) and
   `baseline` (per-class means, handed each object's GT class, which the model never sees: an oracle);
5. `eval` of the six prediction folders; the table is printed and written with metrics.json.

The verdict compares the model with the same-information baseline on both inputs; the oracle's
rows stay in the table and its count is printed beside it.

Every stage is resumable: a rerun reuses the toy world when its parameters match, skips finished
meshes and images, and resumes training from its checkpoints (a finished run returns at once).
Runs made with other settings (world, resolved stage configs, inference flags, eval protocol; see `demo_stamp`) are
removed first, so a resumed demo never reuses a stale model. Delete `runs/demo` and `data/toy` to
start over by hand.
"""

from __future__ import annotations

import hashlib
import json
import shlex
import shutil
import time
from collections.abc import Callable
from pathlib import Path

from pixarmesh.io import atomic_write_text

REPO = Path(__file__).resolve().parent.parent

# The demo's toy world: rooms, image size, a small shared furniture catalogue, and split sizes (many
# rooms to train on, few to evaluate: evaluation is the slowest step per image)
DEMO_WORLD = {"scenes": 120, "seed": 0, "height": 192, "width": 256, "models_per_class": 2, "test_scenes": 12,
              "val_scenes": 6}
# Model inference flags: decoded boxes grown to hold the central 96% of each object's observed points
# (the tiny model's boxes come out too small; test box IoU 14% -> 41% on GT inputs). Off in the paper.
DEMO_INFER = ["--grow-boxes", "0.02"]
# The evaluation protocol on the CPU (the paper's constants are the defaults of `pixarmesh eval`).
# Every visible object is scored: the reference's 1600-pixel mask rule is meant for 484x648 images,
# and the toy images have 6x fewer pixels.
DEMO_PROTOCOL = ["eval.points_per_mesh=1500", "eval.fit_points=800", "eval.restarts=6",
                 "eval.object_steps=25", "eval.scene_steps=40", "eval.min_mask_area=0"]
# Metrics where lower is better; every other compared metric is higher-is-better
_LOWER_IS_BETTER = {("object", "cd"), ("scene", "cd"), ("scene", "cd_s")}
_COMPARED = [("object", "cd"), ("object", "f_score"), ("scene", "cd"), ("scene", "cd_s"), ("scene", "f_score"),
             ("layout", "box_iou")]


def _run(command: Callable[[list[str]], int | None], args: list[str]) -> None:
    print(f"\n$ pixarmesh {shlex.join(args)}", flush=True)
    t0 = time.perf_counter()
    rc = command(args)
    print(f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    if rc not in (0, None):
        raise SystemExit(f"demo: `pixarmesh {args[0]}` failed with exit code {rc}")


# The folders under the demo's output that depend on the world and the configs
_RUN_FOLDERS = ("stage1", "stage2", "infer_pred", "infer_gt", "baseline_pred", "baseline_gt", "baseline_no_classes_pred",
                "baseline_no_classes_gt", "eval")
STAMP = "demo_stamp.json"


def demo_stamp() -> dict:
    """What the demo's runs depend on: the world, the resolved stage configs, inference flags and the eval protocol."""
    from pixarmesh.config import dump_config, load_config

    def digest(stage: str) -> str:
        text = dump_config(load_config(REPO / "configs" / "toy" / f"{stage}.yaml"), comments=False)
        return hashlib.sha256(text.encode()).hexdigest()

    return {"world": dict(DEMO_WORLD), "stage1": digest("stage1"), "stage2": digest("stage2"),
            "infer": list(DEMO_INFER), "protocol": list(DEMO_PROTOCOL)}


def _clear_stale_runs(out: Path) -> None:
    """Remove the demo's runs when they were made with other settings (a resumed run would reuse them)."""
    stamp = out / STAMP
    have = json.loads(stamp.read_text()) if stamp.is_file() else None
    stale = [out / f for f in _RUN_FOLDERS if (out / f).exists()]
    if have != demo_stamp() and stale:
        print(f"\n(the demo's settings changed since the runs in {out} were made: starting them over)")
        for folder in stale:
            shutil.rmtree(folder)


def _world_matches(data: Path) -> bool:
    summary = data / "summary.json"
    if not summary.is_file():
        return False
    have = json.loads(summary.read_text())
    return all(have.get(k) == v for k, v in DEMO_WORLD.items())


# The baseline the model is judged against sees what the model sees (no class labels); the class
# baseline is handed each object's GT class, which the model never sees, so it is an oracle
SAME_INFORMATION = "baseline_no_classes"
ORACLE = "baseline"


def compare_to_baseline(metrics: dict, method: str = SAME_INFORMATION
                        ) -> list[tuple[str, str, float | None, float | None, bool]]:
    """(inputs, metric, model, baseline, model is better) for each model run and the `method` run with its inputs."""
    rows = []
    runs = metrics["runs"]
    for model in (r for r in runs if r["method"] == "pixarmesh"):
        base = next((r for r in runs if r["method"] == method and r["inputs"] == model["inputs"]), None)
        if base is None:
            continue
        label = ", ".join(f"{v} {k}" for k, v in model["inputs"].items() if k in ("depth", "masks"))
        for section, key in _COMPARED:
            a, b = model[section][key], base[section][key]
            better = a is not None and b is not None and ((a < b) if (section, key) in _LOWER_IS_BETTER else (a > b))
            rows.append((label, f"{section}.{key}", a, b, better))
    return rows


def verdict(metrics: dict) -> list[str]:
    """The demo's closing lines: each comparison with the same-information baseline, better or not, then
    how many the model wins against it and against the oracle."""

    def fmt(x: float | None) -> str:
        return "—" if x is None else f"{x:.4g}"

    fair, oracle = compare_to_baseline(metrics, SAME_INFORMATION), compare_to_baseline(metrics, ORACLE)
    lines = ["Model versus the same-information baseline (`baseline --no-classes`, same inputs):"]
    lines += [f"  [{'better' if better else 'NOT better'}] {inputs:22s} {name:16s} model {fmt(a):>9s}  "
              f"baseline {fmt(b):>9s}" for inputs, name, a, b, better in fair]
    lines.append(f"The model beats the same-information baseline on {sum(r[4] for r in fair)} of {len(fair)} "
                 f"comparisons, and the oracle baseline (GT classes) on {sum(r[4] for r in oracle)} of {len(oracle)}.")
    return lines


def run_demo(command: Callable[[list[str]], int | None], out: str | Path = "runs/demo",
             data: str | Path = "data/toy") -> int:
    """Run the pipeline; `command(args)` runs one `pixarmesh` subcommand (`pixarmesh.cli.main`, which
    passes itself, so this module does not import the CLI that imports it)."""
    out, data = Path(out), Path(data)
    t0 = time.perf_counter()
    print(f"PixARMesh demo: toy world in {data}, runs in {out}")
    if _world_matches(data):
        print(f"\n(reusing the toy world in {data})")
    else:
        w = DEMO_WORLD
        _run(command, ["make-toy-data", "--out", str(data), "--scenes", str(w["scenes"]), "--seed", str(w["seed"]),
              "--height", str(w["height"]), "--width", str(w["width"]), "--models-per-class", str(w["models_per_class"]),
              "--test-scenes", str(w["test_scenes"]), "--val-scenes", str(w["val_scenes"]), "--overwrite"])
        if (data / "processed").is_dir():  # the demo's own preprocessing of the previous world: start it over
            shutil.rmtree(data / "processed")
    _clear_stale_runs(out)
    atomic_write_text(out / STAMP, json.dumps(demo_stamp(), indent=1) + "\n")
    _run(command, ["preprocess", str(data / "meshes"), "--out", str(data / "processed"), "--workers", "2", "--no-progress"])
    common = [f"data.root={data}"]
    _run(command, ["train", "--config", str(REPO / "configs/toy/stage1.yaml"), f"train.run_dir={out / 'stage1'}", *common])
    _run(command, ["train", "--config", str(REPO / "configs/toy/stage2.yaml"), f"train.run_dir={out / 'stage2'}",
          f"train.init_from={out / 'stage1' / 'checkpoints' / 'last'}", *common])
    preds, bases = [], []
    for inputs in ("pred", "gt"):
        flags = ["--depth", inputs, "--masks", inputs]
        pred, base = out / f"infer_{inputs}", out / f"baseline_{inputs}"
        _run(command, ["infer", "--checkpoint", str(out / "stage2"), "--data", str(data), "--split", "test", "--out", str(pred),
              *flags, *DEMO_INFER])
        _run(command, ["baseline", "--data", str(data), "--split", "test", "--out", str(base), *flags])
        _run(command, ["baseline", "--data", str(data), "--split", "test", "--out",
                       str(out / f"baseline_no_classes_{inputs}"), *flags, "--no-classes"])
        preds.append(str(pred))
        bases += [str(base), str(out / f"baseline_no_classes_{inputs}")]
    _run(command, ["eval", "--pred", *preds, "--baseline", *bases, "--data", str(data), "--out", str(out / "eval"), *DEMO_PROTOCOL])

    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    print("\n" + "\n".join(verdict(metrics)))
    print(f"Scenes (GLB, preview PNG): {out}/infer_pred/*/ and {out}/infer_gt/*/; "
          f"metrics: {out}/eval/metrics.json; table: {out}/eval/table.md")
    print(f"Demo finished in {time.perf_counter() - t0:.0f} s.")
    return 0
