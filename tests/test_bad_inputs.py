"""Every CLI command on a table of bad inputs: exit code 2, one `error:` line naming the key, file or
value, no traceback, and nothing outside the command's own outputs changed (the sandbox is
checksummed before and after each case). Most cases call `main(argv)` in-process; a few run the real
`python -m pixarmesh` to show that no traceback escapes the process."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest

from pixarmesh.cli import main

REPO = Path(__file__).resolve().parents[1]
TINY = str(REPO / "configs" / "toy" / "tiny.yaml")


def _checksums(root: Path, own: Path | None = None) -> dict[str, str]:
    """{relative path: sha256 or 'dir'} of everything under root, leaving out `own` (the command's outputs)."""
    out = {}
    for p in sorted(root.rglob("*")):
        if own is not None and (p == own or own in p.parents):
            continue
        out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
    return out


def _run_dir(root: Path, name: str, weights_tokenizer: str = "edgerunner", truncate: bool = False) -> Path:
    """A run dir with the tiny config and untrained weights (of another tokenizer's model when asked)."""
    from pixarmesh.config import load_config, save_config
    from pixarmesh.models.pixarmesh import build_model
    from pixarmesh.tokenizers import tokenizer_from_config
    from pixarmesh.train.checkpoint import CheckpointManager

    run = root / name
    cfg = load_config(TINY, [f"train.run_dir={run}"])
    other = [f"tokenizer.name={weights_tokenizer}", "tokenizer.resolution=null"] if weights_tokenizer != "edgerunner" else []
    weights_cfg = load_config(TINY, other)
    model = build_model(weights_cfg, tokenizer_from_config(weights_cfg.tokenizer))
    CheckpointManager(run).save(1, model.state_dict(), {"step": 1})
    save_config(cfg, run / "config.yaml")
    if truncate:
        weights = run / "checkpoints" / "last" / "model.safetensors"
        weights.write_bytes(weights.read_bytes()[:100])
    return run


def _bad_weight_sources(root: Path) -> None:
    """Checkpoint folders of the released layout whose index or .bin holds the wrong kind of object."""
    import json

    import torch

    (root / "src_index_list").mkdir()
    (root / "src_index_list" / "model.safetensors.index.json").write_text(json.dumps({"weight_map": ["a"]}))
    (root / "src_bin_list").mkdir()
    torch.save([torch.zeros(2)], root / "src_bin_list" / "pytorch_model.bin")


def _subset_files(root: Path) -> None:
    """Subset files naming no image or an image of no split; an evaluation-data folder with empty subsets."""
    import json

    (root / "subset_empty.jsonl").write_text("\n")
    (root / "subset_ghost.jsonl").write_text(json.dumps({"image_id": "nosuch", "width": 32, "height": 24}) + "\n")
    (root / "ed_empty").mkdir()
    for name in ("test_obj_sub_100.jsonl", "test_scene.jsonl"):
        (root / "ed_empty" / name).write_text("")


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory):
    """A folder holding everything the cases read: a toy world (no processed meshes), run dirs, user files."""
    from pixarmesh.data.toy import generate_toy_world

    root = tmp_path_factory.mktemp("bad_inputs")
    generate_toy_world(root / "world", 3, 0, 24, 32, models_per_class=1)
    _run_dir(root, "run")
    _run_dir(root, "run_bpt_weights", weights_tokenizer="bpt")
    _run_dir(root, "run_truncated", truncate=True)
    (root / "home" / "photos").mkdir(parents=True)
    (root / "home" / "thesis.tex").write_text("\\documentclass{article}")
    (root / "home" / "photos" / "a.png").write_bytes(b"\x89PNG not really")
    (root / "empty").mkdir()
    (root / "a_file").write_text("not a folder")
    _bad_weight_sources(root)
    _subset_files(root)
    (root / "latin1.yaml").write_bytes(b"base: " + TINY.encode() + "\ntrain:\n  run_dir: caf\xe9\n".encode("latin-1"))
    return root


