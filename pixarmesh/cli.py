"""The one `pixarmesh` command and its subcommands.

Argument definitions live here, implementations in their layers; an implementation is imported only
when its subcommand runs, so `pixarmesh --help` stays fast. Add a subcommand by adding a parser in one
of the `_add_*_parsers` groups that `build_parser` calls, and a `_run_<name>` function that imports and
calls its layer.

Errors: `main` is the one error path. Every expected failure (`EXPECTED_ERRORS`: a
`pixarmesh.errors.UserError` such as a bad config, bad data, bad weights, an output folder the command
may not write, a missing device; an `OSError` about a path; a `ValueError` from a layer's input check)
prints one line, `error: <message>`, and exits with code 2, from any subcommand. A `_run_<name>`
function therefore catches nothing: it lets the layer's error through, or raises `UserError` itself.
Anything else is a bug and keeps its traceback. A `--device` option is checked here before the
subcommand runs (each of `reproduce`'s comma-separated `--devices` in `_run_reproduce`). Path options are plain strings (`type=str`), never parsed as YAML. A command line
argparse rejects (an unknown option, a missing argument) takes the same path: one line naming the
command and the problem, exit code 2.
"""

from __future__ import annotations

import argparse
import os
import sys

from pixarmesh.errors import DeviceError, UserError


