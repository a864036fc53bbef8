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
release reads it, the layout is greedy even when sampling (as the release decodes it) and each
object records which of the two it was generated under (`decoding`). Sampling: greedy
(``temperature=0``), temperature, top-k, top-p, drawn from a seeded `torch.Generator`.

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
from pixarmesh.models.official_decoding import (
    layout_tokens,
    official_cleanup,
    official_grammar,
    parse_official,
)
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
    # top-k (exactly k) / top-p on the raw logits, then the temperature (the released BPT's, official-weights.md
    # §3.3 B11); False: temperature first (HF generate's order, the released EdgeRunner's). Set by
    # generate_objects for BPT under model.decode_constraint: official
    filter_first: bool = False
    # the first `greedy_tokens` tokens after <bos> are chosen greedily whatever the temperature (the
    # released inference decodes the layout with do_sample=False and samples only the mesh). Set by
    # generate_objects under model.decode_constraint: official to the layout length
    greedy_tokens: int = 0


def filter_logits(logits: torch.Tensor, top_k: int = 0, top_p: float = 1.0, exact_k: bool = False) -> torch.Tensor:
    """Set logits (B, V) outside the top-k and outside the top-p nucleus to -inf.

    Top-k keeps every logit tied with the k-th (HF's TopKLogitsWarper), or with `exact_k` exactly k,
    ties broken by `torch.topk` (x-transformers' ``top_k``, the released BPT's; ties are common in
    bf16 logits).
    """
    if top_k > 0 and top_k < logits.shape[-1]:
        values, index = torch.topk(logits, top_k, dim=-1)  # (B, k)
        if exact_k:
            logits = torch.full_like(logits, float("-inf")).scatter(-1, index, values)
        else:
            logits = logits.masked_fill(logits < values[:, -1:], float("-inf"))
    if top_p < 1.0:
        sorted_logits, order = torch.sort(logits, dim=-1, descending=True)
        probs = sorted_logits.softmax(-1)
        # drop a token when the mass before it already exceeds top_p (the first token always stays)
        drop_sorted = probs.cumsum(-1) - probs > top_p
        drop = torch.zeros_like(drop_sorted).scatter(-1, order, drop_sorted)
        logits = logits.masked_fill(drop, float("-inf"))
    return logits


def sampling_probs(logits: torch.Tensor, s: SamplingConfig) -> torch.Tensor:
    """The distribution (B, V) a sampled step draws from: `logits` (B, V) filtered and tempered in `s`'s order."""
    if s.filter_first:
        logits = filter_logits(logits.float(), s.top_k, s.top_p, exact_k=True) / s.temperature
    else:
        logits = filter_logits(logits.float() / s.temperature, s.top_k, s.top_p)
    return logits.softmax(-1)


def _choose(logits: torch.Tensor, s: SamplingConfig, gen: torch.Generator | None) -> torch.Tensor:
    if s.temperature <= 0:
        return logits.argmax(-1)
    return torch.multinomial(sampling_probs(logits, s), 1, generator=gen)[:, 0]


