"""Train a motion critic for a model folder on its own training split (until `dpa-motion critic` exists).

    python benchmarks/diagnostics/make_critic.py --out runs/critic [--model DIR] [--seed 0] [--threads 1]

Examples: the model's training windows and as many of its own samples (`dpa_edge.generation.motion_critic`), each
noised once and denoised with CFG 2; the critic's balanced accuracy on a held-back tenth of the clips is printed
and written beside it (critic_record.json).
"""
import argparse
import json
import time
from pathlib import Path

import torch

from dpa_edge.data.sources import load_model_windows
from dpa_edge.generation.motion_critic import critic_examples, model_sha256, train_critic
from dpa_edge.model.pretrained import DEFAULT_MODEL_DIR, load_pretrained

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", required=True)
parser.add_argument("--model", default=str(DEFAULT_MODEL_DIR))
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--threads", type=int, default=1)
args = parser.parse_args()
torch.set_num_threads(args.threads)
loaded = load_pretrained(args.model)
split = load_model_windows(args.model)
start = time.perf_counter()
examples = critic_examples(loaded.model, loaded.normalizer, split.train, seed=args.seed)
made = time.perf_counter() - start
critic, record = train_critic(examples, nfeats=loaded.model.config.nfeats, model_sha=model_sha256(args.model),
                              classes=loaded.classes, seed=args.seed)
record.update(model=str(args.model), train_windows=len(split.train), examples_seconds=round(made, 1),
              train_seconds=round(time.perf_counter() - start - made, 1))
critic.save_pretrained(args.out)
Path(args.out, "critic_record.json").write_text(json.dumps(record, indent=1) + "\n")
print(json.dumps(record))
