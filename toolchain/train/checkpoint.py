"""Checkpoints: plain dicts of tensors and numbers, loadable with `weights_only=True`.

A checkpoint holds the architecture as plain data (`arch` for the MLP, the Darknet cfg text
`cfg` for the detector), so it never needs pickled code, and a `digest` of what produced it,
so a run resumes only from an unfinished checkpoint of the same recipe and data
(`resumable`).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch

from toolchain.artifacts import write_with
from toolchain.errors import UserError


def save(path: Path, state: dict) -> None:
    write_with(path, lambda tmp: torch.save(state, tmp))


def load(path: Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: no checkpoint here; run `toolchain train` with the same recipe and --out first")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:       # torch raises several types for a damaged or foreign file
        raise UserError(f"{path}: not a readable toolchain checkpoint ({type(exc).__name__}: {exc})") from None


def resumable(path: Path, run_digest: str) -> dict | None:
    """The checkpoint at `path` if a run with `run_digest` should go on from it (same digest, not
    finished), else None (no file, another recipe or data, or a finished run: start afresh)."""
    if not Path(path).exists():
        return None
    saved = load(path)
    return saved if saved.get("digest") == run_digest and not saved.get("finished") else None


def digest(*parts) -> str:
    """A short stable hash of JSON-able values (recipe sections, file lists)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
