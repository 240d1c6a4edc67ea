"""Readers and writers: NPZ and HDF5 in the D4RL flat layout, and local Minari datasets.

Locations: a path ending in ``.npz``, ``.h5`` or ``.hdf5``; ``minari:<dataset id>`` (looked up
under ``MINARI_DATASETS_PATH`` or ``~/.minari/datasets``); ``minari:<path>`` or a directory
holding a Minari dataset. Every write goes to a temporary name beside the target first and is
then renamed over it, so a failed write never leaves a half file and the input is never touched.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import tempfile
import warnings
import zipfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from rewardprop.data.transitions import CORE_KEYS, ArrayLayout, Transitions
from rewardprop.errors import InputError

Format = Literal["npz", "hdf5", "minari"]
_SUFFIXES: dict[str, Format] = {".npz": "npz", ".h5": "hdf5", ".hdf5": "hdf5"}
REQUIRED_KEYS = ("observations", "actions", "rewards")


@dataclass(frozen=True)
class Location:
    """Where a dataset lives: a file, or a Minari dataset by id or by directory."""

    format: Format
    path: Path | None = None
    dataset_id: str | None = None

    def __str__(self) -> str:
        if self.format == "minari":
            return f"minari:{self.dataset_id or self.path}"
        return str(self.path)


def parse_location(text: str | Path, field: str = "path") -> Location:
    """Decide the format from the suffix or the ``minari:`` prefix."""
    s = str(text)
    if s.startswith("minari:"):
        rest = s.removeprefix("minari:")
        if not rest:
            raise InputError(field, "'minari:' without a dataset id", "write minari:<id>")
        p = Path(rest)
        if p.is_dir() or rest.startswith(("/", ".")):
            return Location("minari", path=p)
        return Location("minari", dataset_id=rest)
    p = Path(s)
    if p.suffix.lower() in _SUFFIXES:
        return Location(_SUFFIXES[p.suffix.lower()], path=p)
    if p.is_dir() and ((p / "metadata.json").exists() or (p / "data" / "metadata.json").exists()):
        return Location("minari", path=p)
    raise InputError(
        field,
        f"cannot tell the format of {s!r}",
        "use a .npz, .h5 or .hdf5 file, or minari:<dataset id>",
    )


# ------------------------------------------------------------------------------------------
# flat arrays <-> Transitions


def transitions_from_arrays(
    arrays: Mapping[str, np.ndarray],
    metadata: Mapping[str, Any] | None = None,
    observation_fields: tuple[tuple[str, int], ...] | None = None,
) -> Transitions:
    """Build a validated record from flat D4RL arrays; unknown keys go to ``extras``."""
    missing = [k for k in REQUIRED_KEYS if k not in arrays]
    if missing:
        raise InputError(
            missing[0],
            f"required key missing (have {sorted(arrays)})",
            "store observations, actions and rewards (NaN where missing) in the D4RL layout",
        )
    obs = np.asarray(arrays["observations"])
    n = obs.shape[0] if obs.ndim else 0
    layouts = {
        k: ArrayLayout(np.asarray(arrays[k]).dtype, np.asarray(arrays[k]).shape)
        for k in (*CORE_KEYS, "labelled")
        if k in arrays
    }
    flags = {}
    for key in ("terminals", "timeouts"):
        if key in arrays:
            flags[key] = arrays[key]
        else:
            flags[key] = np.zeros(n, dtype=bool)
    if "terminals" not in arrays and "timeouts" not in arrays and n:
        # no episode flags: the whole file is one episode that ends with the last row
        flags["timeouts"][-1] = True
    extras = {k: v for k, v in arrays.items() if k not in CORE_KEYS and k != "labelled"}
    return Transitions(
        observations=obs,
        actions=arrays["actions"],
        rewards=arrays["rewards"],
        terminals=flags["terminals"],
        timeouts=flags["timeouts"],
        next_observations=arrays.get("next_observations"),
        labelled=arrays.get("labelled"),
        extras=extras,
        observation_fields=observation_fields,
        layouts=layouts,
        metadata=dict(metadata or {}),
    )


def _restore(arr: np.ndarray, layout: ArrayLayout | None) -> np.ndarray:
    if layout is None:
        return np.asarray(arr)
    out = np.asarray(arr)
    if out.size == int(np.prod(layout.shape)):
        out = out.reshape(layout.shape)
    if out.dtype != layout.dtype:
        out = out.astype(layout.dtype)
    return out


def arrays_from_transitions(t: Transitions) -> dict[str, np.ndarray]:
    """Flat arrays in the source's dtypes and shapes (rewards as float; ``labelled`` added)."""
    lay = t.layouts
    out: dict[str, np.ndarray] = {}
    present = set(lay) if lay else set(CORE_KEYS)
    out["observations"] = _restore(t.observations, lay.get("observations"))
    out["actions"] = _restore(t.actions, lay.get("actions"))
    rew_layout = lay.get("rewards")
    if rew_layout is not None and rew_layout.dtype.kind != "f":
        # integer rewards cannot hold inferred values or NaN: write them as float64
        rew_layout = ArrayLayout(np.dtype(np.float64), rew_layout.shape)
    out["rewards"] = _restore(t.rewards, rew_layout)
    for key in ("terminals", "timeouts"):
        if key in present or not lay:
            out[key] = _restore(getattr(t, key), lay.get(key))
    if t.next_observations is not None:
        out["next_observations"] = _restore(t.next_observations, lay.get("next_observations"))
    out["labelled"] = np.array(t.labelled_mask, dtype=bool)
    for key, value in t.extras.items():
        out[key] = np.asarray(value)
    return out


