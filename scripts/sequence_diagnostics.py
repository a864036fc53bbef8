"""How far a checkpoint has learned its object sequences, and how long greedy decoding follows them.

Over the objects of a split (GT depth and masks, no augmentation; face counts unknown as in `infer`,
or the GT ones with `--face-counts gt`), one
teacher-forced pass per batch gives the grammar-constrained arg-max after every GT prefix, which is
the token greedy decoding would choose there (`pixarmesh.eval.sequence_diagnostics`). Printed:
- pose and mesh accuracy, and the mesh accuracy by token position;
- with the pose and the first k mesh tokens forced, how many tokens greedy decoding then reproduces
  before leaving the GT, and how many sequences it reproduces to the end;
- left to itself (greedy, nothing forced), which catalogue model each object's generated mesh starts
  as (`--identity K`: its first K mesh tokens against those of every model of the train split and of
  this one): the right model, another of its class, one of another class, or none. The JSON also
  lists it per object (`identity.per_object`: uid, inst_id, model_id, identity), to join with the
  per-object scores of `pixarmesh eval` (`details.json`).

Run it on the train split to see whether the model has learned its training meshes at all, and on
the test split to see whether it knows which mesh an object is:

    .venv/bin/python scripts/sequence_diagnostics.py --checkpoint runs/demo/stage2 --data data/toy --split train

Writes `--out` (default: sequence_diagnostics_SPLIT_STEP.json in the checkpoint's run dir, STEP the
folder of the weights that were loaded: step_00000400, last, ...).
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pixarmesh.data.collate import collate_objects  # noqa: E402
from pixarmesh.data.dataset import ObjectDataset  # noqa: E402
from pixarmesh.data.front3d import DataError  # noqa: E402
from pixarmesh.data.schema import is_object_class  # noqa: E402
from pixarmesh.eval.sequence_diagnostics import IDENTITIES, greedy_hits, mesh_identity, summarize  # noqa: E402
from pixarmesh.infer.loading import load_inference_model, write_run_report  # noqa: E402
from pixarmesh.models.generate import SamplingConfig, generate_objects  # noqa: E402
from pixarmesh.tokenizers.sequence import parse_object_sequence  # noqa: E402


def _at_least(low: int):
    def parse(text: str) -> int:
        value = int(text)
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value
    return parse


def catalogue(ds: ObjectDataset, splits: list[str]) -> tuple[dict, dict]:
    """({model id: mesh tokens}, {model id: class}) of the visible object models of `splits` that tokenize.

    A model's class is that of its first visible instance; unreadable images and meshes are passed over
    (the scored objects' own models are added from their samples if they are missing here).
    """
    tokens, class_of = {}, {}
    for split in dict.fromkeys(splits):
        table = ds.reader.object_table(split)
        for row in range(len(table["uid"])):
            if all(m in tokens for m in table["model_ids"][row]):
                continue  # nothing new in this image: do not decode it
            try:
                rec = ds.reader.record(split, row)
            except DataError:
                continue
            for ob in rec.objects:
                cls = rec.object_class(ob.inst_id)
                if ob.model_id in tokens or not is_object_class(cls):
                    continue
                try:
                    tokens[ob.model_id] = ds.mesh_tokens(ob.model_id)
                except ValueError:  # no processed mesh (DataError) or a mesh the tokenizer rejects
                    continue
                class_of[ob.model_id] = cls
    return tokens, class_of


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True, help="run dir, step folder or model.safetensors")
    p.add_argument("--data", required=True, help="dataset root")
    p.add_argument("--split", default="test")
    p.add_argument("--batch", type=_at_least(1), default=16, help="objects per forward pass")
    p.add_argument("--max-objects", type=_at_least(1), default=None, help="score only the first N objects of the split")
    p.add_argument("--prefixes", type=_at_least(0), nargs="+", default=[0, 6, 24],
                   help="mesh tokens forced after the pose before greedy decoding is compared")
    p.add_argument("--face-counts", choices=("unknown", "gt"), default="unknown",
                   help="condition on face count 0 = unknown (as `infer` does) or on the GT counts (`infer --gt-face-counts`)")
    p.add_argument("--identity", type=_at_least(0), default=8,
                   help="mesh tokens of free greedy generation matched against the catalogue's meshes (0: skip)")
    p.add_argument("--out", default=None, help="JSON path (default: RUN/sequence_diagnostics_SPLIT.json)")
    args = p.parse_args(argv)

    cfg, model, tok = load_inference_model(args.checkpoint, args.data)
    ds = ObjectDataset(cfg, args.split, train=False, stage=2, tokenizer=tok)
    ds.set_epoch(0)
    n = len(ds) if args.max_objects is None else min(len(ds), args.max_objects)
    if n == 0:
        print(f"error: no objects in split {args.split!r} of {args.data}", file=sys.stderr)
        return 2
    device = next(model.parameters()).device
    grammar = tok.grammar()
    width = 0
    hits, valid = [], []
    identities = []
    if args.identity:
        room = cfg.model.max_seq_len - tok.pose_length - 1
        if args.identity > room:
            print(f"error: --identity {args.identity} does not fit model.max_seq_len {cfg.model.max_seq_len} "
                  f"after the pose (at most {room})", file=sys.stderr)
            return 2
        models, class_of = catalogue(ds, [cfg.data.train_split, args.split])
        sampling = SamplingConfig(max_new_tokens=tok.pose_length + 1 + args.identity)  # pose, <sep>, K mesh tokens
    for start in range(0, n, args.batch):
        samples = [ds[i] for i in range(start, min(start + args.batch, n))]
        batch = {k: (v.to(device) if hasattr(v, "to") else v) for k, v in collate_objects(samples, tok.pad_id).items()}
        try:
            h, v = greedy_hits(model, batch, grammar, tok.pad_id,
                               batch["num_faces"] if args.face_counts == "gt" else None)  # (B, T - 1) each
        except ValueError as e:
            ids = ", ".join(f"row {start + i} = {s['uid']} inst {s['inst_id']} ({s['model_id']})" for i, s in enumerate(samples))
            print(f"error: objects {start}..{start + len(samples) - 1} of {args.split} ({ids}): {e}", file=sys.stderr)
            return 2
        hits.append(h.cpu().numpy())
        valid.append(v.cpu().numpy())
        width = max(width, h.shape[1])
        if args.identity:
            gens = generate_objects(model, batch, tok, sampling,
                                    num_faces=batch["num_faces"] if args.face_counts == "gt" else None)
            for s in samples:  # a scored object's own model is always in the catalogue
                if s["model_id"] not in models:
                    models[s["model_id"]], class_of[s["model_id"]] = ds.mesh_tokens(s["model_id"]), s["class_id"]
            identities += [{"uid": s["uid"], "inst_id": int(s["inst_id"]), "model_id": s["model_id"],
                            "identity": mesh_identity(parse_object_sequence(tok, g.tokens).mesh_tokens, s["model_id"],
                                                      models, class_of, args.identity)}
                           for g, s in zip(gens, samples, strict=True)]

    def stack(parts):  # rows of different lengths, padded with False
        return np.concatenate([np.pad(x, ((0, 0), (0, width - x.shape[1]))) for x in parts])

    mesh_start = tok.pose_length + 2  # <bos> pose <sep>
    result = {"checkpoint": str(args.checkpoint), "split": args.split,
              "face_counts": args.face_counts,
              **summarize(stack(hits), stack(valid), mesh_start, prefixes=args.prefixes)}
    if args.identity:
        starts = Counter(tuple(t[: args.identity].tolist()) for t in models.values())
        result["identity"] = {"tokens": args.identity, "catalogue_models": len(models),
                              "models_sharing_their_start": sum(c for c in starts.values() if c > 1),
                              **{name: sum(o["identity"] == name for o in identities) for name in IDENTITIES},
                              "per_object": identities}

    def pct(x):
        return "  —  " if x is None else f"{100 * x:5.1f}"

    print(f"{result['objects']} objects of {args.split}, {args.checkpoint}, face counts {args.face_counts}; "
          "greedy arg-max after the GT prefix (teacher-forced):")
    print(f"  pose accuracy {pct(result['pose_accuracy'])} %   mesh accuracy {pct(result['mesh_accuracy'])} %")
    print("  mesh accuracy by token position: "
          + ", ".join(f"{k} {pct(v)} %" for k, v in result["mesh_accuracy_by_position"].items()))
    print("  tokens greedy decoding reproduces after the pose and k forced mesh tokens:")
    for k, r in result["after_prefix"].items():
        if r["objects"]:
            print(f"    k = {k:3d}: mean {r['mean']:7.1f}, median {r['median']:6.0f}, "
                  f"reproduced to the end {pct(r['exact'])} % of {r['objects']}")
    if args.identity:
        r = result["identity"]
        print(f"  free greedy generation, first {args.identity} mesh tokens against {r['catalogue_models']} catalogue "
              "models: " + ", ".join(f"{name} {r[name]}" for name in IDENTITIES) + f" (of {result['objects']}; "
              f"{r['models_sharing_their_start']} models share their start with another)")
    print(f"wrote {write_run_report(args.checkpoint, f'sequence_diagnostics_{args.split}', result, args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
