"""Shared fakes for the features / query / distillation tests (no model downloads)."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from robot_io.frame import Frame, Labels


class HashTextEncoder:
    """Deterministic pseudo-random unit vectors per string (a TextEncoder stand-in)."""

    name = "hash-encoder"

    def __init__(self, dim: int = 16) -> None:
        self.dim = dim
        self.calls = 0

    def encode(self, texts: list[str]) -> torch.Tensor:
        self.calls += 1
        rows = []
        for t in texts:
            seed = int.from_bytes(hashlib.sha256(t.encode()).digest()[:4], "little")
            rows.append(torch.randn(self.dim, generator=torch.Generator().manual_seed(seed)))
        return F.normalize(torch.stack(rows), dim=-1) if rows else torch.zeros(0, self.dim)


class TableTextEncoder:
    """Fixed vectors for known words (one-hot over a vocabulary), for exact query tests."""

    name = "table-encoder"

    def __init__(self, words: list[str]) -> None:
        self.words = list(words)
        self.dim = len(words)

    def encode(self, texts: list[str]) -> torch.Tensor:
        out = torch.zeros(len(texts), self.dim)
        for i, t in enumerate(texts):
            if t in self.words:
                out[i, self.words.index(t)] = 1.0
            else:  # unknown words: equally far from everything
                out[i] = 1.0 / self.dim**0.5
        return out


def labelled(frame: Frame, split_u: int | None = None) -> Frame:
    """``frame`` with simulator-style labels: left of ``split_u`` a "mug" (body above,
    handle below the middle row), right a "table"."""
    H, W = frame.height, frame.width
    split_u = W // 2 if split_u is None else split_u
    obj = np.full((H, W), 1, np.int32)  # table
    obj[:, :split_u] = 2  # mug
    part = np.full((H, W), 1, np.int32)  # table/top
    part[: H // 2, :split_u] = 2  # mug/body
    part[H // 2 :, :split_u] = 3  # mug/handle
    labels = Labels(
        object_ids=obj,
        part_ids=part,
        object_names=("background", "table", "mug"),
        part_names=("background", "table/top", "mug/body", "mug/handle"),
    )
    return dataclasses.replace(frame, labels=labels)