# (name, argv with {root} for the sandbox, what the error line must name, the command's own output or None)
CASES = [
    ("toy-data-into-a-users-folder", ["make-toy-data", "--out", "{root}/home", "--scenes", "1"], "home is not empty", None),
    ("toy-data-into-a-file", ["make-toy-data", "--out", "{root}/a_file", "--scenes", "1"], "a_file is a file", None),
    ("toy-data-zero-scenes", ["make-toy-data", "--out", "{root}/new_world", "--scenes", "0"], "scenes must be >= 1", None),
    ("reconstruct-into-the-photos-folder", ["reconstruct", "{root}/home/photos/a.png", "--checkpoint", "{root}/run",
                                            "--out", "{root}/home/photos"], "photos is not empty", None),
    ("train-missing-data-root", ["train", "--config", TINY, "data.root={root}/nowhere", "train.run_dir={root}/t1"],
     "nowhere", "t1"),
    ("train-no-processed-meshes", ["train", "--config", TINY, "data.root={root}/world", "train.run_dir={root}/t2"],
     "processed", "t2"),
    ("train-micro-batch", ["train", "--config", TINY, "train.micro_batch_size=3"], "micro_batch_size 3 does not divide", None),
    ("train-lr-nan", ["train", "--config", TINY, "train.lr=.nan"], "train.lr must be >= 0, got nan", None),
    ("train-lr-inf", ["train", "--config", TINY, "train.lr=.inf"], "train.lr must be >= 0, got inf", None),
    ("train-grad-clip-negative", ["train", "--config", TINY, "train.grad_clip=-1"], "train.grad_clip must be > 0", None),
    ("train-config-not-utf8", ["train", "--config", "{root}/latin1.yaml"], "latin1.yaml: not a UTF-8", None),
    ("train-run-dir-is-a-file", ["train", "--config", TINY, "data.root={root}/world", "train.run_dir={root}/a_file"],
     "a_file is a file", None),
    ("infer-truncated-weights", ["infer", "--checkpoint", "{root}/run_truncated", "--data", "{root}/world",
                                 "--out", "{root}/o1"], "cannot read weights", "o1"),
    ("infer-other-tokenizers-weights", ["infer", "--checkpoint", "{root}/run_bpt_weights", "--data", "{root}/world",
                                        "--out", "{root}/o2"], "do not fit the model", "o2"),
    ("infer-missing-checkpoint", ["infer", "--checkpoint", "{root}/no_run", "--data", "{root}/world",
                                  "--out", "{root}/o3"], "no weights at", "o3"),
    ("infer-cuda-without-cuda", ["infer", "--checkpoint", "{root}/run", "--data", "{root}/world", "--out", "{root}/o4",
                                 "--device", "cuda:7"], "--device cuda:7", None),
    ("infer-data-named-2024", ["infer", "--checkpoint", "{root}/run", "--data", "{root}/2024", "--out", "{root}/o5"],
     "/2024", "o5"),
    ("infer-data-with-a-hash", ["infer", "--checkpoint", "{root}/run", "--data", "{root}/toy #8", "--out", "{root}/o6"],
     "toy #8", "o6"),
    ("baseline-data-named-null", ["baseline", "--data", "null", "--out", "{root}/o7"], "null", "o7"),
    ("eval-empty-predictions", ["eval", "--pred", "{root}/empty", "--data", "{root}/world", "--out", "{root}/e1"],
     "empty: no prediction.json", "e1"),
    ("eval-zero-restarts", ["eval", "--pred", "{root}/empty", "--data", "{root}/world", "--out", "{root}/e2",
                            "eval.restarts=0"], "eval.restarts must be >= 1, got 0", "e2"),
    ("eval-cuda-without-cuda", ["eval", "--pred", "{root}/empty", "--data", "{root}/world", "--out", "{root}/e3",
                                "--device", "cuda:7"], "--device cuda:7", None),
    ("check-data-missing-root", ["check-data", "--data", "{root}/nowhere"], "nowhere", None),
    ("check-data-json-uncreatable", ["check-data", "--data", "{root}/world", "--json", "{root}/a_file/report.json"],
     "a_file", None),
    ("preprocess-nothing-to-do", ["preprocess", "{root}/empty", "--out", "{root}/p1"], "no mesh files", "p1"),
    ("preprocess-missing-input", ["preprocess", "{root}/nowhere", "--out", "{root}/p2"], "nowhere", "p2"),
    ("preprocess-bad-qs", ["preprocess", "{root}/world/meshes", "--out", "{root}/p3", "--qs", "12x"], "--qs", "p3"),
    ("preprocess-unwritable-out", ["preprocess", "{root}/world/meshes", "--out", "{root}/a_file/p"], "a_file/p", None),
    ("config-show-typo", ["config", "show", TINY, "train.max_stepz=3"], "did you mean max_steps", None),
    ("model-info-bad-value", ["model", "info", TINY, "model.n_layer=0"], "model.n_layer must be >= 1", None),
    ("perceive-missing-folder", ["perceive", "{root}/nowhere", "--out", "{root}/q1"], "nowhere", "q1"),
    ("unknown-option", ["train", "--config", TINY, "--epochs", "3"], "unrecognized arguments: --epochs", None),
    ("missing-required-option", ["infer", "--checkpoint", "{root}/run"], "the following arguments are required", None),
    ("unknown-subcommand", ["trian"], "invalid choice: 'trian'", None),
    ("import-weights-missing-source", ["import-weights", "edgerunner", "{root}/nowhere", "--out", "{root}/w1"],
     "nowhere", "w1"),
    ("import-weights-unknown-variant", ["import-weights", "gpt2", "{root}/run", "--out", "{root}/w2"], "gpt2", "w2"),
    ("import-weights-into-a-users-folder", ["import-weights", "edgerunner", "{root}/nowhere", "--out", "{root}/home"],
     "home", None),
    ("reproduce-missing-eval-data", ["reproduce", "table1", "--checkpoint", "{root}/run", "--data", "{root}/world",
                                     "--eval-data", "{root}/nowhere", "--out", "{root}/r1"], "nowhere", "r1"),
    # numeric options are range-checked where they are declared (cli.number)
    ("infer-top-p-zero", ["infer", "--checkpoint", "{root}/run", "--data", "{root}/world", "--out", "{root}/o9",
                          "--top-p", "0"], "argument --top-p: must be in (0, 1], got 0", "o9"),
    ("infer-negative-temperature", ["infer", "--checkpoint", "{root}/run", "--data", "{root}/world", "--out",
                                    "{root}/o9", "--temperature", "-1"], "argument --temperature: must be >= 0", "o9"),
    ("baseline-zero-candidates", ["baseline", "--data", "{root}/world", "--out", "{root}/o9", "--max-candidates", "0"],
     "argument --max-candidates: must be >= 1, got 0", "o9"),
    ("check-data-zero-rows", ["check-data", "--data", "{root}/world", "--rows", "0"], "argument --rows: must be >= 1",
     None),
    ("toy-data-negative-seed", ["make-toy-data", "--out", "{root}/new_world", "--seed", "-1"],
     "argument --seed: must be >= 0, got -1", None),
    ("reconstruct-zero-tokens", ["reconstruct", "{root}/home/photos/a.png", "--checkpoint", "{root}/run", "--out",
                                 "{root}/o9", "--max-new-tokens", "0"], "argument --max-new-tokens: must be >= 1", None),
    # --out is never one of the command's input folders
    ("infer-out-is-the-data", ["infer", "--checkpoint", "{root}/run", "--data", "{root}/world", "--out", "{root}/world"],
     "is the --data folder", None),
    ("eval-out-is-the-predictions", ["eval", "--pred", "{root}/empty", "--data", "{root}/world", "--out", "{root}/empty"],
     "is the --pred folder", None),
    ("preprocess-out-is-the-input", ["preprocess", "{root}/world/meshes", "--out", "{root}/world/meshes"],
     "is the --input folder", None),
    ("reproduce-out-is-the-checkpoint", ["reproduce", "table1", "--checkpoint", "{root}/run", "--data", "{root}/world",
                                         "--eval-data", "{root}/empty", "--out", "{root}/run"], "is the --checkpoint folder", None),
    ("eval-out-below-a-file", ["eval", "--pred", "{root}/empty", "--data", "{root}/world", "--out", "{root}/a_file/e"],
     "a_file/e: cannot create this output folder: {root}/a_file is a file", None),
    ("check-data-json-is-a-folder", ["check-data", "--data", "{root}/world", "--json", "{root}/empty"],
     "empty: is a folder", None),
    # a run with nothing to do says so
    ("infer-empty-subset", ["infer", "--checkpoint", "{root}/run", "--data", "{root}/world", "--out", "{root}/o9",
                            "--subset", "{root}/subset_empty.jsonl"], "subset_empty.jsonl: lists no image", "o9"),
    ("infer-subset-of-no-image", ["infer", "--checkpoint", "{root}/run", "--data", "{root}/world", "--out", "{root}/o9",
                                  "--subset", "{root}/subset_ghost.jsonl"], "the subset names no image of split 'test'",
     "o9"),
    ("baseline-empty-subset", ["baseline", "--data", "{root}/world", "--out", "{root}/o9", "--subset",
                               "{root}/subset_empty.jsonl"], "subset_empty.jsonl: lists no image", "o9"),
    ("eval-official-layout-empty", ["eval", "--pred", "{root}/empty", "--pred-layout", "official", "--data",
                                    "{root}/world", "--out", "{root}/e4"], "nothing to score", "e4"),
    ("infer-eval-data-unused", ["infer", "--checkpoint", "{root}/run", "--data", "{root}/world", "--out", "{root}/o9",
                                "--eval-data", "{root}/empty"], "has no effect with --depth gt --masks gt", None),
    # a setting that would be ignored is an error
    ("config-order-with-bpt", ["config", "show", TINY, "tokenizer.name=bpt", "tokenizer.resolution=null",
                               "tokenizer.order=meto"], "order 'meto' is an EdgeRunner setting", None),
    ("config-reference-compat-with-edgerunner", ["config", "show", TINY, "tokenizer.reference_compat=true"],
     "reference_compat is a BPT setting", None),
    ("config-knn-without-normals", ["config", "show", TINY, "data.normal_estimator=knn"],
     "normal_estimator 'knn' has no effect", None),
    ("config-face-buckets-cross-attention", ["config", "show", TINY, "model.conditioning=cross_attention"],
     "face_buckets / face_rows are prefix-conditioning settings", None),
    ("model-info-no-hidden-unit", ["model", "info", TINY, "model.mlp_ratio=1e-9"], "mlp_ratio=1e-09 leaves no hidden unit",
     None),
    # released checkpoints holding the wrong kind of object
    ("import-weights-index-map-is-a-list", ["import-weights", "edgerunner", "{root}/src_index_list", "--out",
                                            "{root}/w3"], "weight_map must map each tensor name", "w3"),
    ("import-weights-bin-is-a-list", ["import-weights", "edgerunner", "{root}/src_bin_list", "--out", "{root}/w3"],
     "pytorch_model.bin: not a state dict of tensors", "w3"),
    ("reproduce-eval-data-is-a-file", ["reproduce", "table1", "--checkpoint", "{root}/run", "--data", "{root}/world",
                                       "--eval-data", "{root}/a_file", "--out", "{root}/r3"],
     "a_file: evaluation-data folder not found", "r3"),
    ("reproduce-override-after-the-options", ["reproduce", "table1", "--checkpoint", "{root}/run", "--data",
                                              "{root}/world", "--eval-data", "{root}/empty", "--out", "{root}/r3",
                                              "eval.restarts=0"], "eval.restarts must be >= 1", "r3"),
    ("reproduce-zero-restarts", ["reproduce", "table1", "eval.restarts=0", "--checkpoint", "{root}/run", "--data",
                                 "{root}/world", "--eval-data", "{root}/empty", "--out", "{root}/r2"],
     "eval.restarts must be >= 1", "r2"),
]