class CommandLineError(UserError):
    """A command line argparse rejects."""


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors raised as `CommandLineError` (subparsers inherit the class)."""

    def error(self, message: str):
        raise CommandLineError(f"{self.prog}: {message} (see {self.prog} --help)")


def number(kind: type, check: str):
    """An argparse `type` for a numeric option: `kind` (int or float) inside the range `check`, declared as
    the config schema declares a field's (`pixarmesh.fields.Range`: "> 0", ">= 1", "[0, 1)" ...; finite)."""
    from pixarmesh.fields import Range

    rng = Range.parse(check)

    def convert(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None
        if not rng.contains(value):
            raise argparse.ArgumentTypeError(f"must be {rng.describe()}, got {text}")
        return value

    convert.__name__ = kind.__name__  # argparse names the type in its own messages
    return convert


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="pixarmesh",
        description="PixARMesh: single-image scene reconstruction as autoregressive pose + mesh tokens.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_inspect_parsers(sub)
    _add_train_eval_parsers(sub)
    _add_data_parsers(sub)
    _add_photo_parsers(sub)
    _add_run_parsers(sub)
    return parser


def _add_inspect_parsers(sub) -> None:
    """The subparsers of `config show`, `model info`."""
    p = sub.add_parser("config", help="inspect configs")
    config_sub = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    show = config_sub.add_parser("show", help="print the resolved config (bases merged, overrides applied)")
    show.add_argument("config", help="YAML config file")
    show.add_argument("overrides", nargs="*", help="section.key=value overrides (values parsed as YAML)")
    show.add_argument("--no-comments", action="store_true", help="omit the per-field help comments")
    show.set_defaults(func=_run_config_show)

    p = sub.add_parser("model", help="inspect models")
    model_sub = p.add_subparsers(dest="model_command", metavar="ACTION", required=True)
    info = model_sub.add_parser("info", help="print one JSON line of parameter counts (built on the meta device)")
    info.add_argument("config", help="YAML config file")
    info.add_argument("overrides", nargs="*", help="section.key=value overrides (values parsed as YAML)")
    info.set_defaults(func=_run_model_info)


def _add_train_eval_parsers(sub) -> None:
    """The subparsers of `train`, `eval`, `reproduce`."""
    p = sub.add_parser("train", help="train or resume (one process, or many under torchrun / SLURM)")
    p.add_argument("--config", required=True, help="YAML config file")
    p.add_argument("overrides", nargs="*", help="section.key=value overrides (values parsed as YAML)")
    p.set_defaults(func=_run_train)

    p = sub.add_parser("eval", help="score prediction folders with the reference protocol; write metrics.json and the tables")
    p.add_argument("--pred", nargs="+", required=True, help="prediction folder(s) of `pixarmesh infer` (first = main)")
    p.add_argument("--baseline", nargs="*", default=[], help="prediction folder(s) of `pixarmesh baseline`")
    p.add_argument("--data", required=True, help="dataset root (packed/, meta/)")
    p.add_argument("--split", default="test", help="split the predictions were made on")
    p.add_argument("--out", required=True, help="output folder: metrics.json, details.json, table.md, table.tex")
    p.add_argument("--config", default=None, help="YAML config whose eval section sets the protocol (default: the paper's)")
    p.add_argument("--device", default=None, help="torch device for the alignment (default: cpu)")
    p.add_argument("--eval-data", default=None, help="released evaluation-data folder: GT meshes, scene points and boxes from it")
    p.add_argument("--pred-layout", choices=("ours", "official"), default="ours",
                   help="official: --pred folders hold {uid}_{obj}.ply / {uid}.glb (see pixarmesh.eval.official)")
    p.add_argument("--levels", choices=("object", "scene", "both"), default="both",
                   help="levels scored (official layout: object files and scene files come in different folders)")
    p.add_argument("overrides", nargs="*", help="eval.key=value overrides, e.g. eval.restarts=8")
    p.set_defaults(func=_run_eval)
    _add_reproduce_parser(sub)


def _add_data_parsers(sub) -> None:
    """The subparsers of `demo`, `make-toy-data`, `check-data`, `preprocess`."""
    p = sub.add_parser("demo", help="run the pipeline on the embedded toy world (what `make demo` runs)")
    p.add_argument("--out", default="runs/demo", help="output folder")
    p.set_defaults(func=_run_demo)

    p = sub.add_parser("make-toy-data", help="write a procedural toy world in the packed 3D-FRONT schema")
    p.add_argument("--out", required=True, help="output folder (packed/, meshes/, meta/, pred/, summary.json; only these "
                                                   "are replaced, atomically; a non-empty folder it did not write is refused)")
    _add_overwrite_arg(p)
    p.add_argument("--scenes", type=int, default=20, help="rooms to generate (one image each)")
    p.add_argument("--seed", type=number(int, ">= 0"), default=0, help="random seed (same seed, same arrays)")
    p.add_argument("--height", type=int, default=484, help="image height in pixels")
    p.add_argument("--width", type=int, default=648, help="image width in pixels")
    p.add_argument("--models-per-class", type=int, default=None,
                   help="furniture models per class shared by all rooms (default: max(2, ceil(scenes / 4)))")
    p.add_argument("--test-scenes", type=number(int, ">= 0"), default=None, help="scenes in the test split (default ~20 %%)")
    p.add_argument("--val-scenes", type=number(int, ">= 0"), default=None, help="scenes in the val split (default ~10 %%)")
    p.set_defaults(func=_run_make_toy_data)

    p = sub.add_parser("check-data", help="check a packed dataset against the conventions the code assumes (frames, bounds, mirrored instances, subsets) on a few rows")
    p.add_argument("--data", required=True, help="dataset root (packed/, meta/)")
    p.add_argument("--split", default="train", help="split whose rows are checked")
    p.add_argument("--rows", type=number(int, ">= 1"), default=8, help="rows to check (seeded random choice)")
    p.add_argument("--seed", type=number(int, ">= 0"), default=0, help="seed of the row choice")
    p.add_argument("--json", default=None, help="also write the report to this JSON file")
    p.set_defaults(func=_run_check_data)

    p = sub.add_parser("preprocess", help="high-poly meshes -> artist-compatible meshes + records (merge, planar + quadric decimation, Hausdorff selection)")
    p.add_argument("input", help="folder of meshes (recursive: .obj .ply .glb .off) or a list file (one path per line)")
    p.add_argument("--out", required=True, help="output folder: <rel>/<stem>.ply + .json per mesh, summary.json")
    p.add_argument("--name-from", choices=("stem", "parent"), default="stem",
                   help="name each output after the input's file stem, or its folder (3D-FUTURE's <model_id>/raw_model.obj "
                        "-> <model_id>.ply, the name the dataset looks up; with --include raw_model.obj)")
    p.add_argument("--include", default=None, metavar="GLOB",
                   help="only input files whose name matches GLOB (e.g. raw_model.obj)")
    p.add_argument("--workers", type=number(int, ">= 1"), default=1, help="worker processes")
    p.add_argument("--max-tokens", type=number(int, ">= 1"), default=None, help="reject meshes that need more tokens under any configured tokenizer")
    p.add_argument("--tokenizers", default="edgerunner,bpt", help="comma-separated tokenizers to count tokens with ('' for none)")
    p.add_argument("--tau", type=number(float, "> 0"), default=0.01, help="Hausdorff threshold of the selection rule (canonical frame)")
    p.add_argument("--qs", default="128,256,512,1024", help="comma-separated quantization levels q (merge distance 1/q)")
    p.add_argument("--targets", default="800,2000,4000", help="comma-separated face targets of the quadric collapse")
    p.add_argument("--hausdorff-samples", type=number(int, ">= 1"), default=20000, help="face samples per direction of the Hausdorff distance")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_preprocess)