class _Constraint:
    """A grammar's tables on the device, and the DFA state of each row still in the batch."""

    def __init__(self, grammar, stop_state: int | None, prefix: torch.Tensor):
        b, device = prefix.shape[0], prefix.device
        self.allowed, self.next_state = grammar.torch_tables(device)  # (S, V) bool, (S, V) int64
        self.accepting = torch.as_tensor(grammar.accepting, device=device).clone()  # (S,) bool
        if stop_state is not None:
            self.accepting[stop_state] = True
        self.stuck = ~self.allowed.any(-1)  # (S,) states with no way on (only the dead state in a sound grammar)
        self.state = torch.full((b,), grammar.start, dtype=torch.long, device=device)  # (B_live,)
        self.force(prefix)

    def force(self, prefix: torch.Tensor) -> None:
        """Advance over the forced tokens `prefix` (B, P); ValueError naming the first one rejected."""
        bad = torch.zeros(prefix.shape[1], prefix.shape[0], dtype=torch.bool, device=prefix.device)  # (P, B)
        for j in range(prefix.shape[1]):
            bad[j] = ~self.allowed[self.state, prefix[:, j]]
            self.state = self.next_state[self.state, prefix[:, j]]
        if bool(bad.any()):  # one host sync for the whole prefix
            j = int(bad.any(1).nonzero()[0, 0])
            raise ValueError(f"forced prefix token {j} is not allowed by the grammar in rows "
                             f"{bad[j].nonzero()[:, 0].tolist()}")

    def mask(self, logits: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
        """(B_live, V) logits with every token the rows' states forbid at -inf."""
        logits = logits[:, : self.allowed.shape[1]]  # rows past the grammar's ids (vocabulary padding) never win
        logits = logits.masked_fill(~self.allowed[self.state], float("-inf"))
        # rows done since the last check ride along until it (their tokens land past their end and are
        # never read); finite logits keep their draw valid in the dead state
        return logits.masked_fill(~alive[:, None], 0.0)

    def advance(self, tok: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Step every row by `tok`; (done, accepted) per row: a stuck row is done but not accepted."""
        self.state = self.next_state[self.state, tok]
        ok = self.accepting[self.state]
        return ok | self.stuck[self.state], ok


@dataclass
class _LiveRows:
    """Per row still in the batch: its original index, whether it is still generating (found on the host
    every sync_every steps), its length and whether it finished, and its condition."""

    rows: torch.Tensor  # (B_live,) int64 original row index
    alive: torch.Tensor  # (B_live,) bool
    end: torch.Tensor  # (B_live,) int64 sequence length so far
    fin: torch.Tensor  # (B_live,) bool finished (accepted)
    cond: torch.Tensor  # (B_live, L, D)
    faces: torch.Tensor | None  # (B_live,) face-count ids

    def keep(self, idx: torch.Tensor) -> None:
        self.rows, self.alive, self.end, self.fin = self.rows[idx], self.alive[idx], self.end[idx], self.fin[idx]
        self.cond = self.cond[idx]
        self.faces = self.faces[idx] if self.faces is not None else None


def _check_request(decoder: Decoder, s: SamplingConfig, prefix: torch.Tensor, b: int) -> None:
    if s.sync_every < 1:
        raise ValueError(f"sync_every must be >= 1, got {s.sync_every}")
    if not 1 <= s.max_new_tokens <= decoder.cfg.max_seq_len:
        raise ValueError(f"max_new_tokens must be in [1, max_seq_len={decoder.cfg.max_seq_len}], "
                         f"got {s.max_new_tokens}")
    if prefix.shape[0] != b or prefix.shape[1] < 1 or prefix.shape[1] > s.max_new_tokens + 1:
        raise ValueError(f"prefix must be (B={b}, 1..{s.max_new_tokens + 1}) tokens, got {tuple(prefix.shape)}")


def _prefill(decoder: Decoder, s: SamplingConfig, prefix: torch.Tensor, cond: torch.Tensor,
             num_faces: torch.Tensor | None):
    """(last-position logits (B, V), KV cache or None without the cache) after the forced `prefix`."""
    if s.use_cache:
        return decoder.prefill(prefix, cond, capacity_tokens=s.max_new_tokens + 1, num_faces=num_faces)
    return decoder(prefix, cond, num_faces=num_faces)[0][:, -1], None


def _next_logits(decoder: Decoder, tok: torch.Tensor, cache, seq: torch.Tensor, live: _LiveRows):
    """(logits (B_live, V) after appending `tok`, the uncached sequence so far)."""
    if cache is not None:
        return decoder.step(tok, cache), seq
    seq = torch.cat([seq, tok[:, None]], dim=1)
    return decoder(seq, live.cond, num_faces=live.faces)[0][:, -1], seq


def _stopped(tok: torch.Tensor, stop: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unconstrained rows: (done, accepted), both true where `tok` is one of the `stop` ids."""
    done = (tok[:, None] == stop).any(-1) if stop.numel() else torch.zeros_like(tok, dtype=torch.bool)
    return done, done


@torch.no_grad()
def generate_tokens(decoder: Decoder, cond: torch.Tensor, bos_id: int, grammar=None,
                    sampling: SamplingConfig | None = None, stop_state: int | None = None,
                    num_faces: torch.Tensor | None = None, stop_ids: tuple[int, ...] = (),
                    prefix: torch.Tensor | None = None) -> list[dict]:
    """Generate one sequence per row of the condition.

    Args:
        decoder: the token decoder.
        cond: (B, L, D) aggregated latents, one row per object.
        bos_id: the `<bos>` id the rows start with when no `prefix` is given.
        grammar: a `TokenGrammar` constraining every step (None = unconstrained, for benchmarks).
        sampling: greedy by default (`SamplingConfig`).
        stop_state: a grammar state that also ends a row (stage 1: ``grammar.mesh_start``).
        num_faces: (B,) face-count ids (prefix conditioning); None: unknown.
        stop_ids: unconstrained only: ids that end a row.
        prefix: (B, P) int64 starting with `<bos>`: tokens forced before sampling starts (teacher
            forcing, e.g. `<bos> pose <sep>` for a given layout); they count toward the cap.

    Returns:
        Per row ``{"tokens": (T,) int64 numpy with the leading <bos>, "finished": bool}``: a row finishes
        when its grammar state accepts, reaches `stop_state`, or (unconstrained) emits a `stop_ids` id.
    """
    s = sampling or SamplingConfig()
    device, b, cap = cond.device, cond.shape[0], s.max_new_tokens
    if prefix is None:
        prefix = torch.full((b, 1), bos_id, dtype=torch.long, device=device)
    prefix = prefix.to(device=device, dtype=torch.long)  # (B, P)
    _check_request(decoder, s, prefix, b)
    gen = None
    if s.temperature > 0:
        gen = torch.Generator(device=device)
        gen.manual_seed(s.seed)
    con = _Constraint(grammar, stop_state, prefix) if grammar is not None else None
    stop = torch.tensor(list(stop_ids), dtype=torch.long, device=device)
    greedy = dataclasses.replace(s, temperature=0.0)

    p = prefix.shape[1]
    out = torch.full((b, cap + 1), -1, dtype=torch.long, device=device)  # per original row
    out[:, :p] = prefix
    length = torch.full((b,), p, dtype=torch.long, device=device)
    finished = torch.zeros(b, dtype=torch.bool, device=device)
    live = _LiveRows(torch.arange(b, device=device), torch.ones(b, dtype=torch.bool, device=device),
                     length.clone(), finished.clone(), cond, num_faces)
    seq = prefix  # (B_live, t) only used without the cache
    logits, cache = _prefill(decoder, s, prefix, cond, num_faces)

    for step in range(p, cap + 1):
        logits = logits.float()
        if con is not None:
            logits = con.mask(logits, live.alive)
        tok = _choose(logits, greedy if step <= s.greedy_tokens else s, gen)  # (B_live,)
        out[live.rows, step] = tok
        live.end = torch.where(live.alive, step + 1, live.end)
        done, ok = con.advance(tok) if con is not None else _stopped(tok, stop)
        if step == cap:
            live.fin |= live.alive & ok
            break
        live.fin |= live.alive & done & ok
        live.alive = live.alive & ~done
        if (step - p + 1) % s.sync_every == 0:  # the only host sync of the loop
            length[live.rows], finished[live.rows] = live.end, live.fin
            keep = live.alive.nonzero()[:, 0]
            if keep.numel() == 0:
                break
            if keep.numel() < live.alive.numel():  # drop the finished rows from the batch and the cache
                tok = tok[keep]
                live.keep(keep)
                if con is not None:
                    con.state = con.state[keep]
                if cache is not None:
                    cache.keep(keep)
                else:
                    seq = seq[keep]
        logits, seq = _next_logits(decoder, tok, cache, seq, live)

    length[live.rows], finished[live.rows] = live.end, live.fin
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
            # BPT's x-transformers filters the raw logits before the temperature; EdgeRunner's HF
            # generate applies the temperature first (TemperatureLogitsWarper before top-k / top-p)
            s = dataclasses.replace(s, filter_first=tokenizer.name == "bpt", greedy_tokens=layout_tokens(tokenizer))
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