@pytest.mark.parametrize("name, argv, names, own", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gives_one_error_line_and_changes_nothing(sandbox, capsys, name, argv, names, own):
    args = [a.replace("{root}", str(sandbox)) for a in argv]
    names = names.replace("{root}", str(sandbox))
    own_path = sandbox / own if own else None
    before = _checksums(sandbox, own_path)
    capsys.readouterr()
    rc = main(args)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert names in lines[0], lines[0]
    assert _checksums(sandbox, own_path) == before


@pytest.mark.parametrize("argv, names", [
    (["train", "--config", "{root}/latin1.yaml"], "not a UTF-8"),
    (["infer", "--checkpoint", "{root}/run_bpt_weights", "--data", "{root}/world", "--out", "{root}/s1"],
     "do not fit the model"),
    (["make-toy-data", "--out", "{root}/home", "--scenes", "1"], "--overwrite"),
], ids=["config", "weights", "output-folder"])
def test_no_traceback_leaves_the_process(sandbox, argv, names):
    args = [a.replace("{root}", str(sandbox)) for a in argv]
    before = _checksums(sandbox, sandbox / "s1")
    r = subprocess.run([sys.executable, "-m", "pixarmesh", *args], capture_output=True, text=True, cwd=REPO,
                       timeout=300)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and r.stderr.startswith("error: ") and names in r.stderr
    assert len([line for line in r.stderr.splitlines() if line.strip()]) == 1, r.stderr
    assert _checksums(sandbox, sandbox / "s1") == before


def test_overwrite_replaces_only_the_commands_own_outputs(sandbox, tmp_path):
    home = tmp_path / "home"
    (home / "photos").mkdir(parents=True)
    (home / "thesis.tex").write_text("mine")
    before = _checksums(home)
    assert main(["make-toy-data", "--out", str(home), "--scenes", "1", "--height", "16", "--width", "16",
                 "--overwrite"]) == 0
    after = _checksums(home)
    assert {k: after[k] for k in before} == before


def test_path_arguments_are_paths_not_yaml_values(sandbox, capsys, monkeypatch):
    from pixarmesh.infer.loading import inference_config

    for name in ("2024", "toy #8", "null", "yes", "[a]"):
        assert inference_config(None, name, "gt", "gt").data.root == name
    monkeypatch.chdir(sandbox)
    assert main(["infer", "--checkpoint", "run", "--data", "2024", "--out", "o8"]) == 2
    assert capsys.readouterr().err == "error: 2024: packed dataset folder not found\n"


def test_a_nan_tensor_in_released_weights_is_refused(tmp_path):
    import torch
    from safetensors.torch import save_file

    from pixarmesh.models.convert import LazyTensors
    from pixarmesh.models.weights import WeightLoadError

    save_file({"ok": torch.ones(2), "bad": torch.tensor([1.0, float("nan")]), "ids": torch.arange(3)},
              str(tmp_path / "model.safetensors"))
    tensors = LazyTensors({k: tmp_path / "model.safetensors" for k in ("ok", "bad", "ids")})
    assert tensors["ok"].tolist() == [1.0, 1.0] and tensors["ids"].tolist() == [0, 1, 2]
    with pytest.raises(WeightLoadError, match="tensor 'bad' holds NaN"):
        tensors["bad"]


def test_an_empty_evaluation_subset_is_an_error(tmp_path):
    from pixarmesh.data.front3d import DataError, read_subset_file

    (tmp_path / "s.jsonl").write_text("\n\n")
    with pytest.raises(DataError, match="s.jsonl: lists no image"):
        read_subset_file(tmp_path / "s.jsonl")


def test_overrides_after_the_options_reach_the_config(capsys):
    # import-weights VARIANT SRC --out DIR key=value: the override is applied, not an unknown argument
    assert main(["import-weights", "edgerunner", "/nowhere", "--out", "/nowhere/run", "model.n_layer=0"]) == 2
    assert "no such file or folder" in capsys.readouterr().err  # the source is read first; the override parsed
    from pixarmesh.cli import _take_late_overrides, build_parser

    parser = build_parser()
    args, extra = parser.parse_known_args(["import-weights", "edgerunner", "src", "--out", "o", "model.n_layer=2"])
    _take_late_overrides(parser, args, extra)
    assert args.overrides == ["model.n_layer=2"]
    args, extra = parser.parse_known_args(["import-weights", "edgerunner", "src", "--out", "o", "stray"])
    with pytest.raises(Exception, match="unrecognized arguments: stray"):
        _take_late_overrides(parser, args, extra)
