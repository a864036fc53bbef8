"""Our batched constrained greedy decoding against transformers' `generate`, on the same imported weights.

A tiny official-format checkpoint (the tiny preset's sizes, `configs/models/tiny.yaml`, float32 on
the CPU; the paper preset in bf16 on a GPU is not implemented here: no GPU was lent) is written with the official tensor names and imported. Both
sides then decode the mesh after the same forced `<bos>` + 25 layout tokens, greedily, under the
released constraint (official-weights.md §3.1 E14): ours as the DFA of
`pixarmesh.models.official_decoding.official_grammar` in `generate_tokens` (KV cache, all rows in one
batch), transformers' `OPTForCausalLM.generate(inputs_embeds=..., prefix_allowed_tokens_fn=...)` with
the released counter function. The EOS row of the output head is set so that it never wins: every row
decodes exactly N tokens, and the tokens of both sides are asserted equal.

    .venv/bin/python benchmarks/bench_official_generate.py [--tokens 256] [--repeats 3] [--threads 1]

Prints tokens/s at batch 1 and 8 for both and the ratio; writes `benchmarks/results/bench_official_generate.json`.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "models"))

from official_format import TINY_PRESET, official_checkpoint  # noqa: E402

from pixarmesh.io import atomic_write_text  # noqa: E402
from pixarmesh.models.convert import import_weights  # noqa: E402
from pixarmesh.models.generate import SamplingConfig, generate_tokens  # noqa: E402
from pixarmesh.models.official_decoding import LAYOUT_TOKENS, official_grammar  # noqa: E402
from pixarmesh.models.pretrained import from_pretrained  # noqa: E402


def released_constraint(batch_id, input_ids, states, rows):
    """The released prefix_allowed_tokens_fn: BOM first, 9 coordinates after BOM, 3 after L/R, then L/R/BOM/EOS."""
    state = states[batch_id]
    if input_ids.shape[0] == 0:
        return [5]
    last = int(input_ids[-1])
    if last == 5:
        state["counter"] = 9
    elif last in (3, 4):
        state["counter"] = 3
    elif last >= 6:
        state["counter"] -= 1
    return list(range(6, rows)) if state["counter"] > 0 else [3, 4, 5, 2]


def hf_reference(ref, tensors, cond, prompt, tokens: int):
    """transformers' generate on [LN(Linear(cond)), face row 0, embed(prompt)] under the released constraint."""
    z = torch.nn.functional.linear(cond, tensors["projector.cond_proj.weight"], tensors["projector.cond_proj.bias"])
    z = torch.nn.functional.layer_norm(z, (z.shape[-1],), tensors["projector.cond_norm.weight"],
                                       tensors["projector.cond_norm.bias"])
    face = tensors["embed_num_face.weight"][0].expand(cond.shape[0], 1, -1)
    x = torch.cat([z, face, ref.model.decoder.embed_tokens(prompt)], dim=1).to(ref.dtype)
    states = [{"counter": 0} for _ in range(cond.shape[0])]
    fn = partial(released_constraint, states=states, rows=ref.config.vocab_size)
    out = ref.generate(inputs_embeds=x, attention_mask=torch.ones(x.shape[:2], dtype=torch.long, device=x.device),
                       max_new_tokens=tokens, do_sample=False, use_cache=True, prefix_allowed_tokens_fn=fn,
                       pad_token_id=0, eos_token_id=2)
    return out[:, -tokens:]


def ours(model, cond, prompt, tokens: int):
    g = official_grammar(model.tokenizer, model.decoder.wte.num_embeddings)
    s = SamplingConfig(max_new_tokens=LAYOUT_TOKENS + tokens)
    rows = generate_tokens(model.decoder, cond, 1, g, s, prefix=prompt)
    return torch.stack([torch.as_tensor(r["tokens"][-tokens:]) for r in rows])


def best_time(fn, repeats: int, device) -> tuple[float, torch.Tensor]:
    out, best = None, float("inf")
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t0 = time.perf_counter()
        out = fn()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tokens", type=int, default=256, help="mesh tokens decoded per row")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads for both sides (1: steady on a shared machine)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device("cpu")
    with tempfile.TemporaryDirectory() as tmp:
        ref, tensors = official_checkpoint(Path(tmp) / "src", s=TINY_PRESET, seed=0)
        with torch.no_grad():  # EOS never wins: every row decodes `tokens` tokens on both sides
            ref.lm_head.weight[2] = -ref.lm_head.weight.abs().max() * 10 * torch.sign(
                ref.model.decoder.layers[-1].final_layer_norm.bias)
            ref.model.decoder.layers[-1].final_layer_norm.bias.add_(ref.model.decoder.layers[-1].final_layer_norm.bias.sign() * 3)
        for name, t in ref.state_dict().items():
            tensors[name] = t.detach().clone()
        tensors["model.decoder.embed_positions.weight"] = ref.model.decoder.embed_positions.weight[2:].detach().clone()
        from safetensors.torch import save_file

        save_file({k: v.contiguous() for k, v in tensors.items()}, str(Path(tmp) / "src" / "model.safetensors"))
        import_weights("edgerunner", Path(tmp) / "src", Path(tmp) / "run", config=ROOT / "configs/models/tiny.yaml")
        model = from_pretrained(Path(tmp) / "run", pretrained_image_encoder=False).eval()
    ref = ref.eval()
    rows_out = []
    for batch in (1, 8):
        g = torch.Generator().manual_seed(batch)
        cond = torch.randn(batch, TINY_PRESET["latents"], TINY_PRESET["latent_dim"], generator=g)
        prompt = torch.cat([torch.ones(batch, 1, dtype=torch.long),
                            torch.randint(6, 70, (batch, LAYOUT_TOKENS), generator=g)], dim=1)
        with torch.no_grad():
            t_ours, a = best_time(lambda c=cond, p=prompt: ours(model, c, p, args.tokens), args.repeats, device)
            t_hf, b = best_time(lambda c=cond, p=prompt: hf_reference(ref, tensors, c, p, args.tokens), args.repeats, device)
        same = torch.equal(a, b.cpu())
        assert same, f"batch {batch}: tokens differ at {(a != b.cpu()).nonzero()[:5].tolist()}"
        n = batch * args.tokens
        rows_out.append({"batch": batch, "tokens_per_row": args.tokens, "same_tokens": same,
                         "ours_tok_s": round(n / t_ours, 1), "hf_tok_s": round(n / t_hf, 1),
                         "ours_over_hf": round(t_hf / t_ours, 2)})
    print(f"{'batch':>5} {'tokens/row':>10} {'ours tok/s':>11} {'HF generate tok/s':>18} {'speed-up':>9} {'same tokens':>12}")
    for r in rows_out:
        print(f"{r['batch']:>5} {r['tokens_per_row']:>10} {r['ours_tok_s']:>11} {r['hf_tok_s']:>18} "
              f"{r['ours_over_hf']:>8}x {str(r['same_tokens']):>12}")
    result = {"machine": platform.platform(), "device": str(device), "cpu_threads": torch.get_num_threads(),
              "torch": torch.__version__, "preset": "tiny (configs/models/tiny.yaml sizes), float32", "rows": rows_out}
    path = ROOT / "benchmarks" / "results" / "bench_official_generate.json"
    atomic_write_text(path, json.dumps(result, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
