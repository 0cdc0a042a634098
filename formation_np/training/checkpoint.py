"""Checkpoints: ``.npz`` files with no pickle, written atomically, versioned, read defensively.

A checkpoint holds every array of :meth:`formation_np.learners.maddpg.MADDPG.arrays` (or only the actors,
for shipped policies), the :class:`~formation_np.config.TrainConfig` as JSON, a JSON ``meta``
(the scenario's size ``n_agents``, ``obs_dim``, counters), ``format_version``, and for a
resumable training state (:mod:`formation_np.train`) the extra arrays its caller asks for.

Writing: to a temporary file in the same folder (named ``.NAME.*.tmp.npz``), flushed to disk,
then renamed over the target (``os.replace`` is atomic on POSIX: a reader, or a run killed at
any moment, sees the old file or the new one, never half of one). The file's mode follows the
umask, like any file the user creates; a symlink or a folder at the target is refused, never
written through (:func:`formation_np.cli.write_atomic`, the writer of every CLI).
:func:`clean_temporaries` removes the temporaries a killed writer left behind.

Reading refuses, with a ValueError that says which: a file that is not a zip or is truncated;
a wrong ``format_version``; unreadable or mistyped configuration or metadata; an array of the
wrong dtype (only float32 / float64 weights; integer counters), of the wrong shape for the
configuration (checked in the member's header *before* its data is read), declaring more bytes
than it should (a "zip bomb"), holding NaN or inf, or actor weights beyond
:data:`MAX_WEIGHT`. Only the expected members are read:
anything else in the archive is ignored without being decompressed.
"""
from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from formation_np import learners
from formation_np.cli import check_memory, finite_or_none, write_atomic
from formation_np.config import TrainConfig, config_from_json, config_to_json
from formation_np.training.averaging import deployed_key

#: 2: Adam's moments as the optimiser keeps them ("NET.adam.M", "NET.adam.V", exact); 1 (still
#: read): Algorithm 1's "NET.adam.m", "NET.adam.v", and resume files with "exact.*" copies
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
#: largest configuration or metadata member, bytes (they are a few kB)
MAX_META_BYTES = 1 << 20
#: largest sum of the declared sizes of the arrays read from one checkpoint, bytes
MAX_TOTAL_BYTES = 16 << 30
#: a member above BOMB_BYTES that inflates more than BOMB_RATIO times is refused as a zip bomb
BOMB_BYTES, BOMB_RATIO = 64 << 20, 100
#: largest magnitude of an actor's weight (live or target) read from a checkpoint. Trained
#: actors here stay below ~10 (tanh outputs, clipped gradients, small steps); below this bound a
#: three-layer network on observations of a few hundred metres cannot overflow float32 (~3e38),
#: so a crafted file cannot make a rollout print overflow warnings and act with NaN. (Critics and
#: approximators are not bounded: they act only in training, whose non-finite-loss check stops.)
MAX_WEIGHT = 1e6
NETWORKS = ("actors", "critics", "approx")
_LEARNER_KINDS = {"params": "f", "target": "f", "adam.M": "f", "adam.V": "f", "adam.t": "i"}
#: the arrays of format 1 whose names changed, and their names now
_FORMAT_1 = {"adam.m": "adam.M", "adam.v": "adam.V"}


def learner_shapes(config: TrainConfig, n_agents: int | None, obs_dim: int, act_dim: int = 2) -> dict:
    """Shape of every array of the learner's ``arrays()`` for this configuration: name -> shape.

    Each network block is (K, P) with P = sum over layers of (in + 1) out (weights and biases,
    :class:`formation_np.ml.nn.MLP`); the per-agent learner's K = N actors, N critics, N (N - 1)
    approximators, the shared one's K = 1 each (its ``network_sizes``,
    :mod:`formation_np.learners`; ``n_agents`` is read only by a learner whose sizes need it)."""
    sizes = learners.get(config.learner).network_sizes(
        config, {"n_agents": n_agents, "obs_dim": obs_dim}, act_dim)
    out = {}
    for name, (widths, K) in sizes.items():
        P = sum(i * o + o for i, o in zip(widths[:-1], widths[1:]))
        for part in ("params", "target", "adam.M", "adam.V"):
            out[f"{name}.{part}"] = (K, P)
        out[f"{name}.adam.t"] = ()
    out["updates"] = ()
    return out