def _add_photo_parsers(sub) -> None:
    """The subparsers of `perceive`, `reconstruct`."""
    p = sub.add_parser("perceive", help="Depth Pro + Grounded-SAM + floor gravity over a folder of photos, in the predicted-input formats")
    p.add_argument("input", help="folder of images (.jpg .png ...)")
    p.add_argument("--out", required=True, help="output folder: pred/depth, pred/masks, pred/camera (intrinsics, gravity), summary.json")
    _add_perception_args(p)
    p.add_argument("--overwrite", action="store_true", help="redo images a previous run into --out finished")
    p.set_defaults(func=_run_perceive)

    p = sub.add_parser("reconstruct", help="one photo -> scene GLB, per-object meshes, objects.json, preview PNG (perception + scene inference)")
    p.add_argument("image", help="the photo (.jpg .png ...)")
    p.add_argument("--checkpoint", required=True, help="run dir, checkpoints/ folder, step folder or model.safetensors")
    p.add_argument("--out", required=True, help="output folder (scene.glb, objects/, objects.json, preview.png, inference/: "
                                                   "only these are replaced, atomically; a non-empty folder it did not write is refused)")
    _add_overwrite_arg(p)
    _add_perception_args(p)
    p.add_argument("--temperature", type=number(float, ">= 0"), default=0.0, help="sampling temperature (0 = greedy)")
    p.add_argument("--seed", type=number(int, ">= 0"), default=0, help="sampling seed")
    p.add_argument("--max-new-tokens", type=number(int, ">= 1"), default=None, help="token cap per object (default: model.max_seq_len - 1)")
    _add_grow_boxes_arg(p)
    p.set_defaults(func=_run_reconstruct)


def _add_run_parsers(sub) -> None:
    """The subparsers of `infer`, `import-weights`, `baseline`."""
    p = sub.add_parser("infer", help="reconstruct every image of a split: per-object PLYs, scene GLBs, preview PNG, prediction.json")
    p.add_argument("--checkpoint", required=True, help="run dir, checkpoints/ folder, step folder or model.safetensors")
    _add_inference_args(p)
    p.add_argument("--layout", choices=("pred", "gt"), default="pred", help="gt: pose tokens forced to the GT boxes, only meshes generated")
    p.add_argument("--temperature", type=number(float, ">= 0"), default=0.0, help="sampling temperature (0 = greedy)")
    p.add_argument("--top-k", type=number(int, ">= 0"), default=0, help="top-k filtering (0 = off)")
    p.add_argument("--top-p", type=number(float, "(0, 1]"), default=1.0, help="nucleus filtering (1 = off)")
    p.add_argument("--seed", type=number(int, ">= 0"), default=0, help="sampling seed")
    p.add_argument("--max-new-tokens", type=number(int, ">= 1"), default=None, help="token cap per object after <bos> (default model.max_seq_len - 1)")
    p.add_argument("--device", default=None, help="torch device (default: cuda when available, else cpu)")
    p.add_argument("--gt-face-counts", action="store_true", help="oracle/debug: condition on the GT face counts instead of 0 = unknown")
    _add_grow_boxes_arg(p)
    p.set_defaults(func=_run_infer)

    p = sub.add_parser("import-weights", help="convert released weights (Hugging Face layout or hub id) into a run dir that infer, train.init_from and from_pretrained load")
    p.add_argument("variant", help="released model family: edgerunner or bpt (one mapping module per family in pixarmesh/models/convert/)")
    p.add_argument("src", help="checkpoint folder (config.json + model.safetensors / shards / pytorch_model.bin), file, or hub id in the local cache")
    p.add_argument("--encoder", default=None, help="the base pair's point-encoder folder or hub id (e.g. zx1239856/edgerunner-pc-encoder, zx1239856/miche-encoder-bpt)")
    p.add_argument("--out", required=True, help="run dir to write: config.yaml, checkpoints/last/model.safetensors, import_report.json")
    p.add_argument("--config", default=None, help="base config for what the weights do not fix (data, tokenizer, image encoder; default: the schema's paper settings)")
    p.add_argument("overrides", nargs="*", help="section.key=value overrides of the base config")
    _add_overwrite_arg(p)
    p.set_defaults(func=_run_import_weights)

    p = sub.add_parser("baseline", help="reference baseline: class mean box at the observed centroid holding the class medoid mesh")
    _add_inference_args(p)
    p.add_argument("--train-split", default=None, help="split the class statistics come from (default data.train_split)")
    p.add_argument("--max-candidates", type=number(int, ">= 1"), default=32, help="most meshes per class the medoid is chosen among")
    p.add_argument("--no-classes", action="store_true",
                   help="ignore class labels: the all-classes mean box and medoid for every object (method baseline_no_classes)")
    p.set_defaults(func=_run_baseline)