# ------------------------------------------------------------------------------------------
# atomic writes


@contextlib.contextmanager
def _atomic_path(target: Path, is_dir: bool = False) -> Iterator[Path]:
    target = target.resolve()
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    tmp = tmp_dir / target.name
    try:
        yield tmp
        if is_dir and target.exists():
            old = tmp_dir / ".old"
            os.replace(target, old)
            os.replace(tmp, target)
        else:
            os.replace(tmp, target)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)


def atomic_path(target: str | Path) -> contextlib.AbstractContextManager[Path]:
    """A temporary path beside ``target`` that is renamed over it when the block succeeds
    (and removed when it fails), for writers that need a file name (e.g. d3rlpy's ``save``)."""
    return _atomic_path(Path(target))


# ------------------------------------------------------------------------------------------
# NPZ


def _read_npz(path: Path) -> Transitions:
    # memory-mapped: a large file costs no memory until its columns are used
    return transitions_from_arrays(read_arrays_npz(path, "IN", mmap=True))


def _write_npz(arrays: Mapping[str, np.ndarray], path: Path) -> None:
    # a fixed timestamp per member so the same arrays give the same bytes (np.savez stamps now)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for key in sorted(arrays):
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(arrays[key]), allow_pickle=False)
            zf.writestr(info, buf.getvalue())


# ------------------------------------------------------------------------------------------
# HDF5


def _read_hdf5(path: Path) -> Transitions:
    import h5py

    arrays: dict[str, np.ndarray] = {}
    attrs: dict[str, dict[str, Any]] = {}
    try:
        with h5py.File(path, "r") as f:

            def visit(name: str, obj: Any) -> None:
                if isinstance(obj, h5py.Dataset):
                    arrays[name] = obj[()]
                if obj.attrs:
                    attrs[name] = dict(obj.attrs)

            if f.attrs:
                attrs[""] = dict(f.attrs)
            f.visititems(visit)
    except OSError as exc:
        raise InputError(
            "path", f"cannot read {path} as HDF5: {exc}", "give a valid HDF5 file"
        ) from exc
    return transitions_from_arrays(arrays, metadata={"hdf5_attrs": attrs})


def _write_hdf5(arrays: Mapping[str, np.ndarray], path: Path, attrs: Mapping[str, Any]) -> None:
    import h5py

    with h5py.File(path, "w", track_order=True) as f:
        for key in sorted(arrays):
            f.create_dataset(key, data=np.asarray(arrays[key]), track_times=False)
        for name, values in attrs.items():
            obj = f if name == "" else f.get(name)
            if obj is None:
                obj = f.require_group(name)
            for k, v in values.items():
                obj.attrs[k] = v


# ------------------------------------------------------------------------------------------
# Minari


def _minari_root(loc: Location) -> Path:
    if loc.path is not None:
        p = loc.path
        return p if (p / "data").is_dir() or not (p / "metadata.json").exists() else p.parent
    from minari.storage import get_dataset_path

    return Path(get_dataset_path(loc.dataset_id))


