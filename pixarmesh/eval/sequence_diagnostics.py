"""How far a checkpoint has learned its object sequences: what greedy decoding would do after each GT prefix.

`greedy_hits(model, batch, grammar)`: one teacher-forced pass over the batch's GT sequences; for
every target, whether the grammar-constrained arg-max after the GT prefix is the GT token. That
arg-max is exactly the token greedy `generate_tokens` picks when forced with the same prefix (the
tests check this against generation), so the hits also say how long generation follows the GT:

`agreeing_run(hits, valid, forced)`: per row, the number of tokens greedy decoding reproduces after
`forced` forced GT tokens (`<bos>` included) before its first difference, and whether it reproduces
the rest of the sequence exactly.

`summarize(hits, valid, mesh_start, ...)`: pose and mesh accuracy, accuracy by mesh position, and
the agreeing runs after forcing the pose and the first k mesh tokens. A model that has learned its
training meshes reproduces them once their first tokens are forced; one that has not leaves them
within a few tokens, whatever the conditioning.

`mesh_identity(generated, truth, catalogue, class_of, k)`: which catalogue model a freely generated
mesh starts as (its first k mesh tokens), against the object's own model: the right model, another
model of its class, a model of another class, or no catalogue model. Once a model has learned its
meshes, the start decides the rest, so this says whether the model knows which mesh an object is.
`scripts/sequence_diagnostics.py` runs all of it over a split.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["greedy_hits", "agreeing_run", "summarize", "mesh_identity", "MESH_WINDOWS", "IDENTITIES"]

# Mesh-token position windows [start, end) reported by `summarize` (None: to the end)
MESH_WINDOWS = ((0, 8), (8, 32), (32, 128), (128, 512), (512, None))
# What a generated mesh starts as, relative to the object's own model (`mesh_identity`)
IDENTITIES = ("right model", "other model of its class", "model of another class", "no catalogue model")


@torch.no_grad()
def greedy_hits(model, batch: dict, grammar, pad_id: int, num_faces: torch.Tensor | None = None,
                chunk: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """(hits (B, T - 1) bool, valid (B, T - 1) bool) for the targets tokens[:, 1:] of `batch`.

    hits[b, j]: the grammar-constrained arg-max of the logits after tokens[b, : j + 1] is tokens[b, j + 1].
    valid[b, j]: tokens[b, j + 1] is a real target (not `pad_id`). `num_faces` (B,) conditions on face
    counts as `generate_objects` does (None: 0 = unknown, what `infer` uses). The grammar masks are
    applied `chunk` positions at a time, so no (B, T, V) mask is held. A GT sequence the grammar
    rejects is a ValueError naming the row, the position and the token.
    """
    was_training = model.training
    model.eval()
    try:
        cond = model.encode(batch)  # (B, L, D)
        tokens = batch["tokens"]  # (B, T) <bos> pose <sep> mesh <eos> <pad>...
        logits, _ = model.decoder(tokens[:, :-1], cond, num_faces=num_faces)  # (B, T - 1, V)
    finally:
        model.train(was_training)
    allowed, next_state = grammar.torch_tables(tokens.device)  # (S, V), (S, V)
    logits = logits[..., : allowed.shape[1]]  # vocabulary padding rows (model.vocab_pad_multiple) never win
    state = torch.full((tokens.shape[0],), grammar.start, dtype=torch.long, device=tokens.device)  # (B,)
    states = []
    for j in range(tokens.shape[1] - 1):
        state = next_state[state, tokens[:, j]]  # the state after tokens[:, : j + 1]
        states.append(state)
    states = torch.stack(states, dim=1)  # (B, T - 1)
    targets = tokens[:, 1:]  # (B, T - 1)
    valid = targets != pad_id
    rejected = valid & ~allowed[states, targets]  # (B, T - 1)
    if bool(rejected.any()):
        rows = rejected.any(1).nonzero()[:, 0].tolist()
        where = [(r, int(rejected[r].nonzero()[0, 0]) + 1) for r in rows]
        raise ValueError("GT sequences the grammar rejects: " + ", ".join(
            f"row {r} at token {t} (id {int(tokens[r, t])})" for r, t in where))
    choice = torch.empty_like(targets)
    for a in range(0, targets.shape[1], chunk):
        mask = allowed[states[:, a:a + chunk]]  # (B, c, V)
        choice[:, a:a + chunk] = logits[:, a:a + chunk].float().masked_fill_(~mask, float("-inf")).argmax(-1)
    return (choice == targets) & valid, valid


def agreeing_run(hits: np.ndarray, valid: np.ndarray, forced: int) -> tuple[np.ndarray, np.ndarray]:
    """(agreeing tokens (B,) int, exact (B,) bool) of greedy decoding forced with the first `forced` GT tokens.

    Generation then predicts target index forced - 1 onward; it agrees with the GT up to its first miss.
    `exact`: no miss in the rest of the sequence (also true for a row with no targets left).
    """
    hits, valid = np.asarray(hits, bool), np.asarray(valid, bool)
    if forced < 1:
        raise ValueError(f"at least <bos> is forced, got forced={forced}")
    rest_hit, rest_valid = hits[:, forced - 1:], valid[:, forced - 1:]  # (B, R), R may be 0
    if rest_hit.shape[1] == 0:  # everything forced: nothing left to disagree on
        return np.zeros(len(hits), np.int64), np.ones(len(hits), bool)
    miss = rest_valid & ~rest_hit
    first = np.where(miss.any(1), miss.argmax(1), rest_valid.sum(1))  # (B,) index of the first miss
    return first.astype(np.int64), ~miss.any(1)


def summarize(hits: np.ndarray, valid: np.ndarray, mesh_start: int, prefixes=(0, 6, 24),
              windows=MESH_WINDOWS) -> dict:
    """Accuracy and agreeing runs of a split's hits; `mesh_start`: tokens up to and including `<sep>`.

    Keys: `objects`, `pose_accuracy` (the pose tokens and `<sep>`, which the grammar forces),
    `mesh_accuracy` (mesh tokens and `<eos>`), `mesh_accuracy_by_position` ({"a-b": accuracy or None} over the windows of mesh target
    positions), and `after_prefix` ({k: {"objects" with targets left, their "mean" and "median" agreeing
    tokens and "exact" fraction}} with the pose and the first k mesh tokens forced).
    """
    hits, valid = np.asarray(hits, bool), np.asarray(valid, bool)
    pose = slice(0, mesh_start - 1)  # targets 1 .. mesh_start - 1: pose tokens and <sep>
    mesh = slice(mesh_start - 1, None)

    def acc(h, v):
        return float(h[v].mean()) if v.any() else None

    by_pos = {}
    mh, mv = hits[:, mesh], valid[:, mesh]
    for a, b in windows:
        by_pos[f"{a}-{'' if b is None else b}"] = acc(mh[:, a:b], mv[:, a:b])
    after = {}
    for k in prefixes:
        run, exact = agreeing_run(hits, valid, mesh_start + k)
        left = valid[:, mesh_start + k - 1:].any(1)  # rows with targets after the prefix
        after[int(k)] = {"objects": int(left.sum()), "mean": float(run[left].mean()) if left.any() else None,
                         "median": float(np.median(run[left])) if left.any() else None,
                         "exact": float(exact[left].mean()) if left.any() else None}
    return {"objects": int(len(hits)), "pose_accuracy": acc(hits[:, pose], valid[:, pose]),
            "mesh_accuracy": acc(mh, mv), "mesh_accuracy_by_position": by_pos, "after_prefix": after}


def mesh_identity(generated: np.ndarray, truth: str, catalogue: dict[str, np.ndarray], class_of: dict[str, int],
                  k: int) -> str:
    """One of `IDENTITIES`: what the generated mesh tokens (M,) start as, for an object of model `truth`.

    A catalogue model (tokens (M_i,) per model id, classes in `class_of`) matches when its first k
    tokens equal the generated ones (a mesh shorter than k must be matched whole). Models sharing
    their first k tokens all match; "right model" wins if `truth` is among them, then its class.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if truth not in class_of:
        raise ValueError(f"model {truth!r} is not in the catalogue's classes")
    start = np.asarray(generated, np.int64)[:k]
    matches = [m for m, t in catalogue.items()
               if len(start) == min(k, len(t)) and np.array_equal(np.asarray(t, np.int64)[:k], start)]
    if truth in matches:
        return IDENTITIES[0]
    if any(class_of[m] == class_of[truth] for m in matches):
        return IDENTITIES[1]
    return IDENTITIES[2] if matches else IDENTITIES[3]
