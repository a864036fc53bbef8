"""Grammar-constrained batched generation of object sequences, and their decoding.

All objects of a scene run as one batch. Every row starts with `<bos>` right after the same prefix,
and all live rows advance one token per step, so their KV caches stay aligned without padding; when
a row finishes (its grammar state accepts, or it reaches SEP in stage-1 mode) or hits the token cap
it is dropped from the batch and from the cache, so it stops costing work. Finished rows are found
on the host only every `SamplingConfig.sync_every` steps (each check waits for the GPU); in between a
finished row keeps stepping, its tokens discarded, so what is returned does not change.

Each step is constrained by the tokenizer's DFA (`TokenGrammar.torch_tables`): logits of tokens not
allowed in a row's state are set to -inf, then ``state = next_state[state, token]``. Hence every
finished sequence parses. Logit rows past the grammar's ids (a padded vocabulary) are dropped first,
so padding ids are never generated. With `model.decode_constraint: official` the DFA is the released
EdgeRunner's constraint instead (`official_decoding.official_grammar`), the sequence is read as the
release reads it and each object records which of the two it was generated under (`decoding`). Sampling: greedy (``temperature=0``), temperature, top-k, top-p, drawn from
a seeded `torch.Generator`.

`generate_tokens` works on a decoder condition; `generate_objects` runs the full model on a batch
and returns, per object, the tokens and the decoded pose corners and canonical mesh (with a failure
reason when the row hit the cap).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from pixarmesh.models.decoder import Decoder
from pixarmesh.models.official_decoding import official_cleanup, official_grammar, parse_official
from pixarmesh.tokenizers.sequence import parse_object_sequence

__all__ = ["SamplingConfig", "generate_tokens", "generate_objects", "GeneratedObject", "filter_logits"]


@dataclass
class SamplingConfig:
    temperature: float = 0.0  # 0 = greedy
    top_k: int = 0  # 0 = off
    top_p: float = 1.0  # 1 = off
    max_new_tokens: int = 4096  # cap on tokens after <bos>
    seed: int = 0
    use_cache: bool = True  # False recomputes the whole sequence every step (reference / tests)
    # steps between host checks for finished rows (a GPU sync each); rows done in between ride along
    # masked and discarded: greedy output is the same for any value; sampled output (temperature > 0)
    # depends on it as it does on the batch's rows, since finished rows still draw until the check
    sync_every: int = 32
    # top-k / top-p on the raw logits, then the temperature (the released BPT's order, official-weights.md
    # §3.3 B11); False: temperature first. Set by generate_objects under model.decode_constraint: official
    filter_first: bool = False


def filter_logits(logits: torch.Tensor, top_k: int = 0, top_p: float = 1.0) -> torch.Tensor:
    """Set logits (B, V) outside the top-k and outside the top-p nucleus to -inf."""
    if top_k > 0 and top_k < logits.shape[-1]:
        kth = torch.topk(logits, top_k, dim=-1).values[:, -1:]  # (B, 1)
        logits = logits.masked_fill(logits < kth, float("-inf"))
    if top_p < 1.0:
        sorted_logits, order = torch.sort(logits, dim=-1, descending=True)
        probs = sorted_logits.softmax(-1)
        # drop a token when the mass before it already exceeds top_p (the first token always stays)
        drop_sorted = probs.cumsum(-1) - probs > top_p
        drop = torch.zeros_like(drop_sorted).scatter(-1, order, drop_sorted)
        logits = logits.masked_fill(drop, float("-inf"))
    return logits


def _choose(logits: torch.Tensor, s: SamplingConfig, gen: torch.Generator | None) -> torch.Tensor:
    if s.temperature <= 0:
        return logits.argmax(-1)
    if s.filter_first:
        logits = filter_logits(logits.float(), s.top_k, s.top_p) / s.temperature
    else:
        logits = filter_logits(logits.float() / s.temperature, s.top_k, s.top_p)
    probs = logits.softmax(-1)
    return torch.multinomial(probs, 1, generator=gen)[:, 0]


@torch.no_grad()
def generate_tokens(decoder: Decoder, cond: torch.Tensor, bos_id: int, grammar=None,
                    sampling: SamplingConfig | None = None, stop_state: int | None = None,
                    num_faces: torch.Tensor | None = None, stop_ids: tuple[int, ...] = (),
                    prefix: torch.Tensor | None = None) -> list[dict]:
    """Generate one sequence per row of `cond` (B, L, D).

    `grammar`: a `TokenGrammar` constraining every step (None = unconstrained, for benchmarks).
    A row finishes when its grammar state accepts, when it reaches `stop_state` (stage 1: pass
    ``grammar.mesh_start``), or (unconstrained) when it emits one of `stop_ids`. Returns, per row,
    ``{"tokens": (T,) int64 numpy with the leading <bos>, "finished": bool}``.

    `prefix` (B, P) int64, starting with <bos>: tokens forced before sampling starts (teacher forcing,
    e.g. `<bos> pose <sep>` for a given layout); they count toward the `max_new_tokens` cap.
    """
    s = sampling or SamplingConfig()
    if s.sync_every < 1:
        raise ValueError(f"sync_every must be >= 1, got {s.sync_every}")
    if not 1 <= s.max_new_tokens <= decoder.cfg.max_seq_len:
        raise ValueError(f"max_new_tokens must be in [1, max_seq_len={decoder.cfg.max_seq_len}], "
                         f"got {s.max_new_tokens}")
    device = cond.device
    b = cond.shape[0]
    gen = None
    if s.temperature > 0:
        gen = torch.Generator(device=device)
        gen.manual_seed(s.seed)
    if grammar is not None:
        allowed, next_state = grammar.torch_tables(device)  # (S, V) bool, (S, V) int64
        accepting = torch.as_tensor(grammar.accepting, device=device)
        stuck = ~allowed.any(-1)  # (S,) states with no way on (only the dead state in a sound grammar)
        if stop_state is not None:
            accepting = accepting.clone()
            accepting[stop_state] = True
        state = torch.full((b,), grammar.start, dtype=torch.long, device=device)
    stop = torch.tensor(list(stop_ids), dtype=torch.long, device=device)

    cap = s.max_new_tokens
    if prefix is None:
        prefix = torch.full((b, 1), bos_id, dtype=torch.long, device=device)
    prefix = prefix.to(device=device, dtype=torch.long)  # (B, P)
    p = prefix.shape[1]
    if prefix.shape[0] != b or p < 1 or p > cap + 1:
        raise ValueError(f"prefix must be (B={b}, 1..{cap + 1}) tokens, got {tuple(prefix.shape)}")
    out = torch.full((b, cap + 1), -1, dtype=torch.long, device=device)  # per original row
    out[:, :p] = prefix
    length = torch.full((b,), p, dtype=torch.long, device=device)
    finished = torch.zeros(b, dtype=torch.bool, device=device)
    rows = torch.arange(b, device=device)  # original index of each row still in the batch
    # (B_live,) per row of the batch: not done yet (found on the host every sync_every steps), its
    # length and whether it finished; written to `length` / `finished` at each check and at the end
    alive = torch.ones(b, dtype=torch.bool, device=device)
    end = length.clone()
    fin = finished.clone()
    if grammar is not None:
        bad = torch.zeros(p, b, dtype=torch.bool, device=device)  # (P, B) forced tokens the grammar rejects
        for j in range(p):
            bad[j] = ~allowed[state, prefix[:, j]]
            state = next_state[state, prefix[:, j]]
        if bool(bad.any()):  # one host sync for the whole prefix
            j = int(bad.any(1).nonzero()[0, 0])
            raise ValueError(f"forced prefix token {j} is not allowed by the grammar in rows "
                             f"{bad[j].nonzero()[:, 0].tolist()}")

    seq = prefix  # (B_live, t) only used without the cache
    faces = num_faces
    if s.use_cache:
        logits, cache = decoder.prefill(seq, cond, capacity_tokens=cap + 1, num_faces=faces)
    else:
        logits = decoder(seq, cond, num_faces=faces)[0][:, -1]

    for step in range(p, cap + 1):
        logits = logits.float()
        if grammar is not None:
            logits = logits[:, : allowed.shape[1]]  # rows past the grammar's ids (vocabulary padding) never win
            logits = logits.masked_fill(~allowed[state], float("-inf"))
            # rows done since the last check ride along until it (their tokens land past their end and are
            # never read); finite logits keep their draw valid in the dead state
            logits = logits.masked_fill(~alive[:, None], 0.0)
        tok = _choose(logits, s, gen)  # (B_live,)
        out[rows, step] = tok
        end = torch.where(alive, step + 1, end)
        if grammar is not None:
            state = next_state[state, tok]
            done = accepting[state] | stuck[state]  # a stuck row ends unfinished
        else:
            done = (tok[:, None] == stop).any(-1) if stop.numel() else torch.zeros_like(tok, dtype=torch.bool)
        ok = done if grammar is None else accepting[state]
        if step == cap:
            fin |= alive & ok
            break
        fin |= alive & done & ok
        alive = alive & ~done
        if (step - p + 1) % s.sync_every == 0:  # the only host sync of the loop
            length[rows], finished[rows] = end, fin
            keep = alive.nonzero()[:, 0]
            if keep.numel() == 0:
                break
            if keep.numel() < alive.numel():
                rows, tok, alive, end, fin = rows[keep], tok[keep], alive[keep], end[keep], fin[keep]
                cond = cond[keep]
                faces = faces[keep] if faces is not None else None
                if grammar is not None:
                    state = state[keep]
                if s.use_cache:
                    cache.keep(keep)
                else:
                    seq = seq[keep]
        if s.use_cache:
            logits = decoder.step(tok, cache)
        else:
            seq = torch.cat([seq, tok[:, None]], dim=1)
            logits = decoder(seq, cond, num_faces=faces)[0][:, -1]

    length[rows], finished[rows] = end, fin
    out, length, finished = out.cpu().numpy(), length.cpu().numpy(), finished.cpu().numpy()
    return [{"tokens": out[i, : length[i]].copy(), "finished": bool(finished[i])} for i in range(b)]


@dataclass
class GeneratedObject:
    tokens: np.ndarray  # (T,) int64, starting with <bos>
    corners: np.ndarray | None  # (8, 3) pose corners in the normalized scene frame
    vertices: np.ndarray | None  # (V, 3) canonical mesh (None in stage-1 mode or on failure)
    faces: np.ndarray | None  # (F, 3)
    error: str | None  # None when the sequence is complete and well formed
    decoding: str = "grammar"  # the constraint it was generated under: "grammar" or "official" (model.decode_constraint)


@torch.no_grad()
def generate_objects(model, batch: dict, tokenizer, sampling: SamplingConfig | None = None,
                     stage1: bool = False, num_faces: torch.Tensor | None = None,
                     prefix: torch.Tensor | None = None) -> list[GeneratedObject]:
    """Encode `batch` and generate every object in one constrained batch; decode pose and mesh.

    Face count is unknown at inference: the default `num_faces=None` uses embedding index 0.
    `prefix` (B, P): forced leading tokens (e.g. `<bos> pose <sep>` of a given layout), see `generate_tokens`.
    """
    s = sampling or SamplingConfig()
    decoding = getattr(model.cfg, "decode_constraint", "grammar")
    was_training = model.training
    model.eval()
    try:
        cond = model.encode(batch)
        if decoding == "official":
            g = official_grammar(tokenizer, model.decoder.wte.num_embeddings)
            s = dataclasses.replace(s, filter_first=True)
        else:
            g = tokenizer.grammar()
        rows = generate_tokens(model.decoder, cond, tokenizer.bos_id, g, s,
                               stop_state=g.mesh_start if stage1 else None, num_faces=num_faces, prefix=prefix)
    finally:
        model.train(was_training)
    return [_decode_row(r, tokenizer, s, stage1, decoding, getattr(model.cfg, "mesh_cleanup", "grid")) for r in rows]


def _decode_row(r: dict, tokenizer, s: SamplingConfig, stage1: bool, decoding: str, cleanup: str) -> GeneratedObject:
    if decoding == "official":
        corners, mesh_tokens, error = parse_official(tokenizer, r["tokens"], stage1=stage1)
    else:
        parsed = parse_object_sequence(tokenizer, r["tokens"], stage1=stage1)
        corners, mesh_tokens, error = parsed.corners, parsed.mesh_tokens, parsed.error
    if not r["finished"]:
        cut = len(r["tokens"]) > s.max_new_tokens
        why = f"hit the max-token cap ({s.max_new_tokens} tokens)" if cut else "reached a grammar state with no allowed token"
        error = why + (f": {error}" if error else "")
    verts = faces = None
    if not stage1 and error is None:
        verts, faces = tokenizer.decode(mesh_tokens)
        if cleanup == "official":
            verts, faces = official_cleanup(verts, faces)
    return GeneratedObject(r["tokens"], corners, verts, faces, error, decoding)
