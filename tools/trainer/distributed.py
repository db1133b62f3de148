"""Data-parallel training across processes with torch.distributed, as `torchrun` starts it:

    torchrun --standalone --nproc-per-node 2 -m tools.trainer.train ...   # one machine
    torchrun --nnodes 2 --node-rank R --master-addr HOST --master-port P --nproc-per-node N -m tools.trainer.train ...

Each rank steps its own environments (its own seeds) and computes its own minibatch
gradients; the gradients are averaged across ranks before every optimiser step, and the
statistics the networks normalise with are reduced across ranks, so every rank holds the
same weights after every update. Rank 0 alone writes the run folder (log, checkpoint,
progress bar). gloo with `--device cpu`, nccl with cuda. Without torchrun there is one rank
and every call here is the identity."""
from __future__ import annotations

import os
import sys

import torch
import torch.distributed as dist
from torch import nn


class Ranks:
    """This process's place among the training processes."""

    def __init__(self, device: torch.device = torch.device("cpu")):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        if self.world > 1 and not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")

    @property
    def main(self) -> bool:
        """Whether this rank writes the run's files."""
        return self.rank == 0

    def sum(self, t: torch.Tensor) -> torch.Tensor:
        """`t` summed over the ranks, in place."""
        if self.world > 1:
            dist.all_reduce(t)
        return t

    def average_gradients(self, net: nn.Module) -> None:
        """Every parameter's gradient replaced by its mean over the ranks (one all-reduce)."""
        if self.world == 1:
            return
        grads = [p.grad for p in net.parameters() if p.grad is not None]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.world
        offset = 0
        for g in grads:
            g.copy_(flat[offset: offset + g.numel()].view_as(g))
            offset += g.numel()

    def broadcast(self, net: nn.Module) -> None:
        """Rank 0's parameters and buffers to every rank (after building or resuming)."""
        if self.world > 1:
            for t in [*net.parameters(), *net.buffers()]:
                dist.broadcast(t.data, 0)

    def spread(self, net: nn.Module) -> float:
        """How far the ranks' weights are apart: the range over ranks of a fixed random
        projection of every parameter and buffer (0.0 when they are identical)."""
        if self.world == 1:
            return 0.0
        flat = torch.cat([t.detach().reshape(-1).double() for t in [*net.parameters(), *net.buffers()]])
        probe = torch.randn(flat.numel(), generator=torch.Generator("cpu").manual_seed(0), dtype=torch.float64,
                            device="cpu").to(flat.device)
        sig = (flat * probe).sum().reshape(1)
        hi, lo = sig.clone(), -sig.clone()
        dist.all_reduce(hi, op=dist.ReduceOp.MAX)
        dist.all_reduce(lo, op=dist.ReduceOp.MAX)
        return float(hi + lo)

    def close(self) -> None:
        """Leaves the group once every rank is done: a rank that tore its group down while
        rank 0 still wrote its checkpoint died in gloo's teardown now and then (SIGABRT,
        "terminate called without an active exception"), failing the run."""
        if self.world > 1 and dist.is_initialized():
            dist.barrier()
            dist.destroy_process_group()


def exit_rank() -> None:
    """Ends a torchrun rank whose run is complete (files written and closed) without the
    interpreter's teardown: gloo's worker threads, torn down there, still aborted a rank now
    and then after destroy_process_group (SIGABRT, "terminate called without an active
    exception"; pytorch/pytorch#179291), failing a run that had finished. Alone, a no-op."""
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
