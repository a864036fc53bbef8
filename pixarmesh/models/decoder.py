"""The autoregressive token decoder: a GPT-style transformer with learned positions and a KV cache.

Read top to bottom: attention, feed-forward, block, decoder. Two ways to see the condition (the
aggregated point latents, (B, L, latent_dim)):

- ``prefix`` (EdgeRunner variant): the latents are projected to the decoder width and placed before
  the tokens, followed by one face-count embedding, so the sequence is
  ``[z_1 .. z_L, face] <bos> pose <sep> mesh <eos>`` under one causal mask (L + 1 prefix tokens);
- ``cross_attention`` (BPT variant): the latents are projected to the decoder width and every block
  cross-attends to them; the token sequence itself starts at ``<bos>``.

The decoder takes the ``model`` config section itself (`ModelConfig`) and the tokenizer's vocabulary
size. Its switches cover both this project's design and the released EdgeRunner (HF OPT):

- ``norm_position``: ``pre`` (x + f(LN x), GPT-2) or ``post`` (LN(x + f(x)), OPT with
  ``do_layer_norm_before=False``); ``final_norm``: a LayerNorm after the last block or none;
- ``activation``: GELU or ReLU in the feed-forward;
- ``vocab_pad_multiple``: embedding and output rows padded to a multiple (576 for 519 ids); the
  logits cover every row, generation masks the padding ids;
- ``cond_norm``: LN(Linear(latent_dim -> width)) as the condition projection.

and the released BPT (x-transformers 1.26.6 ``Decoder``, official-weights.md §3.3):

- ``attn_qk_norm_scale``: cosine-similarity attention, l2-normalised q and k per head times a fixed
  scale (10), in self- and cross-attention (`attend`, the one attention kernel);
- ``cross_mem_kv``: learned key/values per head in front of the condition's, in cross-attention only;
- ``attn_bias`` (none on q/k/v/out), ``lm_head_bias`` (a biased head), ``head_dim`` (64 at any width);
- ``cond_head_proj``: latent 0 (Michelangelo's shape embedding) has its own projection.

BPT's learned start vector and its block/offset/special-block vectors are not modules: the importer
folds them exactly into the ``<bos>`` row and the id-range rows of ``wte``, with ``wpe[0] = 0`` and
``wpe[p] = abs_pos_emb[p - 1]`` (see `pixarmesh.models.convert.bpt`), so one embedding path serves
both variants and the KV cache carries nothing extra.

Face-count conditioning (prefix variant only): index 0 means "unknown". Without ``face_buckets``,
index n (1..max_faces) is a target of n faces (larger counts clamp to max_faces); with them, a count
n > 0 goes to bucket 1 + #{bounds < n} (the official table: 1: 1-1000, ..., 5: > 8000). At
inference the face count is unknown, so 0 is used; training drops the true count to 0 with
probability ``face_count_dropout`` so the model learns that case (the collate function sends 0
already in stage 1).

``forward(tokens, cond, targets=None, types=None, num_faces=None, mesh_head=0)`` returns
``(logits, loss)``: logits (B, T, V) for the token positions only (V: all rows, padding included); loss is a dict with the mean
cross-entropy over all counted targets (``loss``) and per segment (``pose_loss``, ``mesh_loss``, with
their target counts, and with ``mesh_head`` > 0 ``head_loss`` / ``head_tokens`` over the first
``mesh_head`` mesh targets of each row), computed from the target ``types`` (pose = POSE or SEP
targets, mesh = MESH or EOS targets, PAD/BOS never count).

Incremental decoding: ``prefill(tokens, cond)`` runs the prefix and first tokens and returns a
``KVCache``; ``step(token, cache)`` appends one token per row. ``KVCache.keep(rows)`` drops finished
rows, so they stop costing work. Keys are cached l2-normalised under qk-norm, and the cross-attention
K/V cached once per layer include the memory K/V. The cache is stored in the dtype the attention
computes in (bf16 under bf16 autocast) and grows on demand, so its memory follows the tokens
actually generated.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
import torch.utils.checkpoint
from torch import nn

from pixarmesh.models.coordinate_codes import coordinate_codes
from pixarmesh.tokenizers.sequence import MESH_SEGMENT, POSE_SEGMENT

__all__ = ["Decoder", "KVCache", "segment_losses", "padded_vocab"]


def padded_vocab(vocab_size: int, multiple: int) -> int:
    """Rows of the embedding and output tables: `vocab_size` rounded up to a multiple of `multiple`."""
    return -(-vocab_size // multiple) * multiple


class KVCache:
    """Per-layer keys/values (B, H, capacity, hd) that grow on demand, plus cached cross-attention K/V.

    Storage is allocated at the first write, in the dtype and on the device of the keys the attention
    produced (bf16 under bf16 autocast), with room for that write plus `chunk` positions; when full it
    grows by half (at least `chunk`, at most to `max_capacity`), so memory follows the longest sequence actually generated
    instead of the prefix + max_seq_len every row could reach.
    """

    def __init__(self, n_layer: int, max_capacity: int, chunk: int = 256):
        if chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {chunk}")
        self.k: list[torch.Tensor | None] = [None] * n_layer  # (B, H, capacity, hd) each, once written
        self.v: list[torch.Tensor | None] = [None] * n_layer
        self.cross: list[tuple[torch.Tensor, torch.Tensor] | None] = [None] * n_layer
        self.length = 0  # filled positions (same for every row: all rows advance together)
        self.max_capacity = max_capacity
        self.chunk = chunk

    @property
    def batch(self) -> int:
        return self.k[0].shape[0]

    @property
    def capacity(self) -> int:
        """Positions allocated now (0 before the first write)."""
        return 0 if self.k[0] is None else self.k[0].shape[2]

    def write(self, layer: int, k: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Store `k`, `v` (B, H, t, hd) at positions length..length+t of `layer`; return all filled K, V (B, H, S, hd)."""
        start, t = self.length, k.shape[2]
        need = start + t
        if need > self.max_capacity:
            raise ValueError(f"KV cache full: {need} positions > capacity {self.max_capacity}")
        old_k, old_v = self.k[layer], self.v[layer]
        have = 0 if old_k is None else old_k.shape[2]
        if need > have:
            size = min(self.max_capacity, need + max(self.chunk, have // 2))  # x1.5: amortized O(1) copies
            new_k = k.new_empty((*k.shape[:2], size, k.shape[3]))
            new_v = v.new_empty((*v.shape[:2], size, v.shape[3]))
            if start:
                new_k[:, :, :start] = old_k[:, :, :start]
                new_v[:, :, :start] = old_v[:, :, :start]
            self.k[layer], self.v[layer] = new_k, new_v
        self.k[layer][:, :, start:need] = k
        self.v[layer][:, :, start:need] = v
        return self.k[layer][:, :, :need], self.v[layer][:, :, :need]

    def keep(self, rows: torch.Tensor) -> None:
        """Keep only batch rows `rows` (1-D index tensor), in that order."""
        n = self.length
        for i in range(len(self.k)):
            if self.k[i] is not None:
                # copy only the filled part; the rest stays writable capacity
                k = self.k[i].new_empty((len(rows), *self.k[i].shape[1:]))
                v = self.v[i].new_empty((len(rows), *self.v[i].shape[1:]))
                k[:, :, :n] = self.k[i][rows, :, :n]
                v[:, :, :n] = self.v[i][rows, :, :n]
                self.k[i], self.v[i] = k, v
            if self.cross[i] is not None:
                ck, cv = self.cross[i]
                self.cross[i] = (ck[rows], cv[rows])


# --------------------------------------------------------------------------------------------------


def _heads(z: torch.Tensor, n_head: int) -> torch.Tensor:
    """(B, T, H * hd) -> (B, H, T, hd)."""
    b, t, _ = z.shape
    return z.view(b, t, n_head, -1).transpose(1, 2)


def attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, qk_scale: float | None = None,
           causal: bool = False, mask: torch.Tensor | None = None, dropout: float = 0.0) -> torch.Tensor:
    """Attention of (B, H, T, hd) queries over (B, H, S, hd) keys/values, the one kernel of the decoder.

    `qk_scale` None: softmax(q k^T / sqrt(hd)); a number s: keys arrive l2-normalised (the callers
    normalise them before caching) and the queries are normalised here, so the logits are s times the
    cosine similarity (x-transformers' ``attn_qk_norm``).
    """
    scale = None
    if qk_scale is not None:
        q, scale = F.normalize(q, dim=-1), qk_scale
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=causal, dropout_p=dropout, scale=scale)


