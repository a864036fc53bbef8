"""The full PixARMesh model: image features -> point encoder -> context aggregation -> AR decoder.

`PixARMesh.forward(batch)` takes the collate batch (the lead's contract: images, image_index,
object_points/uv[/normals], scene_points/uv, tokens, types, num_faces, ...) and returns the losses;
`encode(batch)` gives the decoder condition z_agg (B, L, latent_dim) that generation reuses.

The frozen DINOv2 is kept outside the module tree (``self.image_encoder`` is a plain attribute):
it has no entry in `parameters()` or `state_dict()`, so optimizers and checkpoints never see it;
`_apply` forwards `.to()`, `.cuda()`, `.double()` and friends to it, so it still follows the device.
"""

from __future__ import annotations

import torch
from torch import nn

from pixarmesh.models.context import ContextAggregator
from pixarmesh.models.decoder import Decoder
from pixarmesh.models.image_encoder import ImageEncoder
from pixarmesh.models.point_encoder import PointEncoder

__all__ = ["PixARMesh", "build_model"]


class PixARMesh(nn.Module):
    def __init__(self, model_cfg, vocab_size: int, pad_id: int, point_normals: bool = False,
                 pretrained_image_encoder: bool = True, coordinate_groups: list | None = None):
        super().__init__()
        m = model_cfg
        self.cfg = m
        self.point_normals = point_normals
        img = None
        if m.image_features:
            img = ImageEncoder(m.image_encoder, m.image_channels, pretrained=pretrained_image_encoder,
                               pad=m.image_pad)
        object.__setattr__(self, "image_encoder", img)  # outside the module tree: frozen, never saved
        self.point_encoder = PointEncoder(m, normals=point_normals)
        self.context = ContextAggregator(m) if m.context_aggregation else None
        self.decoder = Decoder(m, vocab_size)
        if m.coordinate_init:
            if coordinate_groups is None:
                raise ValueError("model.coordinate_init needs the tokenizer's coordinate_groups()")
            self.decoder.init_coordinate_rows(coordinate_groups)

    def _apply(self, fn, *args, **kwargs):
        super()._apply(fn, *args, **kwargs)
        if self.image_encoder is not None:
            self.image_encoder._apply(fn, *args, **kwargs)
        return self

    # --- conditioning ----------------------------------------------------------------------------
    def image_features(self, images: torch.Tensor) -> torch.Tensor | None:
        """(I, C, h, w) frozen DINOv2 map, or None when image features are switched off."""
        if self.image_encoder is None:
            return None
        return self.image_encoder(images).to(self.point_encoder.input_proj.weight.dtype)

    def encode(self, batch: dict) -> torch.Tensor:
        """z_agg (B, num_latents, latent_dim) for the objects of `batch`."""
        dtype = self.point_encoder.input_proj.weight.dtype
        feat = self.image_features(batch["images"]) if self.image_encoder is not None else None
        index = batch["image_index"]
        normals = batch.get("object_normals") if self.point_normals else None
        if self.point_normals and normals is None:
            raise ValueError("the model expects object_normals (data.point_normals is on) but the batch has none")
        z = self.point_encoder(batch["object_points"].to(dtype), normals, feat, index,
                               batch.get("object_uv"))  # (B, L, D)
        if self.context is None:
            return z
        n_img = batch["scene_points"].shape[0]
        scene_index = torch.arange(n_img, device=index.device)
        scene_normals = batch.get("scene_normals") if self.point_normals else None
        if self.point_normals and scene_normals is None:  # the shared encoder must see the scene as it sees objects
            raise ValueError("the model expects scene_normals (data.point_normals is on) but the batch has none")
        z_scene = self.point_encoder(batch["scene_points"].to(dtype), scene_normals, feat,
                                     scene_index, batch.get("scene_uv"))  # (I, L, D)
        return self.context(z, z_scene, index)

    # --- training --------------------------------------------------------------------------------
    def forward(self, batch: dict, return_logits: bool = False, mesh_head: int = 0) -> dict:
        """Next-token losses on ``batch["tokens"]``: loss, pose_loss, mesh_loss (+ counts, + logits,
        + head_loss over the first `mesh_head` mesh targets of each row when `mesh_head` > 0)."""
        cond = self.encode(batch)
        tokens, types = batch["tokens"], batch["types"]
        logits, losses = self.decoder(tokens[:, :-1], cond, targets=tokens[:, 1:], types=types[:, 1:],
                                      num_faces=batch.get("num_faces"), mesh_head=mesh_head)
        if return_logits:
            losses["logits"] = logits
        return losses

    def generate(self, batch: dict, tokenizer, sampling=None, stage1: bool = False):
        """Constrained generation of every object in `batch` (see `generate_objects`)."""
        from pixarmesh.models.generate import generate_objects

        return generate_objects(self, batch, tokenizer, sampling, stage1=stage1)


def build_model(cfg, tokenizer=None, pretrained_image_encoder: bool = True) -> PixARMesh:
    """The model a full `Config` describes (vocabulary from its tokenizer unless one is given)."""
    if tokenizer is None:
        from pixarmesh.tokenizers import tokenizer_from_config

        tokenizer = tokenizer_from_config(cfg.tokenizer)
    return PixARMesh(cfg.model, tokenizer.vocab_size, tokenizer.pad_id, point_normals=cfg.data.point_normals,
                     pretrained_image_encoder=pretrained_image_encoder,
                     coordinate_groups=tokenizer.coordinate_groups() if cfg.model.coordinate_init else None)
