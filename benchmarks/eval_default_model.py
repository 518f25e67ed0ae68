"""Quality of a trained class-conditioned model (the shipped default unless `--model`), for its model card.

Held-out data: the embedded set's test windows (N_c of class c). Generated: single-class windows (no
transition) by `dpa_edge.generation.sampler.sample_classes`: EDGE's DDIM, 50 steps, eta 1, CFG scale 2.

(a) Recognition. A `dpa_edge.evaluation.classifier` trained on the training windows (seeded) classifies the held-out
    windows and the "matched" samples (N_c samples of each class c); accuracy, balanced accuracy and
    per-class recall of both.
(b) Pooled FID_k / FID_m (AIST++ features of FK joint positions, `dpa_edge.evaluation.metrics`) against all held-out
    windows, of
    - matched: the N_c samples drawn for class c, for every c (the held-out class mix);
    - shuffled-class control: for each held-out window of class c, a sample drawn for class c + 1 (mod C),
      i.e. N_c samples of class c + 1: the same model and sampler with the class labels deranged;
    - data reference: N_c training windows of class c (seeded draw), the floor for this many windows.
    Per class only where N_c exceeds the kinetic dimensions (everyday): its N_c samples against its held-out
    windows, and N_c samples of class c + 1 as the control; the other classes have 26-44 held-out windows,
    fewer than the feature dimensions (66 kinetic, 32 geometric), so they are pooled.

    python benchmarks/eval_default_model.py [--model DIR] [--steps 50] [--seed 0] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from dpa_edge.data import WindowSet, embedded_windows
from dpa_edge.evaluation.classifier import accuracy, train_classifier
from dpa_edge.evaluation.metrics import extract_features, fid, to_feature_frame
from dpa_edge.generation.sampler import sample_classes
from dpa_edge.model.pretrained import DEFAULT_MODEL_DIR, PretrainedModel, load_pretrained
from dpa_edge.model.representation import FPS, features_to_positions
from dpa_edge.model.skeleton import forward_kinematics


def generate(model: PretrainedModel, counts: list[int], args: argparse.Namespace) -> dict[int, torch.Tensor]:
    """``counts[c]`` single-class samples of every class c, unnormalised features (n, T, F)."""
    generator = torch.Generator().manual_seed(args.seed)
    samples = {}
    for index, count in enumerate(counts):
        chunks = []
        for start in range(0, count, args.batch_size):
            ids = torch.full((min(args.batch_size, count - start),), index)
            chunks.append(sample_classes(model.model, ids, num_inference_steps=args.steps,
                                         guidance_scale=args.guidance_scale, generator=generator))
        samples[index] = model.normalizer.unnormalize(torch.cat(chunks))
        print(f"  sampled {count} x {model.classes[index]}", flush=True)
    return samples


def features_of(positions: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """AIST++ kinetic and geometric features of Z-up joint positions (N, T, J, 3) at the data's fps."""
    return extract_features(to_feature_frame(positions.double().numpy(), up="z"), "aist", fps=FPS)


def as_windows(samples: dict[int, torch.Tensor], counts: list[int], offset: int, classes) -> tuple:
    """The first ``counts[c]`` samples of class ``(c + offset) % C`` for every c, with their drawn labels."""
    num_classes = len(classes)
    parts = [samples[(c + offset) % num_classes][:n] for c, n in enumerate(counts)]
    labels = torch.cat([torch.full((n,), (c + offset) % num_classes) for c, n in enumerate(counts)])
    return torch.cat(parts), labels


def sample_recognition(classifier, features: torch.Tensor, labels: torch.Tensor, classes) -> dict:
    """Accuracy, balanced accuracy and per-class recall of the classifier on generated features."""
    predicted = classifier.predict_proba(features_to_positions(features)).argmax(dim=-1)
    hits = predicted == labels
    recall = {name: float(hits[labels == i].float().mean()) for i, name in enumerate(classes)}
    confusion = {name: {classes[j]: int(n) for j, n in enumerate(torch.bincount(predicted[labels == i],
                                                                                minlength=len(classes))) if n}
                 for i, name in enumerate(classes)}
    return {"accuracy": float(hits.float().mean()), "balanced_accuracy": sum(recall.values()) / len(recall),
            "recall": recall, "predicted_as": confusion}


def data_reference(train: WindowSet, counts: list[int], seed: int) -> torch.Tensor:
    """FK positions of ``counts[c]`` training windows of class c, drawn without replacement (seeded)."""
    generator = torch.Generator().manual_seed(seed)
    chosen = []
    for index, count in enumerate(counts):
        members = (train.labels == index).nonzero().flatten()
        chosen.append(members[torch.randperm(len(members), generator=generator)[:count]])
    index = torch.cat(chosen)
    return forward_kinematics(train.local_rotations[index], train.root_positions[index])


def held_out_windows(window: int, limit: int | None) -> WindowSet:
    """The embedded test windows, at most `limit` per class when given."""
    test = embedded_windows("test", window=window)
    if not limit:
        return test
    keep = torch.cat([(test.labels == c).nonzero().flatten()[:limit] for c in range(len(test.classes))])
    names = tuple(test.clip_names[i] for i in keep.tolist())
    return WindowSet(test.local_rotations[keep], test.root_positions[keep], test.labels[keep], test.classes, names)