class SelfAttention(nn.Module):
    """Causal multi-head self-attention over the tokens (and the prefix), with the KV cache."""

    def __init__(self, d: int, n_head: int, head_dim: int, dropout: float, bias: bool = True,
                 qk_scale: float | None = None):
        super().__init__()
        self.n_head, self.inner, self.qk_scale = n_head, n_head * head_dim, qk_scale
        self.qkv = nn.Linear(d, 3 * self.inner, bias=bias)
        self.proj = nn.Linear(self.inner, d, bias=bias)
        self.dropout = dropout

    def forward(self, x: torch.Tensor, cache: KVCache | None = None, layer: int = 0) -> torch.Tensor:
        b, t, _ = x.shape  # (B, T, C)
        q, k, v = (_heads(z, self.n_head) for z in self.qkv(x).split(self.inner, dim=2))  # (B, H, T, hd)
        if self.qk_scale is not None:
            k = F.normalize(k, dim=-1)  # cached normalised: every later step reuses them as they are
        p = self.dropout if self.training else 0.0
        if cache is None:
            y = attend(q, k, v, self.qk_scale, causal=True, dropout=p)
        else:
            start = cache.length
            k_all, v_all = cache.write(layer, k, v)  # (B, H, S, hd)
            if t == 1:  # one new token sees everything before it
                y = attend(q, k_all, v_all, self.qk_scale)
            elif start == 0:
                y = attend(q, k_all, v_all, self.qk_scale, causal=True)
            else:  # several new tokens after a filled cache: causal mask offset by `start`
                mask = torch.ones(t, start + t, dtype=torch.bool, device=x.device).tril(start)
                y = attend(q, k_all, v_all, self.qk_scale, mask=mask)
        return self.proj(y.transpose(1, 2).reshape(b, t, self.inner))