def _flatten_space_obs(obs: Any, space: Any, prefix: str = "") -> list[tuple[str, np.ndarray]]:
    import gymnasium as gym

    if isinstance(space, gym.spaces.Dict):
        out: list[tuple[str, np.ndarray]] = []
        for key, sub in space.spaces.items():
            out.extend(_flatten_space_obs(obs[key], sub, f"{prefix}{key}/"))
        return out
    arr = np.asarray(obs)
    return [(prefix.rstrip("/") or "observation", arr.reshape(arr.shape[0], -1))]


def _read_minari(loc: Location) -> Transitions:
    try:
        import minari
    except ImportError as exc:
        raise InputError(
            "path",
            "reading Minari datasets needs the minari package",
            "pip install 'rewardprop[minari]'",
        ) from exc
    root = _minari_root(loc)
    if not (root / "data").is_dir():
        raise InputError(
            "path",
            f"no local Minari dataset at {root}",
            "check the id (minari list local) or MINARI_DATASETS_PATH; downloads are not made",
        )
    try:
        ds = minari.MinariDataset(root / "data")
    except Exception as exc:  # minari raises bare errors for broken folders
        raise InputError("path", f"cannot open Minari dataset {root}: {exc}", "repair it") from exc
    obs_space = ds.spec.observation_space
    chunks: dict[str, list[np.ndarray]] = {}
    fields: tuple[tuple[str, int], ...] | None = None

    def add(key: str, value: np.ndarray) -> None:
        chunks.setdefault(key, []).append(value)

    for ep in ds.iterate_episodes():
        parts = _flatten_space_obs(ep.observations, obs_space)
        if len(parts) > 1 or fields is not None:
            fields = tuple((name, arr.shape[1]) for name, arr in parts)
        flat = np.concatenate([arr for _, arr in parts], axis=1)
        n = len(ep.rewards)
        add("observations", flat[:-1])
        add("next_observations", flat[1:])
        add("actions", np.asarray(ep.actions).reshape(n, -1))
        add("rewards", np.asarray(ep.rewards))
        add("terminals", np.asarray(ep.terminations))
        add("timeouts", np.asarray(ep.truncations))
        for key, value in _flatten_infos(ep.infos or {}):
            if len(value) == n + 1:
                add(f"infos/{key}", value[1:])
                add(f"infos_reset/{key}", value[:1])
            elif len(value) == n:
                add(f"infos/{key}", value)
    if not chunks:
        raise InputError(
            "path", f"Minari dataset {root} has no episodes", "give a non-empty dataset"
        )
    arrays = {k: np.concatenate(v) for k, v in chunks.items()}
    labelled = arrays.pop("infos/labelled", None)
    arrays.pop("infos_reset/labelled", None)
    if labelled is not None:
        arrays["labelled"] = labelled.astype(bool)
    meta = {
        "minari_observation_space": obs_space,
        "minari_action_space": ds.spec.action_space,
        "minari_dataset_id": ds.spec.dataset_id,
        "minari_info": {
            key: getattr(ds.spec, key, None)
            for key in ("algorithm_name", "author", "author_email", "code_permalink", "description")
        },
    }
    t = transitions_from_arrays(arrays, metadata=meta, observation_fields=fields)
    return t


def _flatten_infos(infos: Mapping[str, Any], prefix: str = "") -> list[tuple[str, np.ndarray]]:
    out: list[tuple[str, np.ndarray]] = []
    for key, value in infos.items():
        if isinstance(value, Mapping):
            out.extend(_flatten_infos(value, f"{prefix}{key}/"))
        else:
            out.append((f"{prefix}{key}", np.asarray(value)))
    return out


def _unflatten_obs(flat: np.ndarray, t: Transitions, space: Any) -> Any:
    import gymnasium as gym

    if not isinstance(space, gym.spaces.Dict):
        return flat.reshape((flat.shape[0], *space.shape)).astype(space.dtype)
    widths = dict(t.observation_fields or ())
    start = 0
    result: dict[str, Any] = {}

    def fill(sp: Any, prefix: str, target: dict[str, Any]) -> None:
        nonlocal start
        for key, sub in sp.spaces.items():
            name = f"{prefix}{key}"
            if isinstance(sub, gym.spaces.Dict):
                target[key] = {}
                fill(sub, f"{name}/", target[key])
            else:
                w = widths.get(name, int(np.prod(sub.shape)))
                target[key] = flat[:, start : start + w].reshape((flat.shape[0], *sub.shape))
                target[key] = target[key].astype(sub.dtype)
                start += w

    fill(space, "", result)
    return result