def fid_table(test: WindowSet, rows: dict[str, torch.Tensor]) -> tuple[dict, dict]:
    """Pooled FID_k / FID_m of each set of positions against the held-out windows, and the feature widths."""
    test_k, test_m = features_of(forward_kinematics(test.local_rotations, test.root_positions))
    table = {}
    for name, positions in rows.items():
        kinetic, geometric = features_of(positions)
        table[name] = {"count": len(positions), "fid_k": fid(test_k, kinetic), "fid_m": fid(test_m, geometric)}
    return table, {"kinetic": int(test_k.shape[1]), "geometric": int(test_m.shape[1])}


def per_class_fids(test: WindowSet, samples: dict[int, torch.Tensor], counts: list[int], dims: int) -> dict:
    """For each class c with more held-out windows than kinetic dimensions: FIDs against its held-out windows
    of N_c samples of class c and, as the control, of N_c samples of class c + 1."""
    table = {}
    for c, count in enumerate(counts):
        if count <= dims:
            continue
        members = test.labels == c
        part = WindowSet(test.local_rotations[members], test.root_positions[members], test.labels[members],
                         test.classes, ())
        other = (c + 1) % len(counts)
        rows = {"same class": features_to_positions(samples[c][:count]),
                f"control ({test.classes[other]})": features_to_positions(samples[other][:count])}
        table[test.classes[c]] = fid_table(part, rows)[0]
    return table


def evaluate(args: argparse.Namespace) -> dict:
    started = time.perf_counter()
    model = load_pretrained(args.model)
    train, test = embedded_windows("train", window=model.config.window), held_out_windows(model.config.window,
                                                                                          args.limit)
    if tuple(test.classes) != model.classes:
        raise ValueError(f"the model's classes {list(model.classes)} are not the data's {list(test.classes)}")
    classes, num_classes = model.classes, len(model.classes)
    counts = [int((test.labels == c).sum()) for c in range(num_classes)]
    print(f"model {args.model}: {model.metadata.get('steps')} steps; held-out windows {dict(zip(classes, counts))}")
    print("training the classifier on the training windows ...", flush=True)
    classifier = train_classifier(train, seed=args.seed)
    needed = [max(counts[c], counts[(c - 1) % num_classes]) for c in range(num_classes)]
    print(f"sampling {sum(needed)} windows ({args.steps} DDIM steps, CFG {args.guidance_scale}) ...", flush=True)
    samples = generate(model, needed, args)
    matched, matched_labels = as_windows(samples, counts, 0, classes)
    control, _ = as_windows(samples, counts, 1, classes)
    rows = {"matched samples": features_to_positions(matched),
            "shuffled-class control": features_to_positions(control),
            "training windows (reference)": data_reference(train, counts, args.seed)}
    fids, dims = fid_table(test, rows)
    per_class = per_class_fids(test, samples, counts, dims["kinetic"])
    return {
        "model": args.model, "model_steps": model.metadata.get("steps"), "held_out_counts": dict(zip(classes, counts)),
        "classifier_on_held_out": accuracy(classifier, test),
        "classifier_on_samples": sample_recognition(classifier, matched, matched_labels, classes),
        "fid_vs_held_out": fids, "fid_per_class": per_class, "feature_dims": dims,
        "samples_finite": {name: bool(torch.isfinite(s).all()) for name, s in zip(classes, samples.values())},
        "sampling": {"steps": args.steps, "eta": 1.0, "guidance_scale": args.guidance_scale, "seed": args.seed},
        "wall_time_s": round(time.perf_counter() - started, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default=str(DEFAULT_MODEL_DIR))
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--guidance-scale", type=float, default=2.0)
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--limit", type=int, help="at most this many held-out windows per class (quick runs)")
    parser.add_argument("--json", help="write the results to this JSON file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    report = evaluate(args)
    print_report(report, tuple(report["held_out_counts"]))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")


def print_report(report: dict, classes) -> None:
    held, gen = report["classifier_on_held_out"], report["classifier_on_samples"]
    print("\n| class | held-out windows | recall on held-out data | recall on samples |\n|---|---|---|---|")
    for name in classes:
        count = report["held_out_counts"][name]
        print(f"| {name} | {count} | {held['recall'][name]:.3f} | {gen['recall'][name]:.3f} |")
    print(f"| **all (accuracy)** | {sum(report['held_out_counts'].values())} | {held['accuracy']:.3f} | "
          f"{gen['accuracy']:.3f} |")
    print(f"| **balanced accuracy** | | {held['balanced_accuracy']:.3f} | {gen['balanced_accuracy']:.3f} |")
    print("\nsamples predicted as: " + "; ".join(f"{k}: {v}" for k, v in gen["predicted_as"].items()))
    print("\n| set (vs all held-out windows) | windows | FID_k | FID_m |\n|---|---|---|---|")
    for name, row in report["fid_vs_held_out"].items():
        print(f"| {name} | {row['count']} | {row['fid_k']:.2f} | {row['fid_m']:.2f} |")
    for name, rows in report["fid_per_class"].items():
        for label, row in rows.items():
            print(f"| {name} only: {label} | {row['count']} | {row['fid_k']:.2f} | {row['fid_m']:.2f} |")
    print(f"\nfeature dims {report['feature_dims']}; samples finite: {all(report['samples_finite'].values())}; "
          f"wall time {report['wall_time_s']} s")


if __name__ == "__main__":
    main()
