"""Traj-LLM speed and memory: inference latency and training throughput on synthetic batches.

    python benchmarks/model.py            # all cases, table + benchmarks/results/model.json
    python benchmarks/model.py --quick    # fewer repetitions
    python benchmarks/model.py --compile  # and torch.compile against eager (tiny)

Cases (each runs in its own subprocess so that its peak RSS is its own):

- ``infer-paper-<device>``: the ``paper`` preset (hidden 128, 12-layer GPT-2 small
  architecture, LoRA 64, 3 Mamba layers), eval mode, a batch of 12 samples, median
  latency of one forward pass. GPT-2 weights are not on this machine, so the backbone
  is ``random-gpt2`` (the GPT-2 small architecture with random weights: latency does not
  depend on weight values). All three lane-scan modes are timed (``concat`` is the
  default). Paper reference: 98 ms per
  batch of 12 on one RTX 4090 (PGP 215 ms, LAformer 115 ms).
- ``train-<preset>-<device>``: forward + backward + AdamW step for ``tiny`` and ``small``
  at their preset batch size (CPU; CUDA too when present); training samples per second,
  the w/o-LLM variant's on the same batch in the same process as the reference, and the
  process' peak RSS (``resource.getrusage``: torch's allocator is invisible to tracemalloc).
- ``compile-<preset>-<device>`` (``--compile``, or ``--case compile:<preset>:<device>
  [:<dynamic>]``): the training step and the inference forward compiled (``torch.compile``
  with the settings ``--compile`` trains with, ``trajbench.harness.experiment.runtime.
  COMPILE_SETTINGS``; ``<dynamic>`` ``true`` | ``false`` | ``auto`` overrides its
  ``dynamic``) against eager on one model's weights in one process, interleaved; the
  one-off compile time (first training step, first inference pass) separately, then a
  batch of other agent / lane counts (does it recompile?), the steady-state ratio, the
  graphs compiled and the graph breaks, and how far the compiled outputs are from eager.
- ``--profile``: one ``tiny`` and one ``small`` CPU step broken down (encoder, LLM
  interaction, lane scans, decoder, loss, backward, optimizer; top operators) into
  ``results/model-profile.json`` and ``.md``.

- ``--case paths:<preset>:cpu``: the fast training paths (the target-row backbone forward,
  the trimmed sequential lane scan) against their references (the full-sequence HF
  forward, mambapy's parallel scan of every lane slot), interleaved on one model in one
  process (CPU time per training step).
- ``--compare-with TREE``: the training-speed goal. CPU time per ``tiny`` training
  step of this tree and of another checkout (e.g. a worktree of 5cdb454, "today's code"
  when the issue was filed), in alternating subprocesses, one torch thread, into
  ``results/model-step-speedup.json``. The step case (``--case step:<preset>:cpu:<optimizer>``)
  imports only ``trajllm`` and ``trajbench.data``, so it runs on either tree.

Synthetic batches are built directly as :class:`trajbench.data.Batch` tensors with a
realistic fill (N agents, L lane segments of P points, a few padded).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch

from trajbench.data import Batch

RESULTS = Path(__file__).resolve().parent / "results" / "model.json"
PROFILE = Path(__file__).resolve().parent / "results" / "model-profile.json"
STEP_SPEEDUP = Path(__file__).resolve().parent / "results" / "model-step-speedup.json"
LOAD_AT_IMPORT = os.getloadavg()
PAPER_MS_PER_BATCH_OF_12 = 98.0

# the batch each preset's cases are timed at (the figures in benchmarks/README.md use it)
BENCH_BATCH = {"tiny": 8, "small": 32, "paper": 132}


def _case_header(
    kind: str, preset_name: str, device: str, lane_scan: str, batch: int, agents: int, lanes: int
) -> dict[str, Any]:
    """The fields every timed case's JSON starts with: what was timed, on which batch shape."""
    return {
        "kind": kind,
        "preset": preset_name,
        "device": device,
        "lane_scan": lane_scan,
        "batch": batch,
        "agents": agents,
        "lanes": lanes,
    }


