"""A one-command GPU smoke test of training: a few optimizer steps of the paper model with mixed precision.

Writes small synthetic files in the public formats (AIST++ motion pickles, AMASS ``*_poses.npz``) into a temporary
folder, then runs ``dpa-motion train --config paper`` on them once per precision and process count, and records per
run: the device, the precision, the processes, the steps, the seconds per step (after the first ``--warmup`` steps,
so start-up, CUDA's first kernels and the optimizer's state allocation are left out), the peak GPU memory per
process (``torch.cuda.max_memory_allocated``) or on a CPU the peak resident memory per process, whether every loss
was finite, and the sizes of the checkpoint (``training_state.pt``) and of the exported ``model/``. The records go
to a JSON file (default ``benchmarks/results/gpu_smoke.json``) and are printed as a table.

    python benchmarks/gpu_smoke.py                      # a GPU: bf16 and fp16, 1 and 2 processes, 20 steps of 512
    python benchmarks/gpu_smoke.py --cpu                # a CPU (also automatic without CUDA): bf16, 3 steps of 4
    python benchmarks/gpu_smoke.py --cpu --tiny --steps 2 --processes 1 --threads 1   # the test's seconds-long run
    python benchmarks/gpu_smoke.py -- --num-layers 4    # options after -- go to every `dpa-motion train`

Processes: one process runs the worker directly; two run under ``accelerate launch --multi_gpu`` on two GPUs, or
under ``torchrun --standalone`` (gloo) on a CPU. With one GPU the two-process run is skipped with a note (NCCL
gives every process its own GPU), and so is a process count that does not divide the batch.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import resource
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve()
DEFAULT_OUT = HERE.parent / "results" / "gpu_smoke.json"
WINDOW, STRIDE = 150, 15  # the paper preset's window and stride (frames at 30 fps)
GENRES = ("gBR", "gPO")  # AIST++ genre codes: break, pop; AMASS adds the class everyday
SEQUENCES_PER_CLASS = 4  # the 80 / 20 split by sequence keeps 3 for training, 1 held out
TINY = ["--num-layers", "1", "--latent-dim", "32", "--num-heads", "2", "--ff-size", "64"]
WORKER_FLAG = "--worker"
MB = 1e6


# ------------------------------------------------------------------------------------------------ synthetic data


def clip_seconds(batch_size: int) -> float:
    """Seconds per synthetic sequence so that the training split holds at least one full batch of windows."""
    train_sequences = (len(GENRES) + 1) * (SEQUENCES_PER_CLASS - 1)
    windows = math.ceil(batch_size / train_sequences) + 1
    return (WINDOW + STRIDE * (windows - 1)) / 30.0 + 0.2  # a margin for the resampling to 30 fps


def _swinging(frames: int, fps: float, up: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Axis-angle poses of 24 joints each swinging at its own rate and phase; a root walking along x."""
    t = np.arange(frames)[:, None] / fps
    poses = 0.3 * np.sin(2 * np.pi * rng.uniform(0.2, 1.2, 72) * t + rng.uniform(0, 2 * np.pi, 72))
    trans = np.zeros((frames, 3))
    trans[:, 0] = 0.5 * t[:, 0]
    trans[:, up] = 0.9 + 0.05 * np.sin(2 * np.pi * t[:, 0])
    return poses, trans


