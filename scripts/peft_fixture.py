"""A tiny random Llama and a LoRA adapter written by Hugging Face transformers and PEFT
themselves, with the logits PyTorch computes for a fixed id sequence: the fixture of
planner/tests/peft_interop.rs (an ignored test; PEFT_PYTHON names a Python with torch,
transformers and peft).

    python scripts/peft_fixture.py OUT   # OUT/base, OUT/adapter, OUT/expected.json
    python scripts/peft_fixture.py --load BASE ADAPTER OUT.json   # PEFT runs an adapter

With --load, PEFT reads an adapter written elsewhere (by scene-llm) over BASE and writes the
logits of the fixture's ids.
"""

import json
import sys

import torch
from peft import LoraConfig, get_peft_model
from transformers import LlamaConfig, LlamaForCausalLM


IDS = [3, 1, 4, 1, 5, 9, 2, 6, 5, 3]


def load(base: str, adapter: str, out: str) -> None:
    from peft import PeftModel

    model = LlamaForCausalLM.from_pretrained(base).eval()
    model = PeftModel.from_pretrained(model, adapter).eval()
    with torch.no_grad():
        logits = model(torch.tensor([IDS])).logits[0]
    with open(out, "w") as f:
        json.dump({"ids": IDS, "lora": logits.tolist()}, f)


def main() -> None:
    if sys.argv[1] == "--load":
        load(*sys.argv[2:5])
        return
    out = sys.argv[1]
    torch.manual_seed(0)
    config = LlamaConfig(vocab_size=64, hidden_size=32, intermediate_size=64,
                         num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=2,
                         max_position_embeddings=128, rms_norm_eps=1e-5, rope_theta=10000.0,
                         tie_word_embeddings=False, bos_token_id=1, eos_token_id=0)
    model = LlamaForCausalLM(config).eval()
    with torch.no_grad():  # norms are ones at initialisation: make them count
        for name, p in model.named_parameters():
            if "norm" in name:
                p.add_(0.1 * torch.randn_like(p))
    model.save_pretrained(f"{out}/base", safe_serialization=True)
    vocab = {"<eos>": 0, "<bos>": 1, **{f"w{i}": i for i in range(2, 64)}}
    tokenizer = {
        "version": "1.0", "truncation": None, "padding": None,
        "added_tokens": [{"id": 0, "content": "<eos>", "single_word": False, "lstrip": False,
                          "rstrip": False, "normalized": False, "special": True}],
        "normalizer": None, "pre_tokenizer": {"type": "Whitespace"}, "post_processor": None,
        "decoder": None, "model": {"type": "WordLevel", "vocab": vocab, "unk_token": "<eos>"},
    }
    with open(f"{out}/base/tokenizer.json", "w") as f:
        json.dump(tokenizer, f)
    ids = IDS
    with torch.no_grad():
        base = model(torch.tensor([ids])).logits[0]
    # init_lora_weights=False: B is random too, so the adapter changes the output.
    lora = LoraConfig(r=4, lora_alpha=8, target_modules=["q_proj", "v_proj", "down_proj"],
                      lora_dropout=0.0, init_lora_weights=False, task_type="CAUSAL_LM")
    peft_model = get_peft_model(model, lora).eval()
    with torch.no_grad():
        adapted = peft_model(torch.tensor([ids])).logits[0]
    peft_model.save_pretrained(f"{out}/adapter")
    with open(f"{out}/expected.json", "w") as f:
        json.dump({"ids": ids, "base": base.tolist(), "lora": adapted.tolist()}, f)


if __name__ == "__main__":
    main()
