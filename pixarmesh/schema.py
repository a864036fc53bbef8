"""The config schema: one dataclass per section, every field with a one-line help text.

Defaults are the paper's EdgeRunner variant (stage 2) on 3D-FRONT; the YAML files in `configs/` hold
only their delta over their bases. Each section lists the knobs of one layer; a later layer adds its
fields here when it needs them. Loading, merging, overrides and strict checking live in
:mod:`pixarmesh.config`.

Every field is declared with `param(default, help, check=RANGE)`. A numeric field states its valid
range in `check`, next to its help: `">= 1"` (counts, sizes), `"> 0"` (rates, thresholds), `">= 0"`,
`"[0, 1]"`, `"(0, 1]"`, `"[0, 1)"` (probabilities, fractions); it applies to each number of a tuple
and is skipped for None, and a float must be finite. Loading checks every field against its range
and reports every violation at once, with its key and the file or override it came from. A check
across fields (one value against another) goes in the section's `validate()`, raising ValueError;
it runs once the section's fields pass. `tests/test_config.py` checks that every numeric field
declares a range and that every default lies inside it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pixarmesh.fields import param

__all__ = ["Config", "DataConfig", "TokenizerConfig", "ModelConfig", "TrainConfig", "EvalConfig"]


@dataclass
class DataConfig:
    root: str = param("data/front3d", "dataset root holding packed/, meshes/ and meta/ (3D-FRONT or toy world)")
    processed_dir: str = param("processed", "folder under root with the preprocessed canonical meshes ({model_id}.ply + .json)")
    train_split: str = param("train", "split used for training")
    val_split: str = param("val", "split used for validation loss and sample generation")
    test_split: str = param("test", "split used by inference and evaluation")
    object_points: int = param(8192, "points sampled per object (8192 EdgeRunner, 4096 BPT)", check=">= 1")
    scene_points: int = param(16384, "points sampled from the whole observed scene", check=">= 1")
    point_normals: bool = param(False, "attach estimated normals to object and scene points (BPT encoder)")
    normal_estimator: Literal["depth", "knn"] = param("depth", "point_normals: 'depth' differentiates the depth map "
                                                      "(faces the camera); 'knn' is the official code's Open3D "
                                                      "KNN-30 estimate on the sampled points (unoriented)")
    min_object_points: int = param(64, "objects with fewer valid masked depth pixels are skipped and counted", check=">= 0")
    depth: Literal["gt", "pred"] = param("gt", "depth input: ground truth or predicted (Depth Pro format)")
    masks: Literal["gt", "pred"] = param("gt", "instance masks: ground truth or predicted (Grounded-SAM format)")
    test_bound: float = param(0.95, "scene normalization bound b at test time (observations fit [-b, b]^3)", check="(0, 1]")
    train_bound: tuple[float, float] = param((0.75, 0.95), "training bound b ~ U(low, high)", check="(0, 1]")
    augment: bool = param(True, "apply training augmentation (yaw, scale, shift, depth jitter)")
    yaw_degrees: float = param(45.0, "training yaw augmentation U(-yaw, yaw) about +Y, degrees", check="[0, 180]")
    shift: float = param(0.2, "training shift augmentation U(-shift, shift), clipped inside the bound", check=">= 0")
    depth_jitter: float = param(0.02, "std of Gaussian depth jitter on valid pixels, metres", check=">= 0")
    num_workers: int = param(4, "data loader worker processes per rank", check=">= 0")

    def validate(self) -> None:
        lo, hi = self.train_bound
        if lo > hi:
            raise ValueError(f"train_bound must satisfy low <= high, got {self.train_bound}")
        if self.normal_estimator != "depth" and not self.point_normals:
            raise ValueError(f"normal_estimator {self.normal_estimator!r} has no effect: point_normals is false")


# Each tokenizer's own settings (the defaults of its class; tests/tokenizers/test_registry.py keeps them equal)
TOKENIZER_DEFAULTS = {"edgerunner": {"resolution": 512, "order": "compact"},
                      "bpt": {"resolution": 128, "blocks_per_axis": 8}}


@dataclass
class TokenizerConfig:
    name: Literal["edgerunner", "bpt"] = param("edgerunner", "mesh tokenizer: EdgeRunner (compact EdgeBreaker) or BPT")
    resolution: int | None = param(None, "quantization bins per axis over [-1, 1] (null: the tokenizer's own, "
                                          "EdgeRunner 512, BPT 128)", check=">= 2")
    blocks_per_axis: int | None = param(None, "BPT only: blocks per axis; offsets per axis = resolution / blocks "
                                              "(null: 8)", check=">= 1")
    reference_compat: bool = param(False, "BPT only: emit the released BPT weights' exact token stream")
    order: Literal["compact", "meto"] | None = param(None, "EdgeRunner only: face traversal; meto: EdgeRunner's own "
                                                           "tokenizer's exact streams (the released weights'), "
                                                           "compact: shorter, input winding kept (null: compact)")

    def __post_init__(self) -> None:
        # unset settings take the named tokenizer's own, so every config (and a saved run) names its vocabulary
        for key, value in TOKENIZER_DEFAULTS.get(self.name, {}).items():
            if getattr(self, key) is None:
                setattr(self, key, value)

    def validate(self) -> None:
        # a setting of the other tokenizer would be ignored: say so instead
        if self.name != "edgerunner" and self.order is not None:
            raise ValueError(f"order {self.order!r} is an EdgeRunner setting; {self.name} has none (remove it)")
        if self.name != "bpt" and self.reference_compat:
            raise ValueError(f"reference_compat is a BPT setting; {self.name} has none (remove it)")
        if self.name == "bpt" and self.resolution % self.blocks_per_axis:
            raise ValueError(
                f"resolution {self.resolution} is not divisible by blocks_per_axis {self.blocks_per_axis}"
            )

    def options(self) -> dict:
        """The keyword options of the tokenizer."""
        out = {"resolution": self.resolution}
        if self.name == "bpt":
            out.update(blocks_per_axis=self.blocks_per_axis, reference_compat=self.reference_compat)
        if self.name == "edgerunner":
            out.update(order=self.order)
        return {k: v for k, v in out.items() if v is not None}


@dataclass
class ModelConfig:
    image_encoder: str = param("facebook/dinov2-with-registers-small", "DINOv2-with-registers: local folder, hub id, or random[:key=value,...]")
    image_channels: int = param(384, "channels of the image feature map (384 for the small DINOv2)", check=">= 1")
    image_features: bool = param(True, "add pixel-aligned image features to the point encoder")
    context_aggregation: bool = param(True, "object latents cross-attend to the scene latents")
    fourier_frequencies: int = param(8, "Fourier frequencies 2^k*pi per axis in the point embedding", check=">= 0")
    encoder_width: int = param(1024, "width of the point encoder", check=">= 1")
    encoder_heads: int = param(16, "attention heads in the point encoder and context aggregator", check=">= 1")
    num_latents: int = param(2048, "learned queries of the point encoder (2048 EdgeRunner, 257 BPT)", check=">= 1")
    encoder_self_layers: int = param(0, "self-attention layers after the encoder's cross-attention (0 EdgeRunner, 8 BPT)", check=">= 0")
    latent_dim: int = param(64, "channels of the latent code handed to the decoder", check=">= 1")
    conditioning: Literal["prefix", "cross_attention"] = param("prefix", "how the decoder sees the latents")
    n_layer: int = param(24, "decoder transformer blocks", check=">= 1")
    n_embd: int = param(1536, "decoder width", check=">= 1")
    n_head: int = param(16, "decoder attention heads", check=">= 1")
    max_seq_len: int = param(16384, "longest object token sequence (bos + pose + sep + mesh + eos)", check=">= 3")
    max_faces: int = param(4000, "largest face count the face-count embedding knows", check=">= 1")
    dropout: float = param(0.0, "dropout in the decoder", check="[0, 1)")
    mlp: Literal["gelu", "geglu"] = param("gelu", "decoder feed-forward: GELU MLP (EdgeRunner) or GEGLU (BPT)")
    mlp_ratio: float = param(4.0, "decoder feed-forward hidden width / n_embd", check="> 0")
    encoder_ff_ratio: float = param(4.0, "GEGLU hidden width / encoder_width in the point encoder blocks", check="> 0")
    context_heads: int = param(4, "attention heads of the context aggregator (on latent_dim channels)", check=">= 1")
    face_count_dropout: float = param(0.1, "prefix only: training probability of replacing the face count by 0 = unknown", check="[0, 1]")
    coordinate_init: bool = param(False, "start coordinate tokens' embedding and output rows from sine codes of their positions (helps short CPU runs; the paper: off)")
    # Architecture switches of the official checkpoints (defaults: this project's own design;
    # configs/models/edgerunner.yaml sets the released EdgeRunner model's values).
    norm_position: Literal["pre", "post"] = param("pre", "decoder LayerNorm placement: pre (x + f(LN x)) or post (LN(x + f(x)), OPT do_layer_norm_before=false)")
    final_norm: bool = param(True, "a LayerNorm after the last decoder block (OPT post-LN has none)")
    activation: Literal["gelu", "relu"] = param("gelu", "decoder feed-forward nonlinearity (OPT activation_function; the gate of a GEGLU)")
    vocab_pad_multiple: int = param(1, "decoder embedding and output rows padded up to a multiple of this (official: 64, 519 -> 576); padding ids are never generated under the grammar", check=">= 1")
    cond_norm: bool = param(False, "a LayerNorm after the decoder's condition projection (official projector: LN(Linear(64 -> width)))")
    face_buckets: list[int] = param([], "prefix only: upper bounds of the face-count buckets (official [1000, 2000, 4000, 8000]: 0 unknown, 1: 1-1000, ..., 5: > 8000); empty: one row per count up to max_faces", check=">= 1")
    face_rows: int = param(0, "rows of the bucketed face-count table (official 10, rows past the last bucket unused); 0: len(face_buckets) + 2", check=">= 0")
    encoder_kv_norm: bool = param(True, "a LayerNorm on the point features inside the encoder's cross-attention, after the input LayerNorm (official: none)")
    encoder_out_norm: bool = param(True, "a LayerNorm before the encoder's output Linear (official EdgeRunner: none)")
    context_norm: bool = param(True, "LayerNorms on the context aggregator's queries and keys/values (official: none, z + MHA(z, s, s))")
    image_pad: Literal["bottom_right", "center"] = param("bottom_right", "how images are padded to a multiple of 28 before DINOv2 (official: center, left = floor(pad / 2))")
    grid_padding: Literal["border", "zeros"] = param("border", "grid_sample padding_mode of the image-feature lookup (official: zeros)")
    uv_frame: Literal["padded", "official_inference"] = param("padded", "inference uv: on the padded image, or the released inference's (pixel + 0.5) / unpadded size (what its numbers were produced with)")
    decode_constraint: Literal["grammar", "official"] = param("grammar", "inference decoding: the tokenizer's grammar, or the released EdgeRunner's (unconstrained 25-token layout, then its counter constraint on the mesh)")
    mesh_cleanup: Literal["grid", "official"] = param("grid", "decoded-mesh clean-up: the tokenizer's grid-cell merge, or the released one's (merge equal vertices, drop duplicate faces, consistent winding)")
    # Switches of the released BPT model (x-transformers 1.26.6 decoder, Michelangelo encoder;
    # configs/models/bpt.yaml sets its values, official-weights.md §3.3, §3.4).
    head_dim: int = param(0, "decoder attention channels per head (0: n_embd / n_head; x-transformers' default is 64 at any width)", check=">= 0")
    attn_qk_norm_scale: float | None = param(None, "decoder attention logits: null q.k / sqrt(head_dim); a number s: cosine similarity x s (l2-normalised q and k per head, official BPT 10), self and cross", check="> 0")
    cross_mem_kv: int = param(0, "learned memory key/values per head in front of the condition's in every cross-attention (official BPT 4; l2-normalised like the keys under qk-norm); self-attention has none", check=">= 0")
    attn_bias: bool = param(True, "biases on the decoder's attention projections (official BPT: none)")
    lm_head_bias: bool = param(False, "a bias on the decoder's output head (official BPT: yes)")
    cond_head_proj: bool = param(False, "the first latent (Michelangelo's shape embedding) gets its own projection to the decoder width, the rest cond_proj (official BPT)")
    fourier_include_pi: bool = param(True, "point-embedding frequencies 2^k * pi (EdgeRunner) or 2^k (Michelangelo, official BPT)")
    encoder_ff: Literal["geglu", "gelu"] = param("geglu", "point-encoder feed-forward: GEGLU, or a plain GELU MLP (Michelangelo, official BPT), both encoder_ff_ratio wide")
    latent_proj: bool = param(True, "a Linear(encoder_width -> latent_dim) after the encoder; off: the latents are the encoder's output (official BPT, latent_dim = encoder_width = 768)")
    context_skip_first: bool = param(False, "the context aggregator leaves latent 0 as it is and aggregates latents 1.. over the scene's latents 1.. (official BPT: the shape embedding is not aggregated)")

    def validate(self) -> None:
        for name in ("encoder_width",) + (() if self.head_dim else ("n_embd",)):
            heads = self.encoder_heads if name == "encoder_width" else self.n_head
            if getattr(self, name) % heads:
                raise ValueError(f"{name}={getattr(self, name)} is not divisible by its heads ({heads})")
        if self.latent_dim % self.context_heads:
            raise ValueError(f"latent_dim={self.latent_dim} is not divisible by context_heads ({self.context_heads})")
        if any(b <= a for a, b in zip(self.face_buckets, self.face_buckets[1:], strict=False)):
            raise ValueError(f"face_buckets must be increasing, got {self.face_buckets}")
        if not self.latent_proj and self.latent_dim != self.encoder_width:
            raise ValueError(f"latent_proj is off: latent_dim ({self.latent_dim}) must equal encoder_width ({self.encoder_width})")
        if self.cross_mem_kv and self.conditioning != "cross_attention":
            raise ValueError(f"cross_mem_kv={self.cross_mem_kv} needs conditioning: cross_attention")
        if self.face_rows and self.face_rows < len(self.face_buckets) + 2:
            raise ValueError(f"face_rows {self.face_rows} < len(face_buckets) + 2 = {len(self.face_buckets) + 2}")
        if self.conditioning != "prefix" and (self.face_buckets or self.face_rows):
            raise ValueError(f"face_buckets / face_rows are prefix-conditioning settings; conditioning "
                             f"{self.conditioning!r} has no face-count table (remove them)")
        for name, width in (("mlp_ratio", self.n_embd), ("encoder_ff_ratio", self.encoder_width)):
            if round(getattr(self, name) * width) < 1:
                raise ValueError(f"{name}={getattr(self, name)} leaves no hidden unit at width {width}")


@dataclass
class TrainConfig:
    run_dir: str = param("runs/default", "run directory: checkpoints, logs, the resolved config")
    stage: Literal[1, 2] = param(2, "1: loss on <bos> pose <sep> (layout bootstrapping; see stage1_mesh_tokens); 2: full sequence")
    stage1_mesh_tokens: int = param(0, "stage 1 also trains on the first N tokens of `mesh <eos>`, whose start names the object "
                                       "(0: pose only, the paper)", check=">= 0")
    init_from: str | None = param(None, "checkpoint (folder or .safetensors) to initialize weights from")
    max_steps: int = param(30000, "optimizer steps", check=">= 1")
    global_batch_size: int = param(64, "sequences per optimizer step over all ranks and accumulation", check=">= 1")
    micro_batch_size: int = param(8, "sequences per forward pass on one rank", check=">= 1")
    lr: float = param(1e-4, "peak learning rate (AdamW; 0 keeps the weights as initialized)", check=">= 0")
    min_lr: float = param(1e-5, "learning rate at the end of the cosine decay", check=">= 0")
    warmup_steps: int = param(500, "linear warm-up steps", check=">= 0")
    weight_decay: float = param(0.1, "AdamW weight decay, applied to matrices only", check=">= 0")
    betas: tuple[float, float] = param((0.9, 0.95), "AdamW betas", check="[0, 1)")
    grad_clip: float = param(1.0, "clip the global gradient norm to this value", check="> 0")
    pose_loss_weight: float = param(1.0, "weight of each pose target against a mesh target in the loss (1: plain token mean, the paper)", check=">= 0")
    mesh_head_tokens: int = param(0, "the first N mesh targets of each sequence, whose start names the object, "
                                     "are counted mesh_head_weight times (0: none)", check=">= 0")
    mesh_head_weight: float = param(1.0, "weight of each of those mesh_head_tokens targets in the loss (1: plain token mean, the paper)", check=">= 0")
    precision: Literal["auto", "bf16", "fp32"] = param("auto", "autocast of training, its val samples and inference; auto: bf16 on a GPU that supports it, else fp32")
    seed: int = param(0, "seed for weights, data order and augmentation", check=">= 0")
    log_every: int = param(10, "steps between logged scalars", check=">= 1")
    val_every: int = param(1000, "steps between validation passes (0: none)", check=">= 0")
    val_samples: int = param(4, "validation objects generated at each validation pass and written as OBJ beside their GT", check=">= 0")
    val_max_new_tokens: int = param(4096, "cap on the tokens each validation sample generates (and max_seq_len - 1); "
                                          "rank 0 generates while the other ranks wait", check=">= 1")
    dist_timeout_minutes: float = param(30.0, "how long a collective waits for the other ranks before failing "
                                              "(validation sampling on rank 0 must fit in it)", check="> 0")
    save_every: int = param(1000, "steps between checkpoints", check=">= 1")
    keep_last: int = param(3, "newest step checkpoints kept (last among them); best is kept besides", check=">= 1")
    compile: bool = param(False, "wrap the model in torch.compile")
    grad_checkpointing: bool = param(False, "recompute decoder activations in the backward pass to save memory")
    bucket_window: int = param(50, "global batches sorted by token length together to cut padding (0: off)", check=">= 0")

    def validate(self) -> None:
        if self.global_batch_size % self.micro_batch_size:
            raise ValueError(f"micro_batch_size {self.micro_batch_size} does not divide global_batch_size "
                             f"{self.global_batch_size} (global = micro x accumulation steps x ranks)")
        if self.min_lr > self.lr:
            raise ValueError(f"min_lr {self.min_lr} is above the peak lr {self.lr}")
        if self.mesh_head_weight != 1.0 and self.mesh_head_tokens == 0:
            raise ValueError(f"mesh_head_weight {self.mesh_head_weight} has no effect: mesh_head_tokens is 0")


@dataclass
class EvalConfig:
    points_per_mesh: int = param(10000, "uniform surface points sampled per mesh for scoring", check=">= 1")
    fit_points: int = param(5000, "points of each cloud used to fit the object-level alignment", check=">= 1")
    restarts: int = param(20, "alignment restarts from random initial yaws, optimized as one batch", check=">= 1")
    object_steps: int = param(50, "Adam steps of the object-level 7-DoF alignment", check=">= 0")
    scene_steps: int = param(200, "Adam steps of the scene-level 7-DoF alignment", check=">= 0")
    align_lr: float = param(0.05, "Adam learning rate of the alignment", check="> 0")
    f_threshold: float = param(0.002, "F-score threshold on the squared nearest-neighbour distance", check="> 0")
    f_threshold_loose: float = param(0.1, "second, looser F-score threshold reported beside the main one", check="> 0")
    seed: int = param(0, "seed for surface sampling and alignment restarts", check=">= 0")
    skip_failed: bool = param(False, "reproduce the reference's rule of dropping failed objects from the averages")
    min_mask_area: int = param(1600, "object level: GT objects whose panoptic mask has fewer pixels are not scored "
                                     "(the reference script's 1600 at 484x648; 0 scores every visible object)", check=">= 0")


@dataclass
class Config:
    data: DataConfig = param(DataConfig(), "dataset, sampling and augmentation")
    tokenizer: TokenizerConfig = param(TokenizerConfig(), "mesh and pose tokenization")
    model: ModelConfig = param(ModelConfig(), "encoder, context aggregation and decoder")
    train: TrainConfig = param(TrainConfig(), "optimization, schedule, checkpoints and logging")
    eval: EvalConfig = param(EvalConfig(), "the evaluation protocol (paper defaults; smaller for CPU runs)")