def _write_minari(t: Transitions, loc: Location) -> None:
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    if t.next_observations is None:
        raise InputError(
            "next_observations",
            "Minari episodes need next observations to store the final state",
            "write to .npz or .h5 instead, or add next_observations",
        )
    obs_space = t.metadata.get("minari_observation_space")
    act_space = t.metadata.get("minari_action_space")
    obs_dtype, act_dtype = t.observations.dtype, t.actions.dtype
    if obs_space is None and t.observation_fields:
        # a list of pairs keeps the keys in their (native) order; a dict would be sorted
        obs_space = gym.spaces.Dict(
            [
                (name, gym.spaces.Box(-np.inf, np.inf, (width,), dtype=obs_dtype))
                for name, width in t.observation_fields
            ]
        )
    if obs_space is None:
        obs_space = gym.spaces.Box(-np.inf, np.inf, (t.obs_dim,), dtype=obs_dtype)
    if act_space is None:
        act_space = gym.spaces.Box(-np.inf, np.inf, (t.act_dim,), dtype=act_dtype)
    ids = t.episode_ids()
    bounds = np.flatnonzero(np.diff(ids)) + 1
    starts = np.r_[0, bounds]
    stops = np.r_[bounds, len(t)]
    infos_keys = [k.removeprefix("infos/") for k in t.extras if k.startswith("infos/")]
    reset_rows = {
        k: np.asarray(t.extras[f"infos_reset/{k}"])
        for k in infos_keys
        if f"infos_reset/{k}" in t.extras
    }
    buffers = []
    for e, (a, b) in enumerate(zip(starts, stops, strict=True)):
        flat = np.concatenate([t.observations[a:b], t.next_observations[b - 1 : b]])
        infos: dict[str, Any] = {}
        for k in infos_keys:
            step = np.asarray(t.extras[f"infos/{k}"])[a:b]
            first = reset_rows[k][e : e + 1] if k in reset_rows else step[:1]
            _set_path(infos, k, np.concatenate([first, step]))
        lab = t.labelled_mask[a:b]
        infos["labelled"] = np.concatenate([lab[:1], lab])
        buffers.append(
            EpisodeBuffer(
                observations=_unflatten_obs(flat, t, obs_space),
                actions=np.asarray(t.actions[a:b])
                .reshape((b - a, *act_space.shape))
                .astype(act_space.dtype),
                rewards=np.asarray(t.rewards[a:b], dtype=np.float64),
                terminations=np.asarray(t.terminals[a:b]),
                truncations=np.asarray(t.timeouts[a:b]),
                infos=infos,
            )
        )
    if loc.dataset_id is not None:
        from minari.storage import get_dataset_path

        target = Path(get_dataset_path(loc.dataset_id))
        dataset_id = loc.dataset_id
    else:
        assert loc.path is not None
        target = loc.path
        dataset_id = str(t.metadata.get("minari_dataset_id", "rewardprop/dataset-v0"))
    with _atomic_path(target, is_dir=True) as tmp:
        old = os.environ.get("MINARI_DATASETS_PATH")
        staging = tmp.parent / "staging"
        os.environ["MINARI_DATASETS_PATH"] = str(staging)
        try:
            meta = t.metadata.get("minari_info", {})
            with warnings.catch_warnings():
                # there is no evaluation env for a dataset read from a file
                warnings.filterwarnings("ignore", message=".*eval_env.*is set to None")
                warnings.filterwarnings("ignore", message="env_spec is None")
                _create_minari(
                    dataset_id,
                    buffers,
                    observation_space=obs_space,
                    action_space=act_space,
                    algorithm_name=meta.get("algorithm_name") or "rewardprop",
                    author=meta.get("author") or "rewardprop",
                    author_email=meta.get("author_email") or "unknown",
                    code_permalink=meta.get("code_permalink") or "unknown",
                    description=meta.get("description")
                    or "Rewards filled by rewardprop (TRAIN); see the 'labelled' info key.",
                )
        finally:
            if old is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = old
        os.replace(staging / dataset_id, tmp)


def _create_minari(dataset_id: str, buffers: list[Any], **kwargs: Any) -> None:
    import minari

    minari.create_dataset_from_buffers(dataset_id, buffers, **kwargs)


