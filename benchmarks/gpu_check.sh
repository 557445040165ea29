#!/usr/bin/env bash
# GPU paths in one run of at most 8 minutes; prints what it saw and steps/s.
#
#   bash benchmarks/gpu_check.sh [PYTHON]      (PYTHON: default .venv/bin/python, else python3)
#
# 1. torch sees CUDA, and JAX lists its devices (a GPU when jax[cuda] is installed);
# 2. the XLand vector env with every LARM of xland-10 steps on JAX's default device;
# 3. `harness train --algo ppo --num-gpus 1` on xland-10: the lean PPO learner on CUDA
#    (steps/s including learning, from the run's curve);
# 4. the JAX PPO anchor (benchmarks/ppo_anchor.py) on the same device;
# 5. vLLM's engine inside a Ray actor with a tiny random-weight model built from a config on the
#    spot (no weights are fetched), when vllm is importable.
# Each part prints one line "gpu_check <part>: ..."; the last line is a JSON summary.
set -uo pipefail
cd "$(dirname "$0")/.."
PY="${1:-}"
if [ -z "$PY" ]; then
  if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi
fi
export OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
OUT="${OUT:-$(mktemp -d)}"
mkdir -p "$OUT"
status=0
part() {  # part NAME SECONDS CMD...: run with a time limit, keep going on failure
  local name=$1 limit=$2; shift 2
  if timeout "$limit" "$@" >"$OUT/$name.log" 2>&1; then
    grep "^gpu_check" "$OUT/$name.log" || tail -3 "$OUT/$name.log"
  else
    echo "gpu_check $name: FAILED (exit $?); last lines:"; tail -15 "$OUT/$name.log"; status=1
  fi
}

part devices 60 "$PY" - <<'EOF'
import jax, torch
print(f"gpu_check devices: torch {torch.__version__} cuda={torch.cuda.is_available()} "
      f"{torch.cuda.get_device_name(0) if torch.cuda.is_available() else ''}; "
      f"jax {jax.__version__} {jax.devices()}")
EOF

part env 120 "$PY" - <<'EOF'
import sys, time
sys.path.insert(0, ".")
import jax, numpy as np
from benchmarks.ppo_anchor import build_env
env = build_env("xland-10", 4096)
env.reset(seed=0)
rng = np.random.default_rng(0)
env.step(rng.integers(0, 6, env.num_envs))  # compile
t = time.perf_counter()
for _ in range(50):
    env.step(rng.integers(0, 6, env.num_envs))
rate = 50 * env.num_envs / (time.perf_counter() - t)
print(f"gpu_check env: XLandVectorEnv x{env.num_envs} (xland-10 LARMs) on "
      f"{jax.devices()[0].platform}: {rate:,.0f} steps/s (host arrays out)")
EOF

part train 240 "$PY" - <<'EOF'
import sys, statistics
sys.path.insert(0, ".")
import ray, torch
ray.init(include_dashboard=False, log_to_driver=False, logging_level="ERROR")
from harness.rl.train import TrainConfig, build_algorithm, train
cfg = TrainConfig(taskset="xland-10", algo="ppo", steps=8 * 16 * 4100, num_gpus=1,
                  out="/tmp/gpu-check-train", checkpoint_every=10**6,
                  overrides={"num_envs": 4096})
algo, _ = build_algorithm(cfg)
device = algo.learner_group._learner._device
algo.stop()
curve = train(cfg, progress=False)["curve"]
rate = statistics.median(c["env_steps_per_s"] for c in curve[1:])
print(f"gpu_check train: lean PPO learner on {device}, 4096 envs x 16 steps: "
      f"{rate:,.0f} env steps/s including learning")
EOF

part anchor 180 "$PY" benchmarks/ppo_anchor.py --num-envs 4096 --iterations 8

if "$PY" -c "import vllm" 2>/dev/null; then
  part vllm 240 "$PY" - <<'EOF'
import os, sys, tempfile
sys.path.insert(0, ".")
import ray
from transformers import LlamaConfig, LlamaForCausalLM, PreTrainedTokenizerFast
from tokenizers import Tokenizer, models, pre_tokenizers
folder = tempfile.mkdtemp()
vocab = {chr(c): i for i, c in enumerate(range(32, 127))} | {"<s>": 95, "</s>": 96}
tok = Tokenizer(models.WordLevel(vocab, unk_token="</s>"))
tok.pre_tokenizer = pre_tokenizers.Split("", "isolated")
PreTrainedTokenizerFast(tokenizer_object=tok, bos_token="<s>", eos_token="</s>",
                        unk_token="</s>").save_pretrained(folder)
LlamaForCausalLM(LlamaConfig(vocab_size=97, hidden_size=64, intermediate_size=128,
                             num_hidden_layers=2, num_attention_heads=4,
                             num_key_value_heads=4, max_position_embeddings=512)
                 ).save_pretrained(folder)
ray.init(include_dashboard=False, log_to_driver=False, logging_level="ERROR")

@ray.remote(num_gpus=1)
class Engine:
    def __init__(self, path):
        from vllm import LLM
        self.llm = LLM(path, gpu_memory_utilization=0.2, max_model_len=512, enforce_eager=True)
    def generate(self, prompt):
        from vllm import SamplingParams
        out = self.llm.generate([prompt], SamplingParams(max_tokens=16, temperature=0))
        return out[0].outputs[0].text

text = ray.get(Engine.remote(folder).generate.remote("STATES: u0"))
print(f"gpu_check vllm: engine in a Ray actor answered {len(text)} characters")
EOF
else
  echo "gpu_check vllm: vllm is not importable here (pip install -e '.[vllm]'); skipped"
fi

"$PY" - "$OUT" <<'EOF'
import json, os, sys
out = sys.argv[1]
lines = {}
for name in sorted(os.listdir(out)):
    for line in open(os.path.join(out, name)):
        if line.startswith("gpu_check") or line.startswith('{"benchmark"'):
            lines[name[:-4]] = line.strip()
print(json.dumps({"gpu_check": lines}))
EOF
exit $status