def _add_reproduce_parser(sub) -> None:
    p = sub.add_parser("reproduce", help="table1: the paper's Table 1 (+ layout, faces, runtime) from a checkpoint and the evaluation data")
    p.add_argument("what", choices=("table1",), help="what to reproduce")
    p.add_argument("--checkpoint", required=True, help="run dir of ours, or a released checkpoint (official-format "
                   "folder or hub id in the local cache), imported into OUT/imported/ and reused")
    p.add_argument("--variant", default=None, help="released model family of an imported checkpoint (default: from its "
                   "config.json model_type)")
    p.add_argument("--data", required=True, help="dataset root (packed/, processed/)")
    p.add_argument("--eval-data", required=True, help="released evaluation-data folder (see README, Evaluation)")
    p.add_argument("--out", required=True, help="output folder: table1.md, table1.tex, metrics.json, infer_*/, eval_*/ (resumable)")
    p.add_argument("--config", default=None, help="YAML config whose eval section sets the protocol, and the base "
                   "config of an import (default: the paper's)")
    p.add_argument("--device", "--devices", dest="devices", default=None, help="torch device(s), comma-separated: one "
                   "inference process each (default: every visible GPU, else cpu)")
    p.add_argument("--max-new-tokens", type=number(int, ">= 1"), default=None, help="token cap per object (default model.max_seq_len - 1)")
    p.add_argument("overrides", nargs="*", help="eval.key=value overrides, e.g. eval.restarts=6")
    p.set_defaults(func=_run_reproduce)


def _run_reproduce(args: argparse.Namespace) -> int:
    cfg = _config(args)
    _check_out_apart(args, checkpoint=args.checkpoint, data=args.data, eval_data=args.eval_data)
    from pixarmesh.data.eval_data import EvalData
    from pixarmesh.reproduce import reproduce_table1

    EvalData(args.eval_data)  # a missing folder is named as such, before any inference
    devices = None if args.devices is None else [d.strip() for d in args.devices.split(",") if d.strip()]
    for d in devices or [None]:
        check_device(d)
    result = reproduce_table1(args.checkpoint, args.data, args.eval_data, args.out, cfg.eval, devices or None,
                              args.max_new_tokens, variant=args.variant, config=args.config, overrides=args.overrides)
    print(result["table"])
    print(f"wrote {args.out}/table1.md, table1.tex, metrics.json")
    return 0


def _add_grow_boxes_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--grow-boxes", type=number(float, "[0, 0.5)"), default=None, metavar="QUANTILE",
                   help="grow each decoded box along its own axes to hold the object's observed points between their "
                        "QUANTILE and 1-QUANTILE quantiles (e.g. 0.02; default off, as in the paper)")


def _add_overwrite_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true",
                   help="write into a non-empty --out folder this command did not write, replacing only its own outputs")


def _add_inference_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="dataset root (packed/, processed/, meta/, pred/)")
    p.add_argument("--split", default="test", help="split to reconstruct")
    p.add_argument("--subset", default=None, help="subset file of image ids, e.g. meta/test_scene.jsonl (relative to --data or a path)")
    p.add_argument("--out", required=True, help="output folder: {uid}/prediction.json + meshes, summary.json (resumable)")
    p.add_argument("--depth", choices=("gt", "pred"), default="gt", help="depth input")
    p.add_argument("--masks", choices=("gt", "pred"), default="gt", help="instance masks input")
    p.add_argument("--eval-data", default=None, help="released evaluation-data folder: pred depth / masks = its aligned Depth Pro / Grounded-SAM")


