"""The imported EdgeRunner decoder equals transformers' OPTForCausalLM, teacher-forced, through the
KV cache and batched, for a post-LN and a pre-LN OPT (official-weights.md §4)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from official_format import SIZES, official_checkpoint

from pixarmesh.models.convert import import_weights
from pixarmesh.models.pretrained import from_pretrained

REPO_TINY = Path(__file__).resolve().parents[2] / "configs/models/tiny.yaml"


def reference_logits(ref, tensors, cond, tokens):
    """HF OPT on [LN(Linear(cond)), face row 0, embed(tokens)]: logits of the token positions (B, T, V)."""
    z = torch.nn.functional.linear(cond, tensors["projector.cond_proj.weight"], tensors["projector.cond_proj.bias"])
    z = torch.nn.functional.layer_norm(z, (z.shape[-1],), tensors["projector.cond_norm.weight"],
                                       tensors["projector.cond_norm.bias"])
    face = tensors["embed_num_face.weight"][0].expand(cond.shape[0], 1, -1)
    x = torch.cat([z, face, ref.model.decoder.embed_tokens(tokens)], dim=1)
    with torch.no_grad():
        out = ref(inputs_embeds=x, attention_mask=torch.ones(x.shape[:2], dtype=torch.long))
    return out.logits[:, z.shape[1] + 1:]


@pytest.fixture(scope="module", params=[False, True], ids=["post_ln", "pre_ln"])
def imported(request, tmp_path_factory):
    root = tmp_path_factory.mktemp("opt")
    ref, tensors = official_checkpoint(root / "src", pre_ln=request.param)
    import_weights("edgerunner", root / "src", root / "run", config=REPO_TINY)
    model = from_pretrained(root / "run", pretrained_image_encoder=False).eval()
    return ref, tensors, model, request.param


def inputs(batch=3, length=12, seed=5):
    g = torch.Generator().manual_seed(seed)
    cond = torch.randn(batch, SIZES["latents"], SIZES["latent_dim"], generator=g)
    tokens = torch.randint(0, SIZES["rows"], (batch, length), generator=g)
    return cond, tokens


def test_imported_config_says_what_the_file_says(imported):
    _, _, model, pre_ln = imported
    m = model.cfg
    assert (m.norm_position, m.final_norm, m.activation) == (("pre", True, "relu") if pre_ln else ("post", False, "relu"))
    assert model.decoder.wte.num_embeddings == SIZES["rows"] and model.decoder.vocab_size == 71
    assert model.decoder.wpe.num_embeddings == SIZES["latents"] + 1 + SIZES["max_seq_len"]
    assert (model.decoder.ln_f is not None) == pre_ln
    assert model.full_config.tokenizer.order == "meto"  # the traversal the released models were trained on


def test_teacher_forced_logits_equal_opt(imported):
    ref, tensors, model, _ = imported
    cond, tokens = inputs()
    want = reference_logits(ref, tensors, cond, tokens)
    with torch.no_grad():
        got = model.decoder(tokens, cond)[0]
    assert got.shape == want.shape == (3, 12, SIZES["rows"])
    assert (got - want).abs().max().item() < 1e-5


def test_kv_cache_prefill_and_steps_equal_opt(imported):
    ref, tensors, model, _ = imported
    cond, tokens = inputs(batch=2, length=10, seed=7)
    want = reference_logits(ref, tensors, cond, tokens)  # (B, T, V)
    with torch.no_grad():
        first, cache = model.decoder.prefill(tokens[:, :4], cond, capacity_tokens=16, chunk=2)
        got = [first]
        for t in range(4, 10):
            got.append(model.decoder.step(tokens[:, t], cache))
    got = torch.stack(got, dim=1)  # logits after tokens 3..9
    assert (got - want[:, 3:]).abs().max().item() < 1e-5


def test_batched_rows_equal_their_own_opt_runs(imported):
    ref, tensors, model, _ = imported
    cond, tokens = inputs(batch=4, length=9, seed=11)
    with torch.no_grad():
        first, cache = model.decoder.prefill(tokens[:, :1], cond, capacity_tokens=9)
        steps = [first] + [model.decoder.step(tokens[:, t], cache) for t in range(1, 9)]
    got = torch.stack(steps, dim=1)
    for row in range(4):  # each row alone through HF: batching mixes nothing between rows
        want = reference_logits(ref, tensors, cond[row:row + 1], tokens[row:row + 1])
        assert (got[row:row + 1] - want).abs().max().item() < 1e-5