class CrossAttention(nn.Module):
    """Queries from the tokens, keys/values from the condition (already at the decoder width), with
    `mem_kv` learned key/values per head in front of the condition's (no mask: every query sees them)."""

    def __init__(self, d: int, n_head: int, head_dim: int, dropout: float, bias: bool = True,
                 qk_scale: float | None = None, mem_kv: int = 0):
        super().__init__()
        self.n_head, self.inner, self.qk_scale = n_head, n_head * head_dim, qk_scale
        self.q = nn.Linear(d, self.inner, bias=bias)
        self.kv = nn.Linear(d, 2 * self.inner, bias=bias)
        self.proj = nn.Linear(self.inner, d, bias=bias)
        self.mem_k = self.mem_v = None
        if mem_kv:
            self.mem_k = nn.Parameter(torch.randn(n_head, mem_kv, head_dim))
            self.mem_v = nn.Parameter(torch.randn(n_head, mem_kv, head_dim))
        self.dropout = dropout

    def cond_kv(self, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, L, C) condition -> keys, values (B, H, M + L, hd): memory first, keys normalised under qk-norm."""
        k, v = (_heads(z, self.n_head) for z in self.kv(cond).split(self.inner, dim=2))  # (B, H, L, hd)
        if self.mem_k is not None:
            b = cond.shape[0]
            k = torch.cat([self.mem_k.to(k.dtype).expand(b, -1, -1, -1), k], dim=2)
            v = torch.cat([self.mem_v.to(v.dtype).expand(b, -1, -1, -1), v], dim=2)
        if self.qk_scale is not None:
            k = F.normalize(k, dim=-1)
        return k, v

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None, cache: KVCache | None = None,
                layer: int = 0) -> torch.Tensor:
        b, t, _ = x.shape
        if cache is not None and cache.cross[layer] is not None:
            k, v = cache.cross[layer]
        else:
            k, v = self.cond_kv(cond)
            if cache is not None:
                cache.cross[layer] = (k, v)
        q = _heads(self.q(x), self.n_head)  # (B, H, T, hd)
        y = attend(q, k, v, self.qk_scale, dropout=self.dropout if self.training else 0.0)
        return self.proj(y.transpose(1, 2).reshape(b, t, self.inner))


class MLP(nn.Module):
    """fc -> activation -> proj; gated (``geglu``: value half times act(gate half)) or plain."""

    def __init__(self, d: int, kind: str, activation: str, ratio: float, dropout: float):
        super().__init__()
        hidden = int(round(d * ratio))
        self.glu = kind == "geglu"
        self.act = F.relu if activation == "relu" else F.gelu
        self.fc = nn.Linear(d, 2 * hidden if self.glu else hidden)
        self.proj = nn.Linear(hidden, d)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.fc(x)
        if self.glu:
            a, g = h.chunk(2, dim=-1)
            h = a * self.act(g)
        else:
            h = self.act(h)
        return self.drop(self.proj(h))


class Block(nn.Module):
    """Self-attention [, cross-attention], feed-forward; each sublayer a residual with its LayerNorm
    before the sublayer (pre-LN) or after the residual sum (post-LN, OPT's do_layer_norm_before=False)."""

    def __init__(self, cfg):
        super().__init__()
        d = cfg.n_embd
        self.post = cfg.norm_position == "post"
        hd, bias, qk = cfg.head_dim or d // cfg.n_head, cfg.attn_bias, cfg.attn_qk_norm_scale
        self.ln_1 = nn.LayerNorm(d)
        self.attn = SelfAttention(d, cfg.n_head, hd, cfg.dropout, bias, qk)
        self.cross = None
        if cfg.conditioning == "cross_attention":
            self.ln_c = nn.LayerNorm(d)
            self.cross = CrossAttention(d, cfg.n_head, hd, cfg.dropout, bias, qk, cfg.cross_mem_kv)
        self.ln_2 = nn.LayerNorm(d)
        self.mlp = MLP(d, cfg.mlp, cfg.activation, cfg.mlp_ratio, cfg.dropout)
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x, cond=None, cache=None, layer=0):
        if self.post:
            x = self.ln_1(x + self.drop(self.attn(x, cache, layer)))
            if self.cross is not None:
                x = self.ln_c(x + self.drop(self.cross(x, cond, cache, layer)))
            return self.ln_2(x + self.mlp(x))
        x = x + self.drop(self.attn(self.ln_1(x), cache, layer))
        if self.cross is not None:
            x = x + self.drop(self.cross(self.ln_c(x), cond, cache, layer))
        return x + self.mlp(self.ln_2(x))


