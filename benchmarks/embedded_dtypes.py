"""Why the embedded model runs in bfloat16: its decoding time per token by weight type.

    python benchmarks/embedded_dtypes.py [--fm smollm2-135m] [--tokens 20]

Decoding reads every weight once a token, so on a CPU it is bound by memory: fewer bytes per
weight, faster tokens. Each row is the same model (the registry's GGUF, converted to an HF
folder as the embedded backend does) decoding ``--tokens`` tokens after a 20-token prompt,
on 1 and 2 torch threads, in the same process: float32, bfloat16, float16 and int8 dynamic
quantization of the linear layers, interleaved over ``--repeats`` rounds (the machine's speed
drifts; medians are kept). The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fm", default="smollm2-135m")
    p.add_argument("--tokens", type=int, default=40)
    p.add_argument("--repeats", type=int, default=3, help="interleaved rounds; medians kept")
    args = p.parse_args()

    import torch
    import transformers

    from llm_serving import get_model
    from llm_serving.files import cached_hf, resolve_model_file

    transformers.logging.set_verbosity_error()
    folder = cached_hf(resolve_model_file(get_model(args.fm).model), "float32")

    def ms_per_token(model, threads: int) -> float:
        torch.set_num_threads(threads)
        cache = transformers.DynamicCache(config=model.config)
        with torch.inference_mode():
            model(input_ids=torch.randint(0, 1000, (1, 20)), cache=cache, use_cache=True,
                  logits_to_keep=1)
            start = time.perf_counter()
            for _ in range(args.tokens):
                model(input_ids=torch.tensor([[5]]), cache=cache, use_cache=True,
                      logits_to_keep=1)
        return round((time.perf_counter() - start) / args.tokens * 1000, 1)

    models = {}
    for name, dtype in (("float32", torch.float32), ("bfloat16", torch.bfloat16),
                        ("float16", torch.float16), ("int8_dynamic", None)):
        model = transformers.AutoModelForCausalLM.from_pretrained(
            folder, dtype=dtype or torch.float32).eval()
        if dtype is None:
            model = torch.ao.quantization.quantize_dynamic(model, {torch.nn.Linear},
                                                           dtype=torch.qint8)
        models[name] = model
        ms_per_token(model, 1)  # warm-up: the first call sets up its kernels
    times = {name: {1: [], 2: []} for name in models}
    for _ in range(args.repeats):
        for name, model in models.items():
            for threads in (1, 2):
                times[name][threads].append(ms_per_token(model, threads))
    rows = {name: {"ms_per_token_1_thread": statistics.median(t[1]),
                   "ms_per_token_2_threads": statistics.median(t[2]),
                   "all_2_threads": t[2]} for name, t in times.items()}
    for name, row in rows.items():
        print(f"{name:13s} {row}")
    base = rows["float32"]["ms_per_token_2_threads"]
    print(json.dumps({"benchmark": "embedded_dtypes", "fm": args.fm, "tokens": args.tokens,
                      "repeats": args.repeats,
                      "rows": rows, "speedup_over_float32_2_threads": {
                          k: round(base / v["ms_per_token_2_threads"], 2)
                          for k, v in rows.items()}}))


if __name__ == "__main__":
    main()