def write_synthetic_data(root: Path, seconds: float, seed: int = 0) -> tuple[Path, Path]:
    """AIST++ pickles (60 fps, Y-up, scaled translation) of two genres and AMASS SMPL-H takes (120 fps, Z-up).

    Returns the AIST++ motions folder and the AMASS folder (each take beside its subject's ``shape.npz``).
    """
    rng = np.random.default_rng(seed)
    aist, amass = root / "aist" / "motions", root / "amass"
    aist.mkdir(parents=True, exist_ok=True)
    for code in GENRES:
        for k in range(1, SEQUENCES_PER_CLASS + 1):
            poses, trans = _swinging(round(seconds * 60), 60, up=1, rng=rng)
            scale = 90.0
            record = {"smpl_poses": poses, "smpl_trans": trans * scale, "smpl_scaling": np.array([scale]),
                      "smpl_loss": 0.0}  # fmt: skip
            (aist / f"{code}_sBM_cAll_d0{k}_m{code[1:]}{k}_ch0{k}.pkl").write_bytes(pickle.dumps(record, protocol=4))
    for k in range(1, SEQUENCES_PER_CLASS + 1):
        subject = amass / "SMOKE" / f"s{k}"
        subject.mkdir(parents=True, exist_ok=True)
        poses, trans = _swinging(round(seconds * 120), 120, up=2, rng=rng)
        smplh = np.concatenate([poses[:, :66], np.zeros((len(poses), 156 - 66))], axis=1)
        np.savez(subject / f"s{k}_take_poses.npz", poses=smplh, trans=trans, mocap_framerate=np.array(120.0),
                 betas=np.zeros(16), gender=np.array("neutral"))  # fmt: skip
        np.savez(subject / "shape.npz", betas=np.zeros(16), gender=np.array("neutral"))
    return aist, amass


# ------------------------------------------------------------------------------------------------ the worker


def worker(record_prefix: str, train_argv: list[str]) -> int:
    """Run one process of ``dpa-motion train`` and write its peak memory to ``<record_prefix>.rank<R>.json``."""
    import torch

    from dpa_edge.training.command import main as train_main

    code = 1
    try:
        code = train_main(train_argv)
    finally:
        rank = int(os.environ.get("RANK", "0"))
        record: dict[str, Any] = {"rank": rank, "exit_code": code,
                                  "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}
        if torch.cuda.is_available():
            devices = range(torch.cuda.device_count())  # this process's allocations: on its own device only
            record["device"] = torch.cuda.get_device_name(torch.cuda.current_device())
            record["peak_gpu_bytes"] = max(torch.cuda.max_memory_allocated(d) for d in devices)
            record["peak_gpu_reserved_bytes"] = max(torch.cuda.max_memory_reserved(d) for d in devices)
        else:
            record["device"] = "cpu"
        Path(f"{record_prefix}.rank{rank}.json").write_text(json.dumps(record) + "\n")
    return code


# ------------------------------------------------------------------------------------------------ the runs


@dataclass
class RunRecord:
    """The figures of one training run (or why it was skipped or failed)."""

    precision: str
    processes: int
    status: str = "skipped"  # ok, failed, skipped
    note: str = ""
    device: str = ""
    launcher: str = ""
    steps: int = 0
    batch_size: int = 0
    train_windows: int = 0
    parameters: int = 0
    seconds_per_step: float | None = None
    timed_steps: int = 0
    first_steps_s: float | None = None
    startup_s: float | None = None
    wall_s: float | None = None
    peak_gpu_mb: float | None = None
    peak_gpu_reserved_mb: float | None = None
    peak_rss_mb: float | None = None
    loss_finite: bool | None = None
    first_loss: float | None = None
    last_loss: float | None = None
    checkpoint_bytes: int | None = None
    model_bytes: int | None = None
    exit_code: int | None = None
    command: list[str] = field(default_factory=list)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def launch_command(processes: int, precision: str, gpus: int, worker_argv: list[str]) -> tuple[list[str], str]:
    """The command of one run and the name of its launcher."""
    script = [str(HERE), *worker_argv]
    if processes == 1:
        return [sys.executable, *script], "python"
    if gpus:
        return [sys.executable, "-m", "accelerate.commands.launch", "--multi_gpu", "--num_machines", "1",
                "--num_processes", str(processes), "--mixed_precision", precision, "--dynamo_backend", "no",
                "--main_process_port", str(_free_port()), *script], "accelerate launch"  # fmt: skip
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(processes),
            *script], "torchrun"  # fmt: skip


def _folder_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def _parameters(model_dir: Path) -> int:
    from safetensors import safe_open

    total = 0
    for weights in model_dir.glob("*.safetensors"):
        if "normalizer" in weights.name:
            continue
        with safe_open(str(weights), framework="np") as handle:
            total += sum(math.prod(handle.get_slice(key).get_shape()) for key in handle.keys())
    return total