# --------------------------------------------------------------------------------------------------


def segment_losses(logits: torch.Tensor, targets: torch.Tensor, types: torch.Tensor, mesh_head: int = 0) -> dict:
    """Cross-entropy of `logits` (B, T, V) against `targets` (B, T), split by target `types` (B, T).

    Returns ``loss`` (mean over pose + mesh targets), ``pose_loss``, ``mesh_loss`` (0 when a segment
    has no targets) and the counts ``pose_tokens``, ``mesh_tokens``. With `mesh_head` > 0 also
    ``head_loss`` and ``head_tokens``: the same over the first `mesh_head` mesh targets of each row
    (the start of the mesh, which names the object; see ``train.mesh_head_weight``).
    """
    nll = F.cross_entropy(logits.float().flatten(0, 1), targets.flatten(), reduction="none")  # (B*T,)
    shape = types.shape
    types = types.flatten()
    pose = torch.zeros_like(types, dtype=torch.bool)
    mesh = torch.zeros_like(types, dtype=torch.bool)
    for t in POSE_SEGMENT:
        pose |= types == int(t)
    for t in MESH_SEGMENT:
        mesh |= types == int(t)
    counted = pose | mesh
    n_pose, n_mesh = pose.sum(), mesh.sum()
    out = {
        "loss": (nll * counted).sum() / counted.sum().clamp(min=1),
        "pose_loss": (nll * pose).sum() / n_pose.clamp(min=1),
        "mesh_loss": (nll * mesh).sum() / n_mesh.clamp(min=1),
        "pose_tokens": n_pose,
        "mesh_tokens": n_mesh,
    }
    if mesh_head > 0:
        rank = mesh.view(shape).long().cumsum(1).flatten()  # (B*T,) 1-based rank among its row's mesh targets
        head = mesh & (rank <= mesh_head)
        out["head_loss"] = (nll * head).sum() / head.sum().clamp(min=1)
        out["head_tokens"] = head.sum()
    return out


