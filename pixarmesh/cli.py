"""The one `pixarmesh` command and its subcommands.

Argument definitions live here, implementations in their layers; an implementation is imported only
when its subcommand runs, so `pixarmesh --help` stays fast. Add a subcommand by adding a parser in
`build_parser` and a `_run_<name>` function that imports and calls its layer.
"""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pixarmesh",
        description="PixARMesh: single-image scene reconstruction as autoregressive pose + mesh tokens.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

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

    p = sub.add_parser("demo", help="run the pipeline on the embedded toy world (what `make demo` runs)")
    p.add_argument("--out", default="runs/demo", help="output folder")
    p.set_defaults(func=_run_demo)

    p = sub.add_parser("make-toy-data", help="write a procedural toy world in the packed 3D-FRONT schema")
    p.add_argument("--out", required=True, help="output folder (packed/, meshes/, meta/, pred/; replaced atomically)")
    p.add_argument("--scenes", type=int, default=20, help="rooms to generate (one image each)")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same arrays)")
    p.add_argument("--height", type=int, default=484, help="image height in pixels")
    p.add_argument("--width", type=int, default=648, help="image width in pixels")
    p.set_defaults(func=_run_make_toy_data)
    return parser


def _run_config_show(args: argparse.Namespace) -> int:
    from pixarmesh.config import ConfigError, dump_config, load_config

    try:
        cfg = load_config(args.config, args.overrides)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    sys.stdout.write(dump_config(cfg, comments=not args.no_comments))
    return 0


def _run_model_info(args: argparse.Namespace) -> int:
    import json

    from pixarmesh.config import ConfigError, load_config
    from pixarmesh.models.info import model_info

    try:
        cfg = load_config(args.config, args.overrides)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(model_info(cfg)))
    return 0


def _run_demo(args: argparse.Namespace) -> int:
    from pixarmesh.demo import run_demo

    return run_demo(args.out)


def _run_make_toy_data(args: argparse.Namespace) -> int:
    import json

    from pixarmesh.data.toy import generate_toy_world

    try:
        summary = generate_toy_world(args.out, args.scenes, args.seed, args.height, args.width)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=1))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
