"""Distributed training: two CPU processes (gloo) train one run; rank 0 writes it and
both ranks end with identical parameters, equal to those in rank 0's checkpoint."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import torch
import torch.multiprocessing as mp
from shard_fixtures import write_shard_folder
from torch import nn

from trajbench.harness.experiment import RunConfig, load_checkpoint, train

WORLD = 2
STEPS = 4  # 2 epochs of 2 steps (16 samples, global batch 8)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class _SaveParameters:
    """on_eval hook: after the last step's evaluation, save this rank's parameters."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __call__(self, step: int, model: nn.Module) -> None:
        if step == STEPS:
            torch.save({n: p.detach().clone() for n, p in model.named_parameters()}, self.path)


def _worker(rank: int, port: int, shards: str, out: str, scratch: str) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        LOCAL_RANK=str(rank),
        WORLD_SIZE=str(WORLD),
    )
    torch.set_num_threads(1)
    config = RunConfig.from_dict(
        dict(
            shards=shards, out=out, steps=STEPS, eval_every=2, batch_size=8, max_agents=8,
            max_lanes=16, seed=0, device="cpu",
        )
    )  # fmt: skip
    train(config, progress=False, on_eval=_SaveParameters(Path(scratch) / f"rank{rank}.pt"))


def test_two_cpu_processes_train_one_run(tmp_path: Path) -> None:
    shards = write_shard_folder(tmp_path / "shards", {"mini_train": 16, "mini_val": 8}, seed=5)
    out = tmp_path / "run"
    mp.spawn(
        _worker, args=(_free_port(), str(shards), str(out), str(tmp_path)), nprocs=WORLD, join=True
    )

    for name in ("config.json", "env.json", "metrics.csv", "metrics.json", "DONE"):
        assert (out / name).is_file(), name
    record = json.loads((out / "config.json").read_text())
    assert record["training"]["world_size"] == 2 and record["training"]["per_rank_batch_size"] == 4
    assert json.loads((out / "env.json").read_text())["world_size"] == 2
    history = json.loads((out / "metrics.json").read_text())["evaluations"]
    assert [r["step"] for r in history] == [2, 4] and [r["epoch"] for r in history] == [1, 2]

    rank0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    rank1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert rank0.keys() == rank1.keys()
    assert all(torch.equal(rank0[n], rank1[n]) for n in rank0)
    checkpoint = load_checkpoint(out / "checkpoints" / "last.pt")["model"]
    trained = [n for n in checkpoint if n in rank0]
    assert trained and all(torch.equal(checkpoint[n], rank0[n]) for n in trained)
    # training moved the weights away from their initial values on both ranks alike
    assert history[-1]["train"]["total"] != history[0]["train"]["total"]