def collect(record: RunRecord, out: Path, prefix: Path, warmup: int) -> None:
    """Fill `record` from the run folder's training log and model, and the processes' memory records."""
    ranks = [json.loads(p.read_text()) for p in sorted(prefix.parent.glob(f"{prefix.name}.rank*.json"))]
    if ranks:
        record.device = next((r["device"] for r in ranks if r["rank"] == 0), ranks[0]["device"])
        record.peak_rss_mb = round(max(r["peak_rss_bytes"] for r in ranks) / MB, 1)
        if "peak_gpu_bytes" in ranks[0]:
            record.peak_gpu_mb = round(max(r["peak_gpu_bytes"] for r in ranks) / MB, 1)
            record.peak_gpu_reserved_mb = round(max(r["peak_gpu_reserved_bytes"] for r in ranks) / MB, 1)
    log_path = out / "train_log.json"
    if not log_path.is_file():
        return
    log = json.loads(log_path.read_text())
    history = log["history"]
    record.steps, record.train_windows = log["steps"], log["train_windows_augmented"]
    if history:
        totals = [h["total"] for h in history]
        record.first_loss, record.last_loss = round(totals[0], 5), round(totals[-1], 5)
        record.loss_finite = record.exit_code == 0 and all(math.isfinite(v) for v in totals)
        elapsed = {h["step"]: h["elapsed_s"] for h in history}
        first = min(warmup, record.steps - 1)  # at least one step timed
        start = elapsed.get(first, 0.0)
        record.first_steps_s = round(start, 3)
        record.timed_steps = record.steps - first
        record.seconds_per_step = round((elapsed[record.steps] - start) / record.timed_steps, 4)
        if first < warmup:
            record.note = (record.note + "; " if record.note else "") + "s/step includes the first step"
    if record.wall_s is not None:
        record.startup_s = round(record.wall_s - log["wall_time_s"], 1)  # everything but the steps themselves
    checkpoint = out / "training_state.pt"
    record.checkpoint_bytes = checkpoint.stat().st_size if checkpoint.is_file() else None
    if (out / "model").is_dir():
        record.model_bytes = _folder_bytes(out / "model")
        record.parameters = _parameters(out / "model")


def run_one(record: RunRecord, train_args: list[str], work: Path, gpus: int, env: dict[str, str], warmup: int,
            timeout: float) -> None:
    """Train once as `record` says (precision, processes) and fill in its figures."""
    name = f"{record.precision}_{record.processes}p"
    out, prefix = work / "runs" / name, work / "records" / name
    prefix.parent.mkdir(parents=True, exist_ok=True)
    argv = [*train_args, "--mixed-precision", record.precision, "--out", str(out)]
    command, record.launcher = launch_command(record.processes, record.precision, gpus,
                                              [WORKER_FLAG, str(prefix), *argv])  # fmt: skip
    record.command = command
    started = time.monotonic()
    try:
        done = subprocess.run(command, env=env, timeout=timeout)
        record.exit_code = done.returncode
    except subprocess.TimeoutExpired:
        record.exit_code, record.note = -1, f"stopped after {timeout:g} s (--run-timeout)"
    record.wall_s = round(time.monotonic() - started, 1)
    collect(record, out, prefix, warmup)
    record.status = "ok" if record.exit_code == 0 and record.loss_finite else "failed"


# ------------------------------------------------------------------------------------------------ the report


COLUMNS = (("precision", "precision"), ("processes", "procs"), ("status", "status"), ("steps", "steps"),
           ("batch_size", "batch"), ("seconds_per_step", "s/step"), ("first_steps_s", "warm-up s"),
           ("startup_s", "start-up s"), ("memory", "peak MB/proc"), ("loss_finite", "finite"),
           ("last_loss", "last loss"), ("checkpoint_bytes", "ckpt MB"), ("model_bytes", "model MB"))  # fmt: skip


def _placeholder(text: str, work: Path) -> str:
    """`text` with the (temporary) work folder written as ``<work>``."""
    return text.replace(str(work), "<work>")


