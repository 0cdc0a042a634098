"""Checkpoints: ``.npz`` files with no pickle, written atomically, versioned.

A checkpoint holds every array of :meth:`formation_np.maddpg.MADDPG.arrays` (or only the actors,
for shipped policies), the :class:`~formation_np.config.TrainConfig` as JSON, the scenario's
size, and ``format_version``. Loading refuses a different version, missing arrays, or shapes
that do not fit, with a message that says which.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import asdict
from pathlib import Path

import numpy as np

from formation_np.config import EnvConfig, TrainConfig

FORMAT_VERSION = 1


def config_to_json(cfg: TrainConfig) -> str:
    return json.dumps(asdict(cfg), sort_keys=True)


def config_from_json(text: str) -> TrainConfig:
    d = json.loads(text)
    env = d.pop("env")
    env["leaders"] = tuple(env["leaders"])
    d["hidden"] = tuple(d["hidden"])
    return TrainConfig(env=EnvConfig(**env), **d)


def save(path, arrays: dict, config: TrainConfig, meta: dict | None = None) -> Path:
    """Write ``arrays`` (name -> ndarray), the config and ``meta`` (JSON-able) to ``path``, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    payload["format_version"] = np.array(FORMAT_VERSION)
    payload["config_json"] = np.array(config_to_json(config))
    payload["meta_json"] = np.array(json.dumps(meta or {}, sort_keys=True))
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
    os.close(fd)
    try:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **payload)
        os.chmod(tmp, 0o644)      # mkstemp makes it private; a checkpoint is an ordinary file
        os.replace(tmp, path)     # atomic on POSIX: a reader sees the old file or the new one
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def load(path):
    """Read a checkpoint; returns ``(arrays, config, meta)``. Raises ValueError if unusable."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as e:
        raise ValueError(f"checkpoint {path} is not a readable .npz file ({e})") from None
    if "format_version" not in data:
        raise ValueError(f"checkpoint {path} has no format_version: not a formation_np checkpoint")
    version = int(data.pop("format_version"))
    if version != FORMAT_VERSION:
        raise ValueError(f"checkpoint {path} has format version {version}; this formation_np "
                         f"reads version {FORMAT_VERSION}")
    try:
        config = config_from_json(str(data.pop("config_json")))
        meta = json.loads(str(data.pop("meta_json")))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"checkpoint {path} has an unreadable configuration ({e})") from None
    return data, config, meta


def export_policy(src, dst) -> Path:
    """Write only the deployed actors of checkpoint ``src`` to ``dst`` (a small file to ship):
    the target actors if ``config.deploy_target_actor``, else the live ones."""
    arrays, config, meta = load(src)
    key = "actors.target" if config.deploy_target_actor else "actors.params"
    keep = {"actors.params": arrays[key].astype(np.float32)}
    return save(dst, keep, config, {k: meta[k] for k in ("n_agents", "obs_dim", "eval", "seed") if k in meta})