# ---- writing ------------------------------------------------------------------------------------
def save(path, arrays: dict, config: TrainConfig, meta: dict | None = None,
         compress: bool = True) -> Path:
    """Write ``arrays`` (name -> ndarray), the config and ``meta`` (JSON-able) to ``path``, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    payload["format_version"] = np.array(FORMAT_VERSION)
    payload["config_json"] = np.array(config_to_json(config))
    # strict JSON: a NaN (e.g. a loss not yet measured) is written as null
    payload["meta_json"] = np.array(json.dumps(finite_or_none(meta or {}), sort_keys=True, allow_nan=False))
    # cli.write_atomic: a temporary file beside the target (O_EXCL | O_NOFOLLOW), fsync, then
    # os.replace (atomic on POSIX); a symlink or a folder at ``path`` is refused
    write_atomic(path, lambda f: (np.savez_compressed if compress else np.savez)(f, **payload))
    return path


def clean_temporaries(folder) -> list:
    """Remove the temporary files that writers killed mid-write left in ``folder``
    (``.*.tmp.npz``); returns their paths. Call it only while no other writer uses the folder."""
    removed = []
    for p in Path(folder).glob(".*.tmp.npz"):
        if p.is_file() or p.is_symlink():
            p.unlink()
            removed.append(p)
    return removed


# ---- reading ------------------------------------------------------------------------------------
#: what NumPy's .npy reader may raise on a damaged header or body (a garbage header: ValueError,
#: SyntaxError or tokenize's TokenError; a huge integer in it; a truncated member): any of them
#: becomes one ValueError naming the file and the member
_NPY_ERRORS = (Exception,)


def _unreadable(z: zipfile.ZipFile, info: zipfile.ZipInfo, e: Exception) -> ValueError:
    return ValueError(f"checkpoint {z.filename}: member {info.filename[:-4]!r} is not a readable "
                      f".npy array ({type(e).__name__}: {str(e)[:160]})")


def _header(z: zipfile.ZipFile, info: zipfile.ZipInfo):
    """(shape, dtype) from the .npy header of member ``info``, reading only the header."""
    try:
        with z.open(info) as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise ValueError(f"unsupported .npy version {version}")
    except _NPY_ERRORS as e:
        raise _unreadable(z, info, e) from None
    return shape, dtype


def _read(z: zipfile.ZipFile, info: zipfile.ZipInfo) -> np.ndarray:
    try:
        with z.open(info) as f:
            return np.lib.format.read_array(f, allow_pickle=False)
    except _NPY_ERRORS as e:
        raise _unreadable(z, info, e) from None


def _text(z: zipfile.ZipFile, members: dict, name: str, path) -> str:
    info = members.get(name)
    if info is None:
        raise ValueError(f"checkpoint {path} has no {name}: not a formation_np checkpoint")
    if info.file_size > MAX_META_BYTES:
        raise ValueError(f"checkpoint {path}: {name} declares {info.file_size} bytes, more than "
                         f"the {MAX_META_BYTES} a configuration may hold")
    shape, dtype = _header(z, info)
    if shape != () or dtype.kind != "U":
        raise ValueError(f"checkpoint {path}: {name} must be a text scalar, got {dtype} {shape}")
    return str(_read(z, info))


def _check_meta(meta, path) -> None:
    if not isinstance(meta, dict):
        raise ValueError(f"checkpoint {path}: meta_json must be a JSON object")
    from formation_np.world.scenario import MAX_ROBOTS
    for key, low, high in (("n_agents", 2, MAX_ROBOTS), ("obs_dim", 1, 16 * MAX_ROBOTS),
                           ("transitions", 0, None), ("episodes", 0, None), ("seed", 0, None)):
        if key in meta:
            v = meta[key]
            if not isinstance(v, int) or isinstance(v, bool) or v < low or (high and v > high):
                raise ValueError(f"checkpoint {path}: meta {key!r} must be an integer in "
                                 f"[{low}, {high or 'inf'}], got {v!r}"[:300])
    for key in ("rng_state", "best", "eval", "deployed_with"):
        if key in meta and meta[key] is not None and not isinstance(meta[key], dict):
            raise ValueError(f"checkpoint {path}: meta {key!r} must be a JSON object")


def load(path, extra: dict | None = None):
    """Read a checkpoint; returns ``(arrays, config, meta)``. Raises ValueError if unusable.

    The arrays read are the learner's (:func:`learner_shapes`; a policy-only file holds just
    ``actors.params``) and those named in ``extra``: name -> (shape, kinds), ``shape`` a tuple
    whose None entries are free (bounded by ``MAX_TOTAL_BYTES``), ``kinds`` the allowed dtype
    kinds ("f" float32/float64, "i" integer, "b" bool). Arrays absent from the file are absent
    from the result (the caller says whether that matters); unknown members are not read.
    """
    path = Path(path)
    if not path.is_file():
        what = ("does not exist" if not path.exists() else
                "is not a regular file (a folder, FIFO or device): give a .npz checkpoint file")
        raise ValueError(f"checkpoint {path} {what}")
    try:
        with zipfile.ZipFile(path) as z:
            return _load(z, path, extra or {})
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, NotImplementedError, KeyError,
            RuntimeError) as e:
        raise ValueError(f"checkpoint {path} is not a readable .npz file (truncated or damaged: "
                         f"{type(e).__name__}: {e})") from None


def _load(z: zipfile.ZipFile, path: Path, extra: dict):
    names = [i.filename for i in z.infolist()]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:                              # zipfile would silently read the last of each
        raise ValueError(f"checkpoint {path} holds the member {dup[0]!r} twice: a damaged or "
                         "crafted file")
    members = {i.filename[:-4]: i for i in z.infolist() if i.filename.endswith(".npy")}
    if "format_version" not in members:
        raise ValueError(f"checkpoint {path} has no format_version: not a formation_np checkpoint")
    info = members["format_version"]
    shape, dtype = _header(z, info)
    if shape != () or dtype.kind not in "iu" or info.file_size > 1024:
        raise ValueError(f"checkpoint {path}: format_version must be an integer scalar")
    version = int(_read(z, info))
    if version not in READABLE_VERSIONS:
        raise ValueError(f"checkpoint {path} has format version {version}; this formation_np "
                         f"reads versions {', '.join(map(str, READABLE_VERSIONS))}")
    try:
        config = config_from_json(_text(z, members, "config_json", path))
    except (TypeError, ValueError, AttributeError) as e:
        raise ValueError(f"checkpoint {path} has an unreadable configuration ({e})") from None
    try:
        meta = json.loads(_text(z, members, "meta_json", path))
    except ValueError as e:
        raise ValueError(f"checkpoint {path} has unreadable metadata ({e})") from None
    _check_meta(meta, path)
    specs = {}
    if all(k in meta for k in learners.get(config.learner).size_keys):
        shapes = learner_shapes(config, meta.get("n_agents"), meta["obs_dim"])
        # the learner this file describes is built before its arrays go in: bound its memory
        numbers = sum(int(np.prod(v, dtype=object)) for v in shapes.values())
        check_memory(2 * numbers * np.dtype(config.dtype).itemsize, f"checkpoint {path}'s learner")
    else:       # no sizes to check against: the shapes are checked when the arrays are loaded
        shapes = {f"{n}.{p}": (None, None) if k == "f" else () for n in NETWORKS
                  for p, k in _LEARNER_KINDS.items()}
        shapes["updates"] = ()
    for name, shape in shapes.items():
        part = name.split(".", 1)[1] if "." in name else name
        specs[name] = (shape, _LEARNER_KINDS.get(part, "i"))
    if version == 1:            # Algorithm 1's moments m, v under their old names
        for name in list(specs):
            net, _, part = name.partition(".")
            if part in _FORMAT_1.values():
                old = next(k for k, v in _FORMAT_1.items() if v == part)
                specs[f"{net}.{old}"] = specs.pop(name)
    specs.update(extra)
    total, data = 0, {}
    for name, (want, kinds) in specs.items():
        info = members.get(name)
        if info is None:
            continue
        shape, dtype = _header(z, info)
        bad_dtype = dtype.kind not in kinds or (dtype.kind == "f" and dtype.itemsize not in (4, 8)) \
            or dtype.hasobject
        if bad_dtype:
            allowed = {"f": "float32/float64", "i": "integer", "b": "bool"}
            raise ValueError(f"checkpoint {path}: array {name!r} has dtype {dtype}; expected "
                             f"{' or '.join(allowed.get(k, k) for k in kinds)}")
        if len(shape) != len(want) or any(w is not None and s != w for s, w in zip(shape, want)):
            raise ValueError(f"checkpoint {path}: array {name!r} has shape {shape}, this "
                             f"configuration needs {tuple('any' if w is None else w for w in want)}")
        nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
        total += nbytes
        if nbytes > info.file_size or total > MAX_TOTAL_BYTES:
            raise ValueError(f"checkpoint {path}: array {name!r} declares {nbytes} bytes "
                             f"({'more than its member holds' if nbytes > info.file_size else 'beyond the bound of ' + str(MAX_TOTAL_BYTES)})")
        if info.file_size > BOMB_BYTES and info.file_size > BOMB_RATIO * info.compress_size:
            raise ValueError(f"checkpoint {path}: member {name!r} would inflate {info.file_size} "
                             f"bytes from {info.compress_size} (a zip bomb; trained weights and "
                             f"replays compress by far less than {BOMB_RATIO}x)")
        if info.file_size > nbytes + 65536:             # the .npy header is a few hundred bytes
            raise ValueError(f"checkpoint {path}: member {name!r} declares {info.file_size} bytes "
                             f"for an array of {nbytes}")
        a = _read(z, info)
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ValueError(f"checkpoint {path}: array {name!r} contains NaN or inf")
        if name in ("actors.params", "actors.target") and a.size and np.abs(a).max() > MAX_WEIGHT:
            raise ValueError(f"checkpoint {path}: array {name!r} holds a weight of magnitude "
                             f"{float(np.abs(a).max()):.3g}, beyond {MAX_WEIGHT:.0e}: trained "
                             "weights stay far below (a damaged or crafted file)")
        if a.dtype.kind in "iu" and a.size and a.min() < 0:
            raise ValueError(f"checkpoint {path}: array {name!r} holds a negative count")
        data[name] = a
    return data, config, meta


#: the EnvConfig settings a policy may be deployed with that its training did not use
#: (:func:`export_policy`'s ``env``): any other change would alter what the actor observes or
#: what its output means, and the file would be unusable or silently wrong
DEPLOYMENT_SETTINGS = ("error_clip",)


def export_policy(src, dst, env: dict | None = None) -> Path:
    """Write only the deployed actors of checkpoint ``src`` to ``dst`` (a small file to ship):
    the target actors if ``config.deploy_target_actor``, else the live ones (a policy file's
    own actor if ``src`` is one). ``env``: the :data:`DEPLOYMENT_SETTINGS` the policy is deployed
    with (e.g. ``{"error_clip": 0.75}``, the look-ahead), written into the file's configuration
    (the world ``evaluate`` then builds for it) and listed in its meta as ``"deployed_with"``."""
    if Path(dst).exists() and Path(src).exists() and Path(dst).resolve() == Path(src).resolve():
        raise ValueError(f"dst {dst} is the checkpoint it exports from: give another file")
    arrays, config, meta = load(src)
    key = deployed_key(config)
    if key not in arrays and not any(k.startswith("critics.") for k in arrays):
        key = "actors.params"                        # a policy file: its one actor is the deployed one
    if key not in arrays:
        raise ValueError(f"checkpoint {src} has no array {key!r}")
    if env:
        if not isinstance(env, dict):
            raise TypeError(f"env must be a dict of EnvConfig settings, got {type(env).__name__}")
        other = sorted(set(map(str, env)) - set(DEPLOYMENT_SETTINGS))
        if other:
            raise ValueError(f"env: only {', '.join(DEPLOYMENT_SETTINGS)} may change at deployment "
                             f"(a change of {', '.join(other)} would alter what the policy observes or "
                             "what its output means)")
        try:
            env = {k: v.item() if isinstance(v, np.generic) else v for k, v in env.items()}   # JSON-able
            config = config.replace(env=env)
        except (TypeError, ValueError) as e:
            raise ValueError(f"env: {e}") from None
        meta = {**meta, "deployed_with": {**(meta.get("deployed_with") or {}), **env}}
    return save_policy(dst, arrays[key], config, meta)


def save_policy(dst, actor: np.ndarray, config: TrainConfig, meta: dict) -> Path:
    """Write a policy file: the deployed actor (K, P) alone, as float32, with the config and the
    sizes, evaluation and seed of ``meta`` (what :func:`export_policy` and an averaged actor ship)."""
    keep = {"actors.params": np.asarray(actor).astype(np.float32)}
    return save(dst, keep, config, {k: meta[k] for k in ("n_agents", "obs_dim", "eval", "seed", "deployed_with")
                                    if k in meta})
