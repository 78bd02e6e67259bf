"""Where a run executes and how its randomness is kept: devices, torchrun's processes, RNG.

Imports nothing of the package, so the trainer, the evaluator and the generator all share
one meaning of ``--device`` and one way to save and restore random streams.
"""
from __future__ import annotations

import os
import random
from contextlib import nullcontext

import numpy as np
import torch
import torch.distributed as dist


def resolve_device(device: str) -> torch.device:
    """'auto' -> cuda when available else cpu; 'cpu' / 'cuda' / 'cuda:N' as given."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda asked for, but no CUDA device is available")
    return dev


def autocast(device: torch.device, bf16: bool | None = None):
    """bf16 autocast: by default on CUDA, nothing on CPU; ``bf16=True`` asks for it on the
    CPU too (the CUDA path's arithmetic, tested there: tests/test_accel.py)."""
    if device.type == "cuda" if bf16 is None else bf16:
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return nullcontext()


def setup_distributed(device: torch.device) -> tuple[int, int, torch.device]:
    """(rank, world_size, device) from torchrun's environment; (0, 1, device) otherwise.
    Under torchrun each process takes the CUDA device of its local rank and joins the
    process group (NCCL on CUDA, gloo on CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, device
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", os.environ["RANK"]))
    if device.type == "cuda":
        device = torch.device("cuda", local)
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return rank, world, device


def seed_everything(seed: int) -> None:
    """Seed Python's, NumPy's and torch's global generators."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_state() -> dict:
    """Every RNG the training loop touches, as values ``torch.load(weights_only=True)``
    reads back: torch / cuda (one state per device) / numpy / python."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), int(np_state[2]),
                  int(np_state[3]), float(np_state[4])],
        "python": [py_state[0], list(py_state[1]), py_state[2]],
    }


def set_rng_state(state: dict) -> None:
    """Restore what :func:`rng_state` saved (CUDA states only where CUDA is available)."""
    torch.set_rng_state(state["torch"])
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    n = state["numpy"]
    np.random.set_state((n[0], n[1].numpy().astype(np.uint32), n[2], n[3], n[4]))
    p = state["python"]
    random.setstate((p[0], tuple(p[1]), p[2]))


def gather_rng_states(world: int) -> list[dict]:
    """Every rank's :func:`rng_state`, in rank order (a collective: all ranks call it)."""
    if world <= 1:
        return [rng_state()]
    states = [None] * world
    dist.all_gather_object(states, rng_state())
    return states


__all__ = ["resolve_device", "autocast", "setup_distributed", "seed_everything", "rng_state",
           "set_rng_state", "gather_rng_states"]