class Decoder(nn.Module):
    """GPT-style decoder over object token sequences, conditioned on point latents (see module doc)."""

    def __init__(self, cfg, vocab_size: int):
        """`cfg`: the ``model`` config section (`ModelConfig`); `vocab_size`: the tokenizer's ids."""
        super().__init__()
        if cfg.conditioning not in ("prefix", "cross_attention"):
            raise ValueError(f"conditioning must be 'prefix' or 'cross_attention', got {cfg.conditioning!r}")
        self.cfg = cfg
        self.vocab_size = vocab_size  # real ids; rows past them are padding (vocab_pad_multiple)
        self.prefix_len = cfg.num_latents + 1 if cfg.conditioning == "prefix" else 0
        self.gradient_checkpointing = False  # set by the trainer (train.grad_checkpointing)
        d, rows = cfg.n_embd, padded_vocab(vocab_size, cfg.vocab_pad_multiple)
        self.wte = nn.Embedding(rows, d)
        self.wpe = nn.Embedding(self.prefix_len + cfg.max_seq_len, d)
        self.cond_proj = nn.Linear(cfg.latent_dim, d)
        self.cond_head_proj = nn.Linear(cfg.latent_dim, d) if cfg.cond_head_proj else None
        self.cond_norm = nn.LayerNorm(d) if cfg.cond_norm else None
        self.face_emb = None
        if cfg.conditioning == "prefix":
            faces = (cfg.face_rows or len(cfg.face_buckets) + 2) if cfg.face_buckets else cfg.max_faces + 1
            self.face_emb = nn.Embedding(faces, d)
        self.register_buffer("face_bounds", torch.tensor(cfg.face_buckets, dtype=torch.long), persistent=False)
        self.drop = nn.Dropout(cfg.dropout)
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.n_layer))
        self.ln_f = nn.LayerNorm(d) if cfg.final_norm else None
        self.lm_head = nn.Linear(d, rows, bias=cfg.lm_head_bias)
        self.apply(self._init_weights)
        for name, p in self.named_parameters():  # GPT-2: scale residual projections by depth
            if name.endswith("proj.weight") and not name.startswith("cond_"):
                nn.init.normal_(p, mean=0.0, std=0.02 / math.sqrt(2 * cfg.n_layer))

    @staticmethod
    def _init_weights(m: nn.Module) -> None:
        if isinstance(m, nn.Linear):
            nn.init.normal_(m.weight, mean=0.0, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.Embedding):
            nn.init.normal_(m.weight, mean=0.0, std=0.02)

    @torch.no_grad()
    def init_coordinate_rows(self, groups: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Overwrite the embedding and output rows of coordinate tokens with codes of their values.

        `groups`: the tokenizer's `coordinate_groups()`, [(ids (n,), values (n, k) in [-1, 1])].
        """
        d = self.cfg.n_embd
        for ids, values in groups:
            ids = torch.as_tensor(np.asarray(ids), dtype=torch.long)
            values = np.asarray(values, dtype=np.float64)
            if ids.ndim != 1 or values.shape[0] != ids.shape[0] or int(ids.max()) >= self.vocab_size:
                raise ValueError(f"coordinate group of {ids.shape[0]} ids does not fit {values.shape[0]} values "
                                 f"or the vocabulary of {self.vocab_size}")
            bins = max(len(np.unique(values[:, a])) for a in range(values.shape[1]))
            code = coordinate_codes(torch.from_numpy(values), d, bins).to(self.wte.weight)  # (n, d)
            self.wte.weight[ids] = code
            self.lm_head.weight[ids] = code

    # --- condition -------------------------------------------------------------------------------
    def face_index(self, num_faces: torch.Tensor | None, batch: int, device) -> torch.Tensor:
        """(B,) embedding index: 0 = unknown, else the count's bucket (or min(count, max_faces)
        without buckets); dropout to 0 in training."""
        if num_faces is None:
            return torch.zeros(batch, dtype=torch.long, device=device)
        n = num_faces.long()
        if self.face_bounds.numel():
            idx = torch.where(n > 0, 1 + torch.bucketize(n, self.face_bounds.to(n.device)), 0)
        else:
            idx = n.clamp(0, self.cfg.max_faces)
        if self.training and self.cfg.face_count_dropout > 0:
            drop = torch.rand(idx.shape, device=idx.device) < self.cfg.face_count_dropout
            idx = idx.masked_fill(drop, 0)
        return idx

    def project_condition(self, cond: torch.Tensor) -> torch.Tensor:
        """Latents (B, L, latent_dim) -> decoder width (B, L, C): Linear [+ LayerNorm]; with
        `cond_head_proj` latent 0 goes through its own Linear."""
        z = self.cond_proj(cond)
        if self.cond_head_proj is not None:
            z = torch.cat([self.cond_head_proj(cond[:, :1]), z[:, 1:]], dim=1)
        return self.cond_norm(z) if self.cond_norm is not None else z

    def _embed(self, tokens: torch.Tensor, cond: torch.Tensor, num_faces, start: int,
               with_prefix: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Input embeddings (B, P + T, C) and the projected condition for cross-attention (or None)."""
        b, t = tokens.shape
        x = self.wte(tokens)  # (B, T, C)
        ctx = None
        if self.cfg.conditioning == "prefix":
            if with_prefix:
                z = self.project_condition(cond)  # (B, L, C)
                face = self.face_emb(self.face_index(num_faces, b, tokens.device))[:, None]  # (B, 1, C)
                x = torch.cat([z, face, x], dim=1)
        else:
            ctx = self.project_condition(cond) if cond is not None else None  # (B, L, C)
        n = x.shape[1]
        if start + n > self.wpe.num_embeddings:
            raise ValueError(f"sequence of {start + n - self.prefix_len} tokens exceeds max_seq_len "
                             f"{self.cfg.max_seq_len}")
        pos = torch.arange(start, start + n, device=tokens.device)
        return self.drop(x + self.wpe(pos)), ctx

    def _run(self, x, ctx, cache=None):
        recompute = self.gradient_checkpointing and self.training and cache is None and torch.is_grad_enabled()
        for i, block in enumerate(self.blocks):
            if recompute:  # keep only block inputs; recompute activations in the backward pass
                x = torch.utils.checkpoint.checkpoint(block, x, ctx, None, i, use_reentrant=False)
            else:
                x = block(x, ctx, cache, i)
        return self.ln_f(x) if self.ln_f is not None else x

    # --- training / scoring ----------------------------------------------------------------------
    def forward(self, tokens: torch.Tensor, cond: torch.Tensor, targets: torch.Tensor | None = None,
                types: torch.Tensor | None = None, num_faces: torch.Tensor | None = None, mesh_head: int = 0):
        """`tokens` (B, T) int64, `cond` (B, L, latent_dim) -> (logits (B, T, rows), loss dict or None).

        `cond` is the aggregated latents; the decoder applies its own projection and face-count row
        (row 0 = unknown when `num_faces` is None). The logits cover the padded rows too.

        With `targets` (B, T) and their `types` (B, T) the loss dict is computed (see
        `segment_losses`, which also takes `mesh_head`); for next-token training pass
        ``targets = tokens[:, 1:]``-style shifted tensors (``PixARMesh.forward`` does this).
        """
        x, ctx = self._embed(tokens, cond, num_faces, 0, with_prefix=True)
        h = self._run(x, ctx)[:, self.prefix_len:]  # (B, T, C) token positions only
        logits = self.lm_head(h)  # (B, T, V)
        if targets is None:
            return logits, None
        if types is None:
            raise ValueError("targets need their token types to split the loss into pose and mesh")
        return logits, segment_losses(logits, targets, types, mesh_head)

    # --- incremental decoding --------------------------------------------------------------------
    def new_cache(self, capacity_tokens: int, chunk: int = 256) -> KVCache:
        """An empty cache for up to `capacity_tokens` tokens after the prefix, grown `chunk` positions past the first write."""
        return KVCache(self.cfg.n_layer, self.prefix_len + capacity_tokens, chunk)

    def prefill(self, tokens: torch.Tensor, cond: torch.Tensor, capacity_tokens: int,
                num_faces: torch.Tensor | None = None, chunk: int = 256) -> tuple[torch.Tensor, KVCache]:
        """Run prefix + `tokens` (B, T); returns (last logits (B, V), a cache that grows up to capacity_tokens).

        The cache holds prefix + T + `chunk` positions now and grows when full (see `KVCache`).
        """
        x, ctx = self._embed(tokens, cond, num_faces, 0, with_prefix=True)
        cache = self.new_cache(capacity_tokens, chunk)
        h = self._run(x, ctx, cache)
        cache.length = x.shape[1]
        return self.lm_head(h[:, -1]), cache

    def step(self, token: torch.Tensor, cache: KVCache) -> torch.Tensor:
        """Append one token per row (B,) -> next-token logits (B, V)."""
        x, _ = self._embed(token[:, None], None, None, cache.length, with_prefix=False)
        h = self._run(x, None, cache)
        cache.length += 1
        return self.lm_head(h[:, -1])