def _add_perception_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--depth-model", default=None, help="Depth Pro: local folder or hub id (default apple/DepthPro-hf)")
    p.add_argument("--seg-models", nargs=2, default=(None, None), metavar=("GDINO", "SAM"),
                   help="GroundingDINO and SAM: local folders or hub ids (default IDEA-Research/grounding-dino-base facebook/sam-vit-huge)")
    p.add_argument("--intrinsics", default=None, help="fx,fy,cx,cy in pixels (default: Depth Pro's focal estimate, centred principal point)")
    p.add_argument("--device", default=None, help="torch device (default: cuda when available, else cpu)")
    p.add_argument("--min-mask-pixels", type=number(int, ">= 0"), default=1000, help="drop instance masks with fewer pixels")


def _config(args: argparse.Namespace):
    """The config of `args.config` (None: schema defaults) with `args.overrides` (ConfigError names what is wrong)."""
    from pixarmesh.config import load_config

    return load_config(args.config, args.overrides)


def _check_out_apart(args: argparse.Namespace, **inputs) -> None:
    """OutputExistsError when `--out` is a file or one of the command's input folders (`io.check_output_apart`)."""
    from pixarmesh.io import check_output_apart

    check_output_apart(args.out, {"--" + k.replace("_", "-"): v for k, v in inputs.items()})


def _check_eval_data_used(args: argparse.Namespace) -> None:
    """UserError when --eval-data is given but neither input comes from it (it gives only predicted inputs)."""
    if args.eval_data is not None and args.depth == "gt" and args.masks == "gt":
        raise UserError(f"--eval-data {args.eval_data} has no effect with --depth gt --masks gt: it gives the "
                        f"predicted depth and masks (add --depth pred and/or --masks pred, or drop --eval-data)")


def _run_config_show(args: argparse.Namespace) -> int:
    from pixarmesh.config import dump_config

    cfg = _config(args)
    sys.stdout.write(dump_config(cfg, comments=not args.no_comments))
    return 0


def _run_model_info(args: argparse.Namespace) -> int:
    import json

    from pixarmesh.models.info import model_info

    cfg = _config(args)
    print(json.dumps(model_info(cfg)))
    return 0


EXIT_PREEMPTED = 3  # `pixarmesh train` stopped by SIGTERM/SIGUSR1 after saving: requeue and resume


def _run_train(args: argparse.Namespace) -> int:
    cfg = _config(args)
    from pixarmesh.train.trainer import train

    result = train(cfg)
    if result.stopped_early:
        print(f"stopped by {result.stopped_early} at step {result.step}; checkpoint saved in "
              f"{cfg.train.run_dir}/checkpoints (rerun the same command to resume)", file=sys.stderr)
        return EXIT_PREEMPTED
    return 0


def _run_eval(args: argparse.Namespace) -> int:
    cfg = _config(args)  # without --config: the paper's protocol defaults plus the overrides
    _check_out_apart(args, pred=args.pred, baseline=args.baseline, data=args.data, eval_data=args.eval_data)
    from pixarmesh.eval.report import LEVELS, run_eval

    metrics = run_eval(args.pred, args.data, args.out, cfg.eval, baseline_dirs=args.baseline,
                       split=args.split, device=args.device, eval_data=args.eval_data, pred_layout=args.pred_layout,
                       levels=LEVELS[args.levels])
    print(metrics["table"])
    print(f"wrote {args.out}/metrics.json, table.md, table.tex")
    return 0


def _run_demo(args: argparse.Namespace) -> int:
    from pixarmesh.demo import run_demo

    return run_demo(main, args.out)


def _run_make_toy_data(args: argparse.Namespace) -> int:
    import json

    from pixarmesh.data.toy import generate_toy_world

    summary = generate_toy_world(args.out, args.scenes, args.seed, args.height, args.width,
                                 models_per_class=args.models_per_class, test_scenes=args.test_scenes,
                                 val_scenes=args.val_scenes, overwrite=args.overwrite)
    print(json.dumps(summary, indent=1))
    return 0