def table(records: list[RunRecord]) -> str:
    """The records as a fixed-width text table, the notes below it."""
    def cell(record: RunRecord, key: str) -> str:
        if key == "memory":
            value = record.peak_gpu_mb if record.peak_gpu_mb is not None else record.peak_rss_mb
            kind = "GPU" if record.peak_gpu_mb is not None else "RSS"
            return "-" if value is None else f"{value:.0f} {kind}"
        value = getattr(record, key)
        if key.endswith("_bytes") and value is not None:
            return f"{value / MB:.1f}"
        if value is None or (key in ("steps", "batch_size") and record.status == "skipped"):
            return "-"
        if isinstance(value, bool):
            return "yes" if value else "NO"
        return f"{value:g}" if isinstance(value, float) else str(value)

    rows = [[title for _, title in COLUMNS]] + [[cell(r, key) for key, _ in COLUMNS] for r in records]
    widths = [max(len(row[i]) for row in rows) for i in range(len(COLUMNS))]
    lines = ["  ".join(text.rjust(width) for text, width in zip(row, widths)) for row in rows]
    notes = [f"- {r.precision}, {r.processes} process(es): {r.note}" for r in records if r.note]
    return "\n".join(lines + notes)


# ------------------------------------------------------------------------------------------------ main


def build_parser() -> argparse.ArgumentParser:
    """The smoke test's options (everything after ``--`` goes to ``dpa-motion train``)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     usage="%(prog)s [options] [-- dpa-motion train options]")  # fmt: skip
    parser.add_argument("--cpu", action="store_true", help="run on the CPU even where CUDA is available "
                                                           "(automatic without CUDA)")  # fmt: skip
    parser.add_argument("--precision", nargs="+", choices=("no", "fp16", "bf16"),
                        help="mixed precision of the runs (default: bf16 and fp16 on a GPU, fp16 only where it has "
                             "no bf16; bf16 on a CPU)")  # fmt: skip
    parser.add_argument("--processes", nargs="+", type=int, default=[1, 2], help="process counts (default: 1 2)")
    parser.add_argument("--steps", type=int, help="optimizer steps per run (default: 20 on a GPU, 3 on a CPU)")
    parser.add_argument("--batch-size", type=int, help="windows per step over all processes (default: the paper's "
                                                        "512 on a GPU, 4 on a CPU)")  # fmt: skip
    parser.add_argument("--warmup", type=int, default=1, help="first steps left out of s/step (default: 1)")
    parser.add_argument("--tiny", action="store_true", help="a 1-layer, 32-wide paper-layout model instead of the "
                                                            "paper's 8 x 512 (seconds on a CPU)")  # fmt: skip
    parser.add_argument("--threads", type=int, help="torch CPU threads of each process")
    parser.add_argument("--run-timeout", type=float, default=300.0, help="seconds before a run is stopped "
                                                                         "(default: 300)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the JSON file (default: %(default)s)")
    parser.add_argument("--keep", type=Path, help="keep the data and run folders here (default: a temporary "
                                                  "folder, removed afterwards)")  # fmt: skip
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the smoke test; 0 when every run that was not skipped trained with finite losses."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == [WORKER_FLAG]:
        if len(argv) < 2:
            raise SystemExit(f"usage: {HERE.name} {WORKER_FLAG} RECORD_PREFIX [dpa-motion train options]")
        return worker(argv[1], argv[2:])
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    args = build_parser().parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    for name in ("steps", "batch_size", "threads"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if any(p < 1 for p in args.processes):
        raise SystemExit(f"--processes must be >= 1, got {args.processes}")

    import torch

    env = dict(os.environ)
    use_gpu = not args.cpu and torch.cuda.is_available()
    if args.cpu:
        env["CUDA_VISIBLE_DEVICES"] = ""  # the children must not see a GPU either
    gpus = torch.cuda.device_count() if use_gpu else 0
    device = torch.cuda.get_device_name(0) if use_gpu else "cpu"
    if args.precision:
        precisions = list(dict.fromkeys(args.precision))
    elif use_gpu:
        precisions = ["bf16", "fp16"] if torch.cuda.is_bf16_supported() else ["fp16"]
    else:
        precisions = ["bf16"]
    steps = args.steps or (20 if use_gpu else 3)
    batch = args.batch_size or (512 if use_gpu else 4)
    if args.warmup < 0:
        raise SystemExit(f"--warmup must be >= 0, got {args.warmup}")
    print(f"gpu smoke test: {device}{f' x {gpus}' if gpus > 1 else ''}; precisions {' '.join(precisions)}; "
          f"processes {' '.join(map(str, args.processes))}; {steps} steps of {batch} windows; "
          f"{'tiny' if args.tiny else 'paper'} model", flush=True)  # fmt: skip

    work = args.keep.resolve() if args.keep else Path(tempfile.mkdtemp(prefix="dpa_gpu_smoke_"))
    if args.keep and (work / "runs").exists():
        raise SystemExit(f"{work / 'runs'} exists: remove it or choose another --keep folder")
    records: list[RunRecord] = []
    try:
        seconds = clip_seconds(batch)
        written = time.monotonic()
        aist, amass = write_synthetic_data(work / "data", seconds)
        print(f"synthetic data: {SEQUENCES_PER_CLASS} sequences of {seconds:.1f} s per class ({', '.join(GENRES)}, "
              f"AMASS) in {work / 'data'} ({time.monotonic() - written:.1f} s)", flush=True)  # fmt: skip
        train_args = ["--config", "paper", "--aist-dir", str(aist), "--amass-dir", str(amass), "--steps", str(steps),
                      "--batch-size", str(batch), "--log-every", "1", "--checkpoint-every", str(steps),
                      *(TINY if args.tiny else []), *(["--threads", str(args.threads)] if args.threads else []),
                      *extra]  # fmt: skip
        plan = [RunRecord(precision, processes) for processes in args.processes for precision in precisions]
        for index, record in enumerate(plan, 1):
            record.device, record.batch_size, record.steps = device, batch, steps
            if use_gpu and record.processes > gpus:
                record.note = (f"skipped: {record.processes} processes need {record.processes} GPUs, this machine "
                               f"has {gpus} (NCCL gives each process a GPU of its own)")  # fmt: skip
            elif batch % record.processes:
                record.note = f"skipped: the batch of {batch} does not divide into {record.processes} processes"
            elif record.precision == "fp16" and not use_gpu:
                record.note = "skipped: fp16 needs a GPU"
            else:
                print(f"\n== run {index}/{len(plan)}: {record.precision}, {record.processes} process(es) ==",
                      flush=True)  # fmt: skip
                run_one(record, train_args, work, gpus, env, args.warmup, args.run_timeout)
                print(f"== {record.status}: {record.seconds_per_step} s/step, {record.wall_s} s in all ==", flush=True)
            records.append(record)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)

    report = {
        "command": "python benchmarks/gpu_smoke.py " + " ".join(argv),
        "created": time.strftime("%Y-%m-%d %H:%M:%S"),
        "device": device, "gpus": gpus, "torch": torch.__version__, "cuda": torch.version.cuda,
        "model": "tiny (paper preset, 1 x 32)" if args.tiny else "paper preset (8 layers x 512)",
        "steps": steps, "batch_size": batch, "warmup_steps_excluded": args.warmup,
        "train_options": [_placeholder(a, work) for a in train_args],
        "notes": ["seconds_per_step: the mean over the steps after the warm-up ones, from the training log's "
                  "per-step times (each ends with a synchronising read of the loss)",
                  "peak_gpu_mb: torch.cuda.max_memory_allocated of the busiest process; peak_rss_mb: the largest "
                  "process's peak resident memory", "startup_s: the run's wall time less its steps (imports, data, "
                  "model, checkpoint and export)"],  # fmt: skip
        "runs": [{**asdict(r), "command": [_placeholder(a, work) for a in r.command]} for r in records],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"\n{device}{f' x {gpus}' if gpus > 1 else ''}, {report['model']}, {steps} steps of {batch} windows")
    print(table(records))
    print(f"\nwritten: {args.out}")
    return 0 if all(r.status in ("ok", "skipped") for r in records) and any(r.status == "ok" for r in records) else 1


if __name__ == "__main__":
    sys.exit(main())