def _set_path(d: dict[str, Any], path: str, value: Any) -> None:
    parts = path.split("/")
    for p in parts[:-1]:
        d = d.setdefault(p, {})
    d[parts[-1]] = value


# ------------------------------------------------------------------------------------------
# public API


def read_dataset(source: str | Path | Location) -> Transitions:
    """Read a dataset from a file or a local Minari dataset."""
    loc = source if isinstance(source, Location) else parse_location(source, "IN")
    if loc.format == "minari":
        return _read_minari(loc)
    assert loc.path is not None
    if not loc.path.exists():
        raise InputError("IN", f"{loc.path} does not exist", "check the path")
    if loc.format == "npz":
        return _read_npz(loc.path)
    return _read_hdf5(loc.path)


def write_dataset(t: Transitions, target: str | Path | Location) -> Location:
    """Write atomically (temporary name, then rename); returns where it went."""
    loc = target if isinstance(target, Location) else parse_location(target, "OUT")
    if loc.format == "minari":
        _write_minari(t, loc)
        return loc
    assert loc.path is not None
    arrays = arrays_from_transitions(t)
    attrs = {name: dict(values) for name, values in t.metadata.get("hdf5_attrs", {}).items()}
    task = t.metadata.get("task")
    with _atomic_path(loc.path) as tmp:
        if loc.format == "npz":
            if task is not None and "task" not in arrays:
                # NPZ has no attributes: the task id (for `--factors preset`) is a 0-d string
                arrays["task"] = np.array(str(task))
            _write_npz(arrays, tmp)
        else:
            if task is not None:
                attrs.setdefault("", {})["task"] = str(task)
            _write_hdf5(arrays, tmp, attrs)
    return loc


def write_arrays_npz(arrays: Mapping[str, np.ndarray], path: str | Path) -> None:
    """Write plain arrays to an NPZ file atomically and reproducibly."""
    with _atomic_path(Path(path)) as tmp:
        _write_npz(arrays, tmp)


def write_text(path: str | Path, text: str) -> None:
    """Write a text file atomically."""
    with _atomic_path(Path(path)) as tmp:
        tmp.write_text(text)


#: members at least this large are memory-mapped when the NPZ stores them uncompressed
MMAP_MIN_BYTES = 1 << 20


def read_arrays_npz(
    path: str | Path, field: str = "path", mmap: bool = False
) -> dict[str, np.ndarray]:
    """Read plain arrays from an NPZ file, with a clear error when it cannot be read.

    With ``mmap``, every large member stored uncompressed (as rewardprop and ``np.savez``
    write them) is a read-only ``np.memmap`` into the file: nothing is read until used, and
    the pages stay reclaimable by the OS, so a dataset larger than memory can be opened and
    only the columns the graph needs are ever loaded. Compressed members are read normally.
    """
    try:
        if mmap:
            return _mmap_npz(Path(path))
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(field, f"cannot read {path} as NPZ: {exc}", "give a valid .npz") from exc


def _mmap_npz(path: Path) -> dict[str, np.ndarray]:
    import struct

    fmt = np.lib.format
    out: dict[str, np.ndarray] = {}
    with zipfile.ZipFile(path) as zf, path.open("rb") as fh:
        for info in zf.infolist():
            key = info.filename.removesuffix(".npy")
            if info.compress_type != zipfile.ZIP_STORED or info.file_size < MMAP_MIN_BYTES:
                with zf.open(info) as member:
                    out[key] = fmt.read_array(member, allow_pickle=False)
                continue
            fh.seek(info.header_offset)
            local = fh.read(30)  # the local file header: its name and extra field lengths
            name_len, extra_len = struct.unpack("<HH", local[26:30])
            fh.seek(info.header_offset + 30 + name_len + extra_len)
            version = fmt.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = fmt.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, fortran, dtype = fmt.read_array_header_2_0(fh)
            else:
                with zf.open(info) as member:
                    out[key] = fmt.read_array(member, allow_pickle=False)
                continue
            if dtype.hasobject:
                raise ValueError(f"member {key!r} holds Python objects")
            out[key] = np.memmap(
                path,
                dtype=dtype,
                mode="r",
                offset=fh.tell(),
                shape=shape,
                order="F" if fortran else "C",
            )
    return out