def _run_check_data(args: argparse.Namespace) -> int:
    """Exit 0 when every check passes, 1 when one fails, 2 when the dataset cannot be read."""
    import json

    from pixarmesh.data.checks import check_dataset, format_report
    from pixarmesh.io import atomic_write_text

    report = check_dataset(args.data, args.split, args.rows, args.seed)
    print(format_report(report))
    if args.json:
        atomic_write_text(args.json, json.dumps(report, indent=1))
    return 0 if report["ok"] else 1


def _int_list(text: str, flag: str) -> tuple[int, ...]:
    try:
        values = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UserError(f"{flag} must be comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise UserError(f"{flag} needs at least one value, each >= 1, got {text!r}")
    return values


def _run_preprocess(args: argparse.Namespace) -> int:
    import json
    import logging

    from pixarmesh.preprocess import run_preprocess
    from pixarmesh.tokenizers import available_tokenizers

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    _check_out_apart(args, input=args.input)
    ints = {"qs": _int_list(args.qs, "--qs"), "targets": _int_list(args.targets, "--targets")}
    tokenizers = tuple(x.strip() for x in args.tokenizers.split(",") if x.strip())
    unknown = [t for t in tokenizers if t not in available_tokenizers()]
    if unknown:
        raise UserError(f"--tokenizers: unknown {', '.join(unknown)} (known: {', '.join(available_tokenizers())})")
    for flag, value in (("--workers", args.workers), ("--hausdorff-samples", args.hausdorff_samples),
                        ("--max-tokens", args.max_tokens)):
        if value is not None and value < 1:
            raise UserError(f"{flag} must be >= 1, got {value}")
    if not args.tau > 0:
        raise UserError(f"--tau must be > 0, got {args.tau}")
    summary = run_preprocess(
        args.input, args.out, workers=args.workers, max_tokens=args.max_tokens, progress=not args.no_progress,
        name_from=args.name_from, include=args.include,
        tokenizers=tokenizers, tau=args.tau, hausdorff_samples=args.hausdorff_samples, **ints,
    )
    brief = {k: summary[k] for k in ("total", "ok", "rejected", "failed", "skipped")}
    print(json.dumps({**brief, "faces_mean": summary["faces"].get("mean"), "summary": f"{args.out}/summary.json"}))
    return 0


def _perception_inputs(args: argparse.Namespace):
    """(intrinsics or None, PerceptionSettings) from the shared perception options."""
    from pixarmesh.perception.depth import parse_intrinsics
    from pixarmesh.perception.frontend import PerceptionSettings
    from pixarmesh.perception.instances import InstanceSettings

    intrinsics = parse_intrinsics(args.intrinsics) if args.intrinsics else None
    if args.min_mask_pixels < 0:
        raise UserError(f"--min-mask-pixels must be >= 0, got {args.min_mask_pixels}")
    return intrinsics, PerceptionSettings(instances=InstanceSettings(min_pixels=args.min_mask_pixels))


def _run_reconstruct(args: argparse.Namespace) -> int:
    import json
    import logging

    from pixarmesh.perception.reconstruct import reconstruct

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    intrinsics, settings = _perception_inputs(args)
    doc = reconstruct(args.image, args.checkpoint, args.out, args.depth_model, args.seg_models[0],
                      args.seg_models[1], intrinsics, args.device, settings, temperature=args.temperature,
                      seed=args.seed, max_new_tokens=args.max_new_tokens, grow_boxes=args.grow_boxes,
                      overwrite=args.overwrite)
    print(json.dumps({"objects": len(doc["objects"]), "failed": len(doc["failed_objects"]),
                      "scene": f"{args.out}/scene.glb" if doc["scene"] else None, "json": f"{args.out}/objects.json",
                      "preview": f"{args.out}/preview.png"}))
    return 0


def _run_perceive(args: argparse.Namespace) -> int:
    import json
    import logging

    from pixarmesh.perception.runner import run_perceive

    _check_out_apart(args, input=args.input)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    intrinsics, settings = _perception_inputs(args)
    summary = run_perceive(args.input, args.out, args.depth_model, args.seg_models[0], args.seg_models[1],
                           intrinsics, args.device, settings, overwrite=args.overwrite)
    brief = {k: summary[k] for k in ("total", "ok", "failed", "skipped", "no_floor", "objects")}
    print(json.dumps({**brief, "summary": f"{args.out}/summary.json"}))
    return 0


def _print_inference_summary(summary: dict, out: str) -> None:
    import json

    brief = {"images": {k: v for k, v in summary["images"].items() if k != "failed_reasons"},
             "objects": {k: summary["objects"][k] for k in ("total", "ok", "failed")},
             "coverage": summary["coverage"], "seconds_per_image": summary["seconds_per_image"],
             "summary": f"{out}/summary.json"}
    print(json.dumps(brief))


def _run_infer(args: argparse.Namespace) -> int:
    from pixarmesh.infer.commands import infer

    _check_out_apart(args, checkpoint=args.checkpoint, data=args.data, eval_data=args.eval_data)
    _check_eval_data_used(args)
    summary = infer(args.checkpoint, args.data, args.out, args.split, args.subset, args.depth, args.masks,
                    args.layout, args.temperature, args.top_k, args.top_p, args.seed, args.max_new_tokens,
                    args.device, args.gt_face_counts, args.grow_boxes, eval_data=args.eval_data)
    _print_inference_summary(summary, args.out)
    return 0


def _run_import_weights(args: argparse.Namespace) -> int:
    from pixarmesh.models.convert import REPORT, import_weights

    report = import_weights(args.variant, args.src, args.out, encoder=args.encoder, config=args.config,
                            overrides=args.overrides + [f"train.run_dir={args.out}"], overwrite=args.overwrite)
    print(report.summary())
    print(f"wrote {args.out}/config.yaml, {args.out}/checkpoints/last/model.safetensors, {args.out}/{REPORT}")
    return 0


def _run_baseline(args: argparse.Namespace) -> int:
    from pixarmesh.infer.commands import baseline

    _check_out_apart(args, data=args.data, eval_data=args.eval_data)
    _check_eval_data_used(args)
    summary = baseline(args.data, args.out, args.split, args.subset, args.depth, args.masks, args.train_split,
                       args.max_candidates, use_classes=not args.no_classes, eval_data=args.eval_data)
    _print_inference_summary(summary, args.out)
    return 0


# --------------------------------------------------------------------------------------------------
# The one error path (module docstring).

EXPECTED_ERRORS = (UserError, OSError, ValueError)
UsageError = UserError  # the name a subcommand's own option check may raise it under


def error_line(e: BaseException) -> str:
    """`error: <message>` on one line; an OSError names its path."""
    if isinstance(e, OSError) and not isinstance(e, UserError) and e.filename is not None:
        target = f"{e.filename} -> {e.filename2}" if e.filename2 is not None else str(e.filename)
        text = f"{target}: {e.strerror or e}"
    else:
        text = str(e) or type(e).__name__
    return "error: " + " ".join(text.split())


def check_device(device: str | None) -> None:
    """DeviceError unless `device` (a `--device` value; None: the command's own choice) exists on this machine."""
    if device is None:
        return
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError):
        raise DeviceError(f"--device {device!r} is not a torch device (e.g. cpu, cuda, cuda:1, mps)") from None
    if dev.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0 or (dev.index or 0) >= count:
            raise DeviceError(f"--device {device}: this machine has {count} CUDA device(s) "
                              f"(torch {torch.__version__}); use --device cpu")
    elif dev.type == "mps" and not torch.backends.mps.is_available():
        raise DeviceError(f"--device {device}: MPS is not available here; use --device cpu")


def _take_late_overrides(parser: argparse.ArgumentParser, args: argparse.Namespace, extra: list[str]) -> None:
    """`key=value` words after a subcommand's options go to its overrides (argparse gives its `overrides`
    positional only the words before the first option when other positionals come first, as in
    `import-weights VARIANT SRC --out DIR key=value`); any other leftover is a usage error."""
    if not extra:
        return
    if hasattr(args, "overrides") and all("=" in w and not w.startswith("-") for w in extra):
        args.overrides = [*args.overrides, *extra]
        return
    parser.error(f"unrecognized arguments: {' '.join(extra)}")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        _take_late_overrides(parser, args, extra)
        if not getattr(args, "func", None):
            parser.print_help()
            return 0
        check_device(getattr(args, "device", None))
        return int(args.func(args) or 0)
    except EXPECTED_ERRORS as e:
        if os.environ.get("PIXARMESH_TRACEBACK"):
            raise
        print(error_line(e), file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
