"""Config loading: inheritance order, overrides, strict errors, save/reload, the shipped configs."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from pixarmesh.config import ConfigError, dump_config, load_config, save_config
from pixarmesh.schema import Config

REPO = Path(__file__).resolve().parent.parent
CONFIGS = sorted((REPO / "configs").rglob("*.yaml"))


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_base_chain_later_wins(tmp_path):
    write(tmp_path / "a.yaml", "train:\n  max_steps: 1\n  lr: 0.5\n  run_dir: from_a\n")
    write(tmp_path / "sub/b.yaml", "base: ../a.yaml\ntrain:\n  max_steps: 2\n")
    c = write(tmp_path / "sub/c.yaml", "base: b.yaml\ntrain:\n  lr: 0.25\n")
    cfg = load_config(c)
    assert cfg.train.max_steps == 2  # b over a
    assert cfg.train.lr == 0.25  # c over b over a
    assert cfg.train.run_dir == "from_a"  # untouched keys survive the merge
    assert cfg.train.warmup_steps == Config().train.warmup_steps  # schema default below everything


def test_base_list_is_merged_depth_first_in_order(tmp_path):
    write(tmp_path / "root.yaml", "train:\n  max_steps: 1\n  seed: 1\n  lr: 1.0\n")
    write(tmp_path / "x.yaml", "base: root.yaml\ntrain:\n  max_steps: 10\n")
    write(tmp_path / "y.yaml", "train:\n  seed: 20\n")
    c = write(tmp_path / "c.yaml", "base: [x.yaml, y.yaml]\ntrain:\n  lr: 3.0\n")
    cfg = load_config(c)
    assert (cfg.train.max_steps, cfg.train.seed, cfg.train.lr) == (10, 20, 3.0)
    # order matters: the later base wins a shared key
    write(tmp_path / "z.yaml", "train:\n  max_steps: 99\n")
    d = write(tmp_path / "d.yaml", "base: [z.yaml, x.yaml]\n")
    e = write(tmp_path / "e.yaml", "base: [x.yaml, z.yaml]\n")
    assert load_config(d).train.max_steps == 10
    assert load_config(e).train.max_steps == 99


def test_lists_replace_rather_than_merge(tmp_path):
    write(tmp_path / "a.yaml", "train:\n  betas: [0.1, 0.2]\n")
    b = write(tmp_path / "b.yaml", "base: a.yaml\ntrain:\n  betas: [0.5, 0.6]\n")
    assert load_config(b).train.betas == (0.5, 0.6)


def test_overrides_apply_last_and_parse_yaml(tmp_path):
    c = write(tmp_path / "c.yaml", "train:\n  max_steps: 5\n")
    cfg = load_config(c, ["train.max_steps=7", "model.image_features=false", "train.betas=[0.8, 0.9]",
                          "train.init_from=null", "data.root=/some/where"])
    assert cfg.train.max_steps == 7
    assert cfg.model.image_features is False
    assert cfg.train.betas == (0.8, 0.9)
    assert cfg.train.init_from is None
    assert cfg.data.root == "/some/where"


def test_scientific_notation_is_a_float(tmp_path):
    c = write(tmp_path / "c.yaml", "train:\n  lr: 1e-4\n  min_lr: 3E-6\n")
    cfg = load_config(c, ["train.weight_decay=2e-2"])
    assert cfg.train.lr == 1e-4 and cfg.train.min_lr == 3e-6 and cfg.train.weight_decay == 0.02


def test_int_is_accepted_for_float_but_not_the_reverse(tmp_path):
    c = write(tmp_path / "c.yaml", "train:\n  lr: 1\n")
    assert load_config(c).train.lr == 1.0 and isinstance(load_config(c).train.lr, float)
    bad = write(tmp_path / "bad.yaml", "train:\n  max_steps: 1.5\n")
    with pytest.raises(ConfigError, match=r"train\.max_steps must be int, got float 1\.5"):
        load_config(bad)


def test_unknown_key_names_key_file_and_suggestion(tmp_path):
    write(tmp_path / "a.yaml", "train:\n  max_stepz: 3\n")
    c = write(tmp_path / "c.yaml", "base: a.yaml\n")
    with pytest.raises(ConfigError) as e:
        load_config(c)
    msg = str(e.value)
    assert "max_stepz" in msg and "did you mean max_steps?" in msg
    assert str((tmp_path / "a.yaml").resolve()) in msg  # the file that introduced it, not the child


def test_unknown_section_and_override(tmp_path):
    c = write(tmp_path / "c.yaml", "trian:\n  max_steps: 3\n")
    with pytest.raises(ConfigError, match="unknown key 'trian' in the top level; did you mean train?"):
        load_config(c)
    ok = write(tmp_path / "ok.yaml", "")
    with pytest.raises(ConfigError) as e:
        load_config(ok, ["train.max_stepz=3"])
    assert "command-line override 'train.max_stepz=3'" in str(e.value)
    assert "did you mean max_steps?" in str(e.value)


def test_type_errors_name_field_and_expected_type(tmp_path):
    cases = {
        "train:\n  max_steps: lots\n": r"train\.max_steps must be int, got str 'lots'",
        "model:\n  image_features: 1\n": r"model\.image_features must be bool, got int 1",
        "tokenizer:\n  name: meshgpt\n": r"tokenizer\.name must be one of 'edgerunner', 'bpt'",
        "train:\n  betas: [0.9]\n": r"train\.betas must be list of 2 \(float, float\)",
        "train:\n  stage: 3\n": r"train\.stage must be one of 1, 2",
        "train: 5\n": r"train must be a mapping",
    }
    for i, (text, pattern) in enumerate(cases.items()):
        c = write(tmp_path / f"c{i}.yaml", text)
        with pytest.raises(ConfigError, match=pattern):
            load_config(c)


def test_validation_errors(tmp_path):
    cases = {
        "data:\n  train_bound: [0.9, 0.5]\n": "train_bound",
        "train:\n  stage1_mesh_tokens: -1\n": "stage1_mesh_tokens must be >= 0",
        "train:\n  mesh_head_weight: 20\n": "mesh_head_weight 20.0 has no effect: mesh_head_tokens is 0",
        "train:\n  mesh_head_tokens: 8\n  mesh_head_weight: -1\n": r"train\.mesh_head_weight must be >= 0, got -1\.0",
        "train:\n  val_max_new_tokens: 0\n": "val_max_new_tokens must be >= 1",
        "train:\n  dist_timeout_minutes: 0\n": "dist_timeout_minutes must be > 0",
    }
    for i, (text, pattern) in enumerate(cases.items()):
        with pytest.raises(ConfigError, match=pattern):
            load_config(write(tmp_path / f"c{i}.yaml", text))
    ok = load_config(write(tmp_path / "ok.yaml", "train:\n  mesh_head_tokens: 8\n  mesh_head_weight: 20\n"))
    assert (ok.train.mesh_head_tokens, ok.train.mesh_head_weight) == (8, 20.0)


@pytest.mark.parametrize("override, message", [
    ("train.grad_clip=-1", r"train\.grad_clip must be > 0, got -1\.0"),
    ("train.lr=.inf", r"train\.lr must be >= 0, got inf"),
    ("train.lr=.nan", r"train\.lr must be >= 0, got nan"),
    ("eval.restarts=0", r"eval\.restarts must be >= 1, got 0"),
    ("train.betas=[0.9, 1.5]", r"train\.betas must be in \[0, 1\), got \(0\.9, 1\.5\)"),
    ("model.dropout=1", r"model\.dropout must be in \[0, 1\), got 1\.0"),
    ("train.max_steps=0", r"train\.max_steps must be >= 1, got 0"),
    ("train.micro_batch_size=3", r"micro_batch_size 3 does not divide global_batch_size 64"),
])
def test_out_of_range_values_name_key_value_and_source(override, message):
    with pytest.raises(ConfigError, match=message) as e:
        load_config(None, [override])
    assert f"command-line override {override!r}" in str(e.value) or "train:" in str(e.value)


def test_every_violation_is_reported_at_once(tmp_path):
    c = write(tmp_path / "c.yaml", "train:\n  lr: -1\n  max_stepz: 3\neval:\n  restarts: 0\n")
    with pytest.raises(ConfigError) as e:
        load_config(c, ["data.object_points=0", "model.n_layer=two"])
    text = str(e.value)
    assert text.startswith("5 config errors")
    for part in (f"{c}: train.lr must be >= 0", f"{c}: unknown key 'max_stepz'", f"{c}: eval.restarts must be >= 1",
                 "'data.object_points=0': data.object_points must be >= 1", "model.n_layer must be int"):
        assert part in text


def test_every_numeric_field_declares_a_range_its_default_satisfies():
    import dataclasses
    import typing

    from pixarmesh.config import range_violation
    from pixarmesh.schema import Config

    for section in dataclasses.fields(Config):
        cls = typing.get_type_hints(Config)[section.name]
        hints, obj = typing.get_type_hints(cls), cls()
        for f in dataclasses.fields(cls):
            numeric = {int, float} & set(typing.get_args(hints[f.name]) or (hints[f.name],))
            if numeric and f.name not in ("stage",):
                assert "check" in f.metadata, f"{section.name}.{f.name} declares no range"
                assert range_violation(f, getattr(obj, f.name)) is None, f"{section.name}.{f.name} default"


def test_a_config_that_is_not_utf8_names_its_file(tmp_path):
    c = tmp_path / "latin1.yaml"
    c.write_bytes("train:\n  run_dir: caf\xe9\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=rf"{c}: not a UTF-8 text file"):
        load_config(c)


def test_base_errors(tmp_path):
    write(tmp_path / "a.yaml", "base: b.yaml\n")
    write(tmp_path / "b.yaml", "base: a.yaml\n")
    with pytest.raises(ConfigError, match="cycle"):
        load_config(tmp_path / "a.yaml")
    missing = write(tmp_path / "m.yaml", "base: nowhere.yaml\n")
    with pytest.raises(ConfigError, match="config file not found: .*nowhere.yaml"):
        load_config(missing)
    broken = write(tmp_path / "broken.yaml", "train: [unclosed\n")
    with pytest.raises(ConfigError, match="broken.yaml: invalid YAML"):
        load_config(broken)


def test_save_reload_round_trip(tmp_path):
    c = write(tmp_path / "c.yaml", "train:\n  lr: 3e-5\n  init_from: ckpt/last\n  betas: [0.8, 0.99]\n"
                                   "data:\n  root: 'null'\n")
    cfg = load_config(c, ["model.n_layer=3", "data.depth=pred"])
    path = save_config(cfg, tmp_path / "run" / "config.yaml")
    again = load_config(path)
    assert again == cfg
    assert again.data.root == "null"  # a string that looks like YAML null survives quoting
    assert not list(path.parent.glob(".*.tmp"))  # nothing half-written left behind


def test_every_field_has_a_one_line_help():
    def walk(cls, prefix=""):
        for f in dataclasses.fields(cls):
            assert f.metadata.get("help"), f"{prefix}{f.name} has no help text"
            if dataclasses.is_dataclass(f.type) or dataclasses.is_dataclass(getattr(cls(), f.name)):
                walk(type(getattr(cls(), f.name)), f"{prefix}{f.name}.")

    walk(Config)
    text = dump_config(Config())
    assert "max_steps: 30000  # optimizer steps" in text


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: str(p.relative_to(REPO)))
def test_shipped_configs_load_and_round_trip(path, tmp_path):
    cfg = load_config(path)
    assert load_config(save_config(cfg, tmp_path / "c.yaml")) == cfg


def test_paper_stage_settings():
    er1 = load_config(REPO / "configs/front3d/edgerunner/stage1.yaml")
    er2 = load_config(REPO / "configs/front3d/edgerunner/stage2.yaml")
    b1 = load_config(REPO / "configs/front3d/bpt/stage1.yaml")
    b2 = load_config(REPO / "configs/front3d/bpt/stage2.yaml")
    assert (er1.train.stage, er1.train.max_steps, er2.train.stage, er2.train.max_steps) == (1, 100000, 2, 30000)
    assert (b1.train.max_steps, b2.train.max_steps) == (30000, 25000)
    assert er2.train.init_from == er1.train.run_dir + "/checkpoints/last"
    assert b2.tokenizer.name == "bpt" and b2.model.conditioning == "cross_attention"
    assert b2.data.object_points == 4096 and er2.data.object_points == 8192
    for cfg in (er1, er2, b1, b2):
        t = cfg.train
        assert (t.lr, t.min_lr, t.warmup_steps, t.weight_decay, t.betas, t.grad_clip, t.global_batch_size) == (
            1e-4, 1e-5, 500, 0.1, (0.9, 0.95), 1.0, 64)
    ab = load_config(REPO / "configs/front3d/bpt/ablations/no_image_no_context/stage2.yaml")
    assert ab.model.image_features is False and ab.model.context_aggregation is False
    assert ab.tokenizer.name == "bpt" and ab.train.stage == 2
    assert ab.train.init_from == "runs/front3d/bpt/ablations/no_image_no_context/stage1/checkpoints/last"


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "pixarmesh", *args], capture_output=True, text=True, cwd=REPO)


def test_cli_config_show_typo_fails_with_suggestion():
    r = run_cli("config", "show", "configs/toy/tiny.yaml", "train.max_stepz=3")
    assert r.returncode != 0
    assert "did you mean max_steps?" in r.stderr and "max_stepz" in r.stderr


def test_cli_config_show_prints_resolved_config(tmp_path):
    r = run_cli("config", "show", "configs/toy/tiny.yaml", "train.max_steps=3")
    assert r.returncode == 0, r.stderr
    out = write(tmp_path / "shown.yaml", r.stdout)
    cfg = load_config(out)
    assert cfg == load_config(REPO / "configs/toy/tiny.yaml", ["train.max_steps=3"])


def test_cli_help_lists_subcommands():
    r = run_cli("--help")
    assert r.returncode == 0
    for name in ("config", "demo"):
        assert name in r.stdout


# Bytes one decoder block keeps for the backward pass per token, in units of n_embd, under bf16
# autocast: measured by recording the tensors autograd saves (torch.autograd.graph.saved_tensors_hooks)
# for one Block at two lengths and taking the difference per token (the method of the GPU audit;
# test_saved_bytes_per_token_match_the_measurement below re-measures them). 36.1 and 62.2 measured.
SAVED_PER_TOKEN = {("prefix", "gelu"): 37, ("cross_attention", "geglu"): 63}
BLOCK_INPUT = 4  # with grad_checkpointing a block keeps only its fp32 input, 4 bytes per channel
ACTIVATION_BUDGET_GIB = 70  # of an 80 GB GPU, leaving room for weights, AdamW state, logits, the encoder


def decoder_activation_gib(cfg) -> float:
    """Decoder activations of one micro-batch of the longest sequences (GiB), from the resolved config."""
    from pixarmesh.tokenizers import tokenizer_from_config

    m, t = cfg.model, cfg.train
    prefix = m.num_latents + 1 if m.conditioning == "prefix" else 0
    seq = m.max_seq_len  # stage 1: <bos> pose <sep> and the first stage1_mesh_tokens of the mesh
    if t.stage == 1:
        seq = min(m.max_seq_len, tokenizer_from_config(cfg.tokenizer).pose_length + 2 + t.stage1_mesh_tokens)
    tokens = t.micro_batch_size * (prefix + seq)
    block = SAVED_PER_TOKEN[(m.conditioning, m.mlp)] * m.n_embd * tokens
    if t.grad_checkpointing:  # every block's input, plus one block's activations recomputed in the backward pass
        total = m.n_layer * BLOCK_INPUT * m.n_embd * tokens + block
    else:
        total = m.n_layer * block
    return total / 2**30


@pytest.mark.parametrize("path", [p for p in CONFIGS if "front3d" in p.parts and p.name.startswith("stage")],
                         ids=lambda p: str(p.relative_to(REPO)))
def test_front3d_configs_fit_the_activation_budget(path):
    cfg = load_config(path)
    assert decoder_activation_gib(cfg) < ACTIVATION_BUDGET_GIB
    if cfg.train.stage == 2:  # without recomputation these would not fit (the reason it is on)
        off = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, grad_checkpointing=False))
        assert decoder_activation_gib(off) > ACTIVATION_BUDGET_GIB


@pytest.mark.parametrize("conditioning,mlp", list(SAVED_PER_TOKEN))
def test_saved_bytes_per_token_match_the_measurement(conditioning, mlp):
    import torch

    from pixarmesh.models.decoder import Block
    from pixarmesh.schema import ModelConfig

    d = 128
    cfg = ModelConfig(n_layer=1, n_embd=d, n_head=4, max_seq_len=512, latent_dim=8, num_latents=16,
                      conditioning=conditioning, mlp=mlp)
    torch.manual_seed(0)
    block = Block(cfg)
    ctx = torch.randn(1, 16, d) if conditioning == "cross_attention" else None

    def saved_bytes(t: int) -> int:
        seen = {}

        def pack(x):
            seen[x.untyped_storage().data_ptr()] = x.untyped_storage().nbytes()
            return x

        x = torch.randn(1, t, d, requires_grad=True)  # (B, T, C)
        with torch.autograd.graph.saved_tensors_hooks(pack, lambda x: x), torch.autocast("cpu", dtype=torch.bfloat16):
            block(x, ctx)
        return sum(seen.values())

    per_token = (saved_bytes(384) - saved_bytes(128)) / 256 / d  # fixed costs (bf16 weight copies) cancel
    assert 0.9 * SAVED_PER_TOKEN[(conditioning, mlp)] < per_token <= SAVED_PER_TOKEN[(conditioning, mlp)]