def synthetic_batch(
    b: int, agents: int, lanes: int, points: int = 10, seed: int = 0, device: str = "cpu"
) -> Batch:
    """Random scenes in the target frame; about 1/4 of agent and lane slots padded."""
    g = torch.Generator().manual_seed(seed)
    history = torch.randn(b, agents, 5, 2, generator=g).cumsum(2) * 2
    history_mask = torch.ones(b, agents, 5, dtype=torch.bool)
    pad_agents = torch.rand(b, agents, generator=g) < 0.25
    pad_agents[:, 0] = False
    history_mask &= ~pad_agents[..., None]
    lane_points = torch.randn(b, lanes, points, 2, generator=g).cumsum(2) * 3
    lane_point_mask = torch.ones(b, lanes, points, dtype=torch.bool)
    lane_point_mask[:, (3 * lanes) // 4 :] = False
    lane_label = torch.randint(0, max(1, (3 * lanes) // 4), (b, 12), generator=g)
    batch = Batch(
        agent_history=history * history_mask[..., None],
        agent_history_mask=history_mask,
        agent_mask=history_mask.any(-1),
        agent_type=torch.zeros(b, agents, dtype=torch.long),
        lane_points=lane_points * lane_point_mask[..., None],
        lane_point_mask=lane_point_mask,
        lane_mask=lane_point_mask.any(-1),
        lane_is_connector=(torch.rand(b, lanes, generator=g) < 0.2).float(),
        lane_has_predecessor=(torch.rand(b, lanes, generator=g) < 0.7).float(),
        future=torch.randn(b, 12, 2, generator=g).cumsum(1) * 2,
        future_mask=torch.ones(b, 12, dtype=torch.bool),
        lane_label=lane_label,
        origin=torch.zeros(b, 2, dtype=torch.float64),
        rotation=torch.zeros(b, dtype=torch.float64),
        sample_id=[f"synthetic-{i}" for i in range(b)],
        location=["synthetic"] * b,
    )
    return batch.to(device)


def training_optimiser(model: torch.nn.Module, foreach: bool = True) -> torch.optim.Optimizer:
    """AdamW(lr 1e-3, weight decay 0.01) on the trainable parameters; ``foreach`` as the
    training loop (``trajbench.harness.experiment.loop``). ``foreach=False``
    is the plain AdamW (a Python loop over the parameter tensors; the
    parameters it produces are bit-identical)."""
    trainable = [p for p in model.parameters() if p.requires_grad]
    return torch.optim.AdamW(trainable, lr=1e-3, weight_decay=0.01, foreach=foreach)


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def _forward_times(model: torch.nn.Module, batch: Any, repeats: int, device: str) -> list[float]:
    """Seconds per forward pass, after two warm-up passes."""
    times = []
    with torch.no_grad():
        for i in range(repeats + 2):
            _sync(device)
            start = time.perf_counter()
            model(batch)
            _sync(device)
            if i >= 2:
                times.append(time.perf_counter() - start)
    return times


def run_inference(preset_name: str, device: str, lane_scan: str, repeats: int) -> dict[str, Any]:
    """Latency of the full model and, as the same-run reference, of its w/o-LLM variant
    on the same batch in the same process: their ratio is the backbone's share, which
    carries over between machines better than the absolute time."""
    from trajllm import backbone_label, build_model, count_trainable_parameters, preset

    config = preset(preset_name, backbone="random-gpt2", lane_scan=lane_scan)
    model = build_model(config).to(device).eval()
    batch = synthetic_batch(12, agents=16, lanes=128, device=device)
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    times = _forward_times(model, batch, repeats, device)
    reference = (
        build_model(
            preset(preset_name, backbone="random-gpt2", lane_scan=lane_scan, variant="no_llm")
        )
        .to(device)
        .eval()
    )
    reference_times = _forward_times(reference, batch, repeats, device)
    result: dict[str, Any] = {
        **_case_header("inference", preset_name, device, lane_scan, 12, 16, 128),
        "backbone": backbone_label(config),
        "trainable_params": count_trainable_parameters(model),
        "ms_per_batch_median": 1000 * statistics.median(times),
        "ms_per_batch_min": 1000 * min(times),
        "repeats": len(times),
        "reference": "the same preset's no_llm variant, same batch, same process",
        "reference_ms_per_batch_median": 1000 * statistics.median(reference_times),
        "ratio_to_reference": statistics.median(times) / statistics.median(reference_times),
        "ratio_to_paper_98ms": statistics.median(times) * 1000 / PAPER_MS_PER_BATCH_OF_12,
    }
    if device == "cuda":
        result["cuda_peak_mb"] = torch.cuda.max_memory_allocated() / 2**20
        result["gpu"] = torch.cuda.get_device_name()
    return result


def _train_times(
    model: torch.nn.Module, batch: Batch, steps: int, device: str
) -> tuple[list[float], list[float]]:
    """Wall seconds and process CPU seconds (``time.process_time``: all threads, user +
    system) per training step (zero_grad, loss, backward, AdamW step) after one warm-up.

    On a loaded machine the CPU time is the figure to compare: it counts the work done,
    not the time spent waiting for a core."""
    optimiser = training_optimiser(model)
    times, cpu_times = [], []
    for i in range(steps + 1):
        _sync(device)
        start, cpu_start = time.perf_counter(), time.process_time()
        optimiser.zero_grad(set_to_none=True)
        model.loss(batch)["total"].backward()  # type: ignore[operator]
        optimiser.step()
        _sync(device)
        if i >= 1:  # one warm-up step
            times.append(time.perf_counter() - start)
            cpu_times.append(time.process_time() - cpu_start)
    return times, cpu_times


def run_training(preset_name: str, steps: int, device: str = "cpu") -> dict[str, Any]:
    """Training samples/s of a preset at its batch size, and of its w/o-LLM variant on the
    same batch in the same process (the reference); wall and process-CPU time per step."""
    from trajllm import backbone_label, build_model, count_trainable_parameters, preset

    config = preset(preset_name)
    torch.manual_seed(0)
    model = build_model(config).to(device).train()
    lanes = 32 if preset_name == "tiny" else 64
    batch = synthetic_batch(BENCH_BATCH[preset_name], agents=12, lanes=lanes, device=device)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    times, cpu_times = _train_times(model, batch, steps, device)
    step_s, cpu_s = statistics.median(times), statistics.median(cpu_times)
    peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    reference = build_model(preset(preset_name, variant="no_llm")).to(device).train()
    reference_times, reference_cpu_times = _train_times(reference, batch, steps, device)
    reference_s = statistics.median(reference_times)
    reference_cpu_s = statistics.median(reference_cpu_times)
    return {
        **_case_header(
            "training", preset_name, device, config.lane_scan, BENCH_BATCH[preset_name], 12, lanes
        ),
        "backbone": backbone_label(config),
        "trainable_params": count_trainable_parameters(model),
        "s_per_step_median": step_s,
        "samples_per_s": BENCH_BATCH[preset_name] / step_s,
        "cpu_s_per_step_median": cpu_s,
        "samples_per_cpu_s": BENCH_BATCH[preset_name] / cpu_s,
        "steps": len(times),
        "reference": "the same preset's no_llm variant, same batch, same process",
        "reference_samples_per_s": BENCH_BATCH[preset_name] / reference_s,
        "reference_cpu_s_per_step_median": reference_cpu_s,
        "ratio_to_reference": step_s / reference_s,
        "cpu_ratio_to_reference": cpu_s / reference_cpu_s,
        "peak_rss_mb": peak_rss,
        "rss_after_build_mb": rss_before,
        "load_average_at_end": os.getloadavg(),
    }


def run_path_comparison(preset_name: str, steps: int) -> dict[str, Any]:
    """CPU time per training step of the fast paths against their references, on one
    model and batch in one process, interleaved step by step so that all see the same
    load: ``reference_paths`` (the Hugging Face forward on every token and mambapy's
    parallel scan of every lane slot), ``reference_lane_scan`` (only the lane scan's
    reference), ``fast_paths`` (target-row backbone forward, trimmed sequential lane
    scan); and the w/o-LLM variant's step in the same process."""
    from trajllm import build_model, preset

    config = preset(preset_name)
    torch.manual_seed(0)
    model = build_model(config).train()
    assert model.interaction is not None and model.lane is not None
    lanes = 32 if preset_name == "tiny" else 64
    batch = synthetic_batch(BENCH_BATCH[preset_name], agents=12, lanes=lanes)
    optimiser = training_optimiser(model)
    names = ("reference_paths", "reference_lane_scan", "fast_paths")
    cpu: dict[str, list[float]] = {name: [] for name in names}
    for i in range(steps + 1):
        for name in cpu:
            model.interaction.use_reference_path = name == "reference_paths"
            model.lane.set_reference_path(name != "fast_paths")
            start = time.process_time()
            optimiser.zero_grad(set_to_none=True)
            model.loss(batch)["total"].backward()
            optimiser.step()
            if i >= 1:
                cpu[name].append(time.process_time() - start)
    reference = build_model(preset(preset_name, variant="no_llm")).train()
    _, no_llm = _train_times(reference, batch, steps, "cpu")
    medians = {k: statistics.median(v) for k, v in cpu.items()}
    no_llm_s = statistics.median(no_llm)
    return {
        "kind": "path-comparison",
        "preset": preset_name,
        "batch": BENCH_BATCH[preset_name],
        "agents": 12,
        "lanes": lanes,
        "steps": steps,
        "cpu_s_per_step_median": medians,
        "speedup_fast_paths": medians["reference_paths"] / medians["fast_paths"],
        "speedup_lane_scan": medians["reference_lane_scan"] / medians["fast_paths"],
        "no_llm_cpu_s_per_step_median": no_llm_s,
        "cpu_ratio_to_no_llm": {k: v / no_llm_s for k, v in medians.items()},
        "load_average_at_end": os.getloadavg(),
    }


def profile_step(preset_name: str, steps: int, foreach: bool = True) -> dict[str, Any]:
    """Where one CPU training step of a preset spends its time.

    Phases, timed in process CPU time (``time.process_time``; the machine may be loaded,
    and CPU time counts work, not waiting) with forward pre/post hooks on the model's
    top-level modules (encoder, interaction = LLM backbone with its projections and LoRA,
    lane = the Mamba lane scans, decoder), then the loss on the forward's output,
    ``backward()`` and the AdamW step; medians over ``steps`` steps after one warm-up.
    Also the top operators by self CPU time from ``torch.profiler`` over one more step
    (forward and backward; the profiler's times are per-thread wall time, so under load
    they include preemption: read their shares, not their milliseconds).
    """
    from torch.profiler import ProfilerActivity, profile

    from trajllm import build_model, preset

    config = preset(preset_name)
    torch.manual_seed(0)
    model = build_model(config).train()
    lanes = 32 if preset_name == "tiny" else 64
    batch = synthetic_batch(BENCH_BATCH[preset_name], agents=12, lanes=lanes)
    optimiser = training_optimiser(model, foreach=foreach)
    starts: dict[str, float] = {}
    spent: dict[str, float] = {}

    def pre(name: str) -> Any:
        def hook(_module: Any, _inputs: Any) -> None:
            starts[name] = time.process_time()

        return hook

    def post(name: str) -> Any:
        def hook(_module: Any, _inputs: Any, _output: Any) -> None:
            spent[name] = spent.get(name, 0.0) + time.process_time() - starts[name]

        return hook

    for name, module in model.named_children():
        module.register_forward_pre_hook(pre(name))
        module.register_forward_hook(post(name))
    phases: dict[str, list[float]] = {}
    for i in range(steps + 1):
        spent.clear()
        t0 = time.process_time()
        optimiser.zero_grad(set_to_none=True)
        output = model(batch)
        t1 = time.process_time()
        total = model.loss(batch, output)["total"]
        t2 = time.process_time()
        total.backward()
        t3 = time.process_time()
        optimiser.step()
        t4 = time.process_time()
        if i == 0:
            continue
        row = {f"forward.{k}": v for k, v in spent.items()}
        row["forward.other"] = (t1 - t0) - sum(spent.values())
        row.update({"loss": t2 - t1, "backward": t3 - t2, "optimizer": t4 - t3, "step": t4 - t0})
        for k, v in row.items():
            phases.setdefault(k, []).append(v)
    median = {k: statistics.median(v) for k, v in phases.items()}
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        optimiser.zero_grad(set_to_none=True)
        model.loss(batch)["total"].backward()
        optimiser.step()
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    operator_total_us = sum(e.self_cpu_time_total for e in events)
    return {
        "preset": preset_name,
        "batch": BENCH_BATCH[preset_name],
        "agents": 12,
        "lanes": lanes,
        "lane_scan": config.lane_scan,
        "steps": steps,
        "phases_ms": {k: 1000 * v for k, v in median.items()},
        "phases_share_of_step": {k: v / median["step"] for k, v in median.items() if k != "step"},
        "operator_calls_per_step": int(sum(e.count for e in events)),
        "top_operators": [
            {
                "name": e.key,
                "calls": int(e.count),
                "self_cpu_ms": e.self_cpu_time_total / 1000,
                "share": e.self_cpu_time_total / max(operator_total_us, 1),
            }
            for e in events[:15]
        ],
    }


def _dynamic(text: str | None) -> bool | None:
    """``--case compile:...:<dynamic>``: ``true`` | ``false`` | ``auto`` (torch's
    automatic dynamic shapes: static first, dynamic after a size changed) -> torch.compile's
    ``dynamic``; None: the training loop's setting."""
    from trajbench.harness.experiment.runtime import COMPILE_SETTINGS

    choices: dict[str, bool | None] = {"true": True, "false": False, "auto": None}
    if text is None:
        value: bool | None = COMPILE_SETTINGS["dynamic"]
        return value
    if text not in choices:
        raise SystemExit(f"dynamic must be one of {sorted(choices)}, got {text!r}")
    return choices[text]


def run_compile(preset_name: str, device: str, steps: int, dynamic: bool | None) -> dict[str, Any]:
    """torch.compile against eager: one model's weights, one process, interleaved.

    Two models are built from the same seed (same weights); one is compiled in place as
    ``--compile`` does (``nn.Module.compile`` with ``COMPILE_SETTINGS``, ``dynamic`` from
    the case). In order: the first eval forward of each (the compiled one's is its
    inference compile time) and the largest |difference| of their trajectories; the first
    training step of each (the compiled one's includes the forward and backward compile)
    and their losses; one step on a batch with other agent and lane counts (a recompile
    shows here); then ``steps`` training steps and ``steps`` eval forwards, eager and
    compiled alternating, wall and process-CPU time, medians. Dynamo's counters give the
    graphs compiled and the graph breaks.
    """
    from torch._dynamo.utils import counters

    from trajbench.harness.experiment.runtime import COMPILE_SETTINGS, compile_model
    from trajllm import build_model, preset

    settings = {**COMPILE_SETTINGS, "dynamic": dynamic}
    config = preset(preset_name)
    torch.manual_seed(0)
    eager = build_model(config).to(device)
    compiled = build_model(config).to(device)
    compile_model(compiled, torch.device(device), dynamic=dynamic)  # as --compile does
    lanes = 32 if preset_name == "tiny" else 64
    batch = synthetic_batch(BENCH_BATCH[preset_name], agents=12, lanes=lanes, device=device)
    other = synthetic_batch(
        BENCH_BATCH[preset_name], agents=9, lanes=lanes - 7, seed=1, device=device
    )
    optimisers = {"eager": training_optimiser(eager), "compiled": training_optimiser(compiled)}
    models = {"eager": eager, "compiled": compiled}

    def timed(fn: Any) -> tuple[float, float, Any]:
        _sync(device)
        start, cpu_start = time.perf_counter(), time.process_time()
        value = fn()
        _sync(device)
        return time.perf_counter() - start, time.process_time() - cpu_start, value

    def train_step(name: str, b: Batch) -> float:
        models[name].train()
        optimisers[name].zero_grad(set_to_none=True)
        loss = models[name].loss(b)["total"]  # type: ignore[operator]
        loss.backward()
        optimisers[name].step()
        return float(loss.detach())

    def infer(name: str) -> torch.Tensor:
        models[name].eval()
        with torch.no_grad():
            out: torch.Tensor = models[name](batch).loc
        return out

    first: dict[str, dict[str, float]] = {}
    outputs: dict[str, torch.Tensor] = {}
    for name in models:  # the first eval forward (compiled: + its compile)
        wall, cpu, outputs[name] = timed(lambda name=name: infer(name))
        first[name] = {"infer_wall_s": wall, "infer_cpu_s": cpu}
    losses: dict[str, float] = {}
    for name in models:  # the first training step (compiled: + forward/backward compile)
        wall, cpu, losses[name] = timed(lambda name=name: train_step(name, batch))
        first[name].update(train_wall_s=wall, train_cpu_s=cpu)
    for name in models:  # other agent / lane counts
        wall, cpu, _ = timed(lambda name=name: train_step(name, other))
        first[name].update(other_shape_train_wall_s=wall, other_shape_train_cpu_s=cpu)
    train: dict[str, dict[str, list[float]]] = {n: {"wall": [], "cpu": []} for n in models}
    infer_times: dict[str, dict[str, list[float]]] = {n: {"wall": [], "cpu": []} for n in models}
    for _ in range(steps):
        for name in models:
            wall, cpu, _ = timed(lambda name=name: train_step(name, batch))
            train[name]["wall"].append(wall)
            train[name]["cpu"].append(cpu)
        for name in models:
            wall, cpu, _ = timed(lambda name=name: infer(name))
            infer_times[name]["wall"].append(wall)
            infer_times[name]["cpu"].append(cpu)
    med = {
        what: {n: {k: statistics.median(v) for k, v in times[n].items()} for n in models}
        for what, times in (("train", train), ("infer", infer_times))
    }
    steady = {
        f"{what}_{kind}_ratio_eager_to_compiled": med[what]["eager"][kind]
        / med[what]["compiled"][kind]
        for what in ("train", "infer")
        for kind in ("wall", "cpu")
    }
    return {
        **_case_header(
            "compile", preset_name, device, config.lane_scan, BENCH_BATCH[preset_name], 12, lanes
        ),
        "other_shape": {"agents": 9, "lanes": lanes - 7},
        "compile_settings": {**settings, "dynamic": str(dynamic)},
        "steps": steps,
        "first_calls": first,
        "compile_s": {
            "train_wall": first["compiled"]["train_wall_s"] - med["train"]["compiled"]["wall"],
            "infer_wall": first["compiled"]["infer_wall_s"] - med["infer"]["compiled"]["wall"],
            "other_shape_train_wall": first["compiled"]["other_shape_train_wall_s"]
            - med["train"]["compiled"]["wall"],
        },
        "train_ms_median": {n: {k: 1000 * v for k, v in med["train"][n].items()} for n in models},
        "infer_ms_median": {n: {k: 1000 * v for k, v in med["infer"][n].items()} for n in models},
        **steady,
        "first_loss": losses,
        "first_loss_abs_difference": abs(losses["eager"] - losses["compiled"]),
        "fresh_weights_max_abs_loc_difference": float(
            (outputs["eager"] - outputs["compiled"]).abs().max()
        ),
        "graphs_compiled": int(counters["stats"].get("unique_graphs", 0)),
        "graph_breaks": {str(k): int(v) for k, v in counters["graph_break"].items()},
        "load_average_at_end": os.getloadavg(),
    }


def source_revision() -> str:
    """``git describe``-style revision of the tree whose ``trajllm`` ran (``<short
    hash>[-dirty]``, the suffix when its trajllm/ or benchmarks/model.py differ from that
    commit); ``unknown`` outside git. With ``PYTHONPATH`` set to another checkout that is
    the checkout's revision, not this script's."""
    import trajllm

    root = Path(trajllm.__file__).resolve().parent.parent
    head = _tree_revision(root)
    if head == "unknown":
        return head
    try:
        dirty = _git(root, "status", "--porcelain", "--", "trajllm", "benchmarks/model.py")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"{head}-dirty" if dirty else head


def write_profile(
    path: Path, steps: int, presets: tuple[str, ...] = ("tiny", "small"), foreach: bool = True
) -> None:
    """Profile tiny and small steps; JSON at ``path`` and a markdown table beside it."""
    results = [profile_step(name, steps, foreach) for name in presets]
    revision = source_revision()
    payload = {
        "revision": revision,
        "adamw": "foreach" if foreach else "plain (no foreach)",
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "load_average_at_start": LOAD_AT_IMPORT,
            "load_average_at_end": os.getloadavg(),
        },
        "method": profile_step.__doc__,
        "results": results,
    }
    write_atomic(path, payload)
    lines = [
        "# One CPU training step: where the time goes",
        "",
        f"`python benchmarks/model.py --profile` at {revision} (load average "
        f"{LOAD_AT_IMPORT[0]:.1f} at start, {os.getloadavg()[0]:.1f} at end on "
        f"{os.cpu_count()} cores; torch threads {torch.get_num_threads()}; AdamW "
        f"{'foreach' if foreach else 'plain, no foreach'}).",
        "Synthetic batches: 12 agents, 32 (tiny) / 64 (small) lane segments of 10 points.",
        "Phases in process CPU time (medians over the steps); operators from torch.profiler",
        "(per-thread wall time: under load read the shares, not the milliseconds).",
        "",
    ]
    for r in results:
        lines += [
            f"## {r['preset']} (batch {r['batch']}, lane scan {r['lane_scan']}, "
            f"{r['operator_calls_per_step']} operator calls per step)",
            "",
            "| phase | CPU ms | share |",
            "|---|---:|---:|",
        ]
        for k, v in r["phases_ms"].items():
            share = r["phases_share_of_step"].get(k)
            lines.append(f"| {k} | {v:.1f} | {'' if share is None else f'{100 * share:.0f} %'} |")
        lines += ["", "| top operator (self CPU) | calls | ms | share |", "|---|---:|---:|---:|"]
        for op in r["top_operators"][:10]:
            lines.append(
                f"| `{op['name']}` | {op['calls']} | {op['self_cpu_ms']:.1f} | {100 * op['share']:.0f} % |"
            )
        lines.append("")
    _write_bytes(path.with_suffix(".md"), ("\n".join(lines) + "\n").encode())


def run_step_cpu(preset_name: str, steps: int, optimiser_kind: str) -> dict[str, Any]:
    """Process CPU time (and wall time) per training step (zero_grad, loss, backward,
    AdamW step) of ``preset_name`` on CPU, one warm-up step, medians; ``optimiser_kind``
    ``foreach`` (the training loop's) or ``plain`` (AdamW's default on
    CPU, the loop's before). Uses only ``trajllm`` and ``trajbench.data`` (both exist in
    older trees), so :func:`compare_with` can run it on another checkout."""
    from trajllm import build_model, preset

    if optimiser_kind not in ("foreach", "plain"):
        raise SystemExit(f"optimiser must be foreach or plain, got {optimiser_kind!r}")
    config = preset(preset_name)
    torch.manual_seed(0)
    model = build_model(config).train()
    lanes = 32 if preset_name == "tiny" else 64
    batch = synthetic_batch(BENCH_BATCH[preset_name], agents=12, lanes=lanes)
    optimiser = training_optimiser(model, foreach=optimiser_kind == "foreach")
    wall, cpu = [], []
    for i in range(steps + 1):
        start, cpu_start = time.perf_counter(), time.process_time()
        optimiser.zero_grad(set_to_none=True)
        model.loss(batch)["total"].backward()  # type: ignore[operator]
        optimiser.step()
        if i >= 1:
            wall.append(time.perf_counter() - start)
            cpu.append(time.process_time() - cpu_start)
    import trajllm

    return {
        "kind": "step",
        "preset": preset_name,
        "batch": BENCH_BATCH[preset_name],
        "optimiser": optimiser_kind,
        "trajllm": str(Path(trajllm.__file__).resolve().parent),
        "torch_threads": torch.get_num_threads(),
        "steps": len(cpu),
        "cpu_ms_median": 1000 * statistics.median(cpu),
        "cpu_ms_min": 1000 * min(cpu),
        "wall_ms_median": 1000 * statistics.median(wall),
        "samples_per_cpu_s": BENCH_BATCH[preset_name] / statistics.median(cpu),
        "samples_per_s": BENCH_BATCH[preset_name] / statistics.median(wall),
        "load_average_at_end": os.getloadavg(),
    }


def _git(tree: Path, *args: str) -> str:
    """stdout of ``git ARGS`` run in ``tree``, stripped; raises on failure."""
    return subprocess.run(
        ["git", *args], cwd=tree, capture_output=True, text=True, check=True
    ).stdout.strip()


def _tree_revision(tree: Path) -> str:
    """The short commit hash checked out in ``tree``; ``unknown`` outside git."""
    try:
        return _git(tree, "rev-parse", "--short", "HEAD")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def compare_with(
    other: Path, rounds: int, steps: int, output: Path, other_optimiser: str = "plain"
) -> dict[str, Any]:
    """Issue 11: CPU time per ``tiny`` step, this tree against ``other``, alternating.

    Each round runs the step case in a fresh subprocess for this tree (``foreach``
    AdamW, as its training loop) and then for ``other`` (``other_optimiser``: ``plain``,
    the AdamW of 5cdb454's training loop, or ``foreach`` to compare the model alone; both
    are written under ``optimisers``), one torch thread, with ``PYTHONPATH`` and the
    working directory set to the tree. Reported: every run, the median over rounds of
    each tree's per-run median and min, and their ratio (other / this = speed-up), with
    the load average before and after.
    """
    here = Path(__file__).resolve().parent.parent
    other = other.resolve()
    load_at_start = os.getloadavg()
    runs: dict[str, list[dict[str, Any]]] = {"this": [], "other": []}
    for index in range(rounds):
        for name, tree, kind in (("this", here, "foreach"), ("other", other, other_optimiser)):
            command = [
                sys.executable,
                __file__,
                "--case",
                f"step:tiny:cpu:{kind}",
                "--threads",
                "1",
                "--steps",
                str(steps),
            ]
            env = {**os.environ, "PYTHONPATH": str(tree)}
            print(f"round {index + 1}/{rounds}: {name} ({tree}) ...", file=sys.stderr, flush=True)
            done = subprocess.run(
                command, cwd=tree, env=env, capture_output=True, text=True, check=False
            )
            if done.returncode != 0:
                raise SystemExit(f"step case on {tree} failed:\n{done.stderr[-4000:]}")
            result = json.loads(done.stdout.strip().splitlines()[-1])
            if Path(result["trajllm"]) != tree / "trajllm":
                raise SystemExit(f"{tree}: the step case imported trajllm from {result['trajllm']}")
            runs[name].append(result)

    def summary(rows: list[dict[str, Any]]) -> dict[str, float]:
        return {
            "cpu_ms_median": statistics.median(r["cpu_ms_median"] for r in rows),
            "cpu_ms_min": min(r["cpu_ms_min"] for r in rows),
            "samples_per_cpu_s": statistics.median(r["samples_per_cpu_s"] for r in rows),
            "samples_per_s": statistics.median(r["samples_per_s"] for r in rows),
        }

    this, ref = summary(runs["this"]), summary(runs["other"])
    payload = {
        "goal": (
            "tiny training samples/s >= 1.5x the reference tree's"
            if other_optimiser == "plain"
            else "the model alone: a tiny step of this tree against TREE's, the same AdamW"
        ),
        "optimisers": {"this": "foreach", "other": other_optimiser},
        "this": {"tree": str(here), "revision": source_revision(), **this},
        "other": {"tree": str(other), "revision": _tree_revision(other), **ref},
        "speedup_cpu_median": ref["cpu_ms_median"] / this["cpu_ms_median"],
        "speedup_cpu_min": ref["cpu_ms_min"] / this["cpu_ms_min"],
        "speedup_samples_per_s": this["samples_per_s"] / ref["samples_per_s"],
        "rounds": rounds,
        "steps_per_run": steps,
        "method": compare_with.__doc__,
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "load_average_at_start": load_at_start,
            "load_average_at_end": os.getloadavg(),
        },
        "runs": runs,
    }
    write_atomic(output, payload)
    return payload


def run_case(case: str, quick: bool, steps: int | None = None) -> dict[str, Any]:
    kind, preset_name, device, *rest = case.split(":")
    if kind == "step":
        if device != "cpu":
            raise SystemExit("the step case runs on cpu only")
        return run_step_cpu(
            preset_name, steps or (5 if quick else 15), rest[0] if rest else "foreach"
        )
    if kind == "paths":
        return run_path_comparison(preset_name, 3 if quick else 8)
    if kind == "compile":
        return run_compile(
            preset_name, device, steps or (2 if quick else 10), _dynamic(rest[0] if rest else None)
        )
    if kind == "infer":
        return run_inference(
            preset_name, device, rest[0] if rest else "per_step", 3 if quick else 10
        )
    return run_training(preset_name, 3 if quick else 8, device)


def cases() -> list[str]:
    scans = ("concat", "per_step", "shared")
    out = [f"infer:paper:cpu:{scan}" for scan in scans]
    if torch.cuda.is_available():
        out += [f"infer:paper:cuda:{scan}" for scan in scans]
    out += ["train:tiny:cpu", "train:small:cpu"]
    if torch.cuda.is_available():
        out += ["train:tiny:cuda", "train:small:cuda"]
    return out


def write_atomic(path: Path, payload: dict[str, Any]) -> None:
    """``payload`` as indented JSON in its own key order (not sorted, as the committed
    results are), written through :func:`trajbench.core.io.atomic_write_bytes`."""
    _write_bytes(path, (json.dumps(payload, indent=2) + "\n").encode())


def _write_bytes(path: Path, data: bytes) -> None:
    """:func:`trajbench.core.io.atomic_write_bytes`, imported here: the step case runs on trees
    without ``trajbench.core.io``."""
    from trajbench.core.io import atomic_write_bytes

    atomic_write_bytes(path, data)


def print_table(results: list[dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="Traj-LLM model benchmark")
    for column in ("case", "device", "batch", "trainable", "result", "ratios", "memory"):
        table.add_column(column)
    for r in results:
        name = f"{r['kind']} {r['preset']} ({r['lane_scan']})"
        if r["kind"] == "compile":
            table.add_row(
                name + f", dynamic={r['compile_settings']['dynamic']}",
                r["device"],
                str(r["batch"]),
                "-",
                f"compile {r['compile_s']['train_wall']:.0f} s (training), "
                f"{r['compile_s']['infer_wall']:.0f} s (inference); "
                f"{r['train_ms_median']['compiled']['cpu']:.0f} vs "
                f"{r['train_ms_median']['eager']['cpu']:.0f} CPU ms/step",
                f"eager / compiled: training {r['train_cpu_ratio_eager_to_compiled']:.2f}x, "
                f"inference {r['infer_cpu_ratio_eager_to_compiled']:.2f}x (CPU time)",
                "-",
            )
            continue
        if r["kind"] == "inference":
            value = f"{r['ms_per_batch_median']:.1f} ms/batch"
            ratio = (
                f"{r['ratio_to_reference']:.1f}x w/o LLM (same run); "
                f"{r['ratio_to_paper_98ms']:.1f}x of 98 ms (RTX 4090)"
            )
            memory = f"{r['cuda_peak_mb']:.0f} MB GPU" if "cuda_peak_mb" in r else "-"
        else:
            value = (
                f"{r['samples_per_s']:.1f} samples/s; "
                f"{1000 * r['cpu_s_per_step_median']:.0f} CPU ms/step"
            )
            ratio = (
                f"{r['ratio_to_reference']:.1f}x the w/o-LLM step time, "
                f"{r['cpu_ratio_to_reference']:.2f}x its CPU time (same run)"
            )
            memory = f"{r['peak_rss_mb']:.0f} MB peak RSS"
        table.add_row(
            name,
            r["device"],
            str(r["batch"]),
            f"{r['trainable_params'] / 1e6:.2f}M",
            value,
            ratio,
            memory,
        )
    Console().print(table)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--case", help="run one case in this process and print its JSON")
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    parser.add_argument("--cases", help="comma-separated subset of the cases (default: all)")
    parser.add_argument(
        "--profile", action="store_true", help=f"profile tiny and small steps into {PROFILE.name}"
    )
    parser.add_argument("--steps", type=int, help="timed steps of the step case")
    parser.add_argument("--presets", help="presets of --profile (default: tiny,small)")
    parser.add_argument(
        "--plain-adamw",
        action="store_true",
        help="--profile with AdamW's default (no foreach): the plain AdamW loop",
    )
    parser.add_argument(
        "--compare-with",
        type=Path,
        metavar="TREE",
        help=f"tiny step CPU time against the checkout TREE, alternating, into {STEP_SPEEDUP.name}",
    )
    parser.add_argument("--rounds", type=int, default=3, help="alternations of --compare-with")
    parser.add_argument(
        "--other-optimiser",
        choices=("plain", "foreach"),
        default="plain",
        help="AdamW of the --compare-with tree: plain (AdamW's default loop) or foreach "
        "(the same loop as this tree, to compare the model alone)",
    )
    parser.add_argument(
        "--compile",
        action="store_true",
        help="also time torch.compile against eager (the compile:tiny:<device> cases)",
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.compare_with:
        out = args.output if args.output != RESULTS else STEP_SPEEDUP
        r = compare_with(
            args.compare_with, args.rounds, args.steps or 15, out, args.other_optimiser
        )
        print(
            f"this {r['this']['revision']}: {r['this']['cpu_ms_median']:.1f} CPU ms/step, "
            f"{r['other']['revision']}: {r['other']['cpu_ms_median']:.1f}; speed-up "
            f"{r['speedup_cpu_median']:.2f}x (CPU median), {r['speedup_cpu_min']:.2f}x (min), "
            f"{r['speedup_samples_per_s']:.2f}x samples/s; wrote {out}"
        )
        return
    if args.profile:
        path = args.output if args.output != RESULTS else PROFILE
        presets = tuple(args.presets.split(",")) if args.presets else ("tiny", "small")
        write_profile(path, 3 if args.quick else 5, presets, not args.plain_adamw)
        print(f"wrote {path} and {path.with_suffix('.md')}")
        return
    if args.case:
        print(json.dumps(run_case(args.case, args.quick, args.steps)))
        return
    load_at_start = os.getloadavg()
    results: list[dict[str, Any]] = []
    chosen = cases() if not args.cases else args.cases.split(",")
    if args.compile:
        devices = ["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"]
        chosen += [f"compile:tiny:{d}" for d in devices if f"compile:tiny:{d}" not in chosen]
    for case in chosen:
        command = [sys.executable, __file__, "--case", case] + (["--quick"] if args.quick else [])
        if args.threads:
            command += ["--threads", str(args.threads)]
        print(f"running {case} ...", file=sys.stderr, flush=True)
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise SystemExit(f"case {case} failed:\n{done.stderr[-4000:]}")
        results.append(json.loads(done.stdout.strip().splitlines()[-1]))
        write_results(args.output, args.quick, results, load_at_start)  # a partial run counts
    print_table(results)
    print(f"wrote {args.output}")


def write_results(
    output: Path, quick: bool, results: list[dict[str, Any]], load_at_start: Any
) -> None:
    """The results so far, with the load average at the start and now."""
    payload = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
            "load_average_at_start": load_at_start,
            "load_average_at_end": os.getloadavg(),
        },
        "quick": quick,
        "paper_reference": "98 ms per batch of 12 on one RTX 4090 (Traj-LLM); PGP 215 ms, LAformer 115 ms",
        "results": results,
    }
    write_atomic(output, payload)


if __name__ == "__main__":
    main()
