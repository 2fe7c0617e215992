"""HDF5 artifacts: one file per pipeline hop, self-describing and written atomically.

Every artifact carries three root attributes:

* ``stage``: the stage that wrote it (``"project"``, ``"render"``, ...),
* ``schema_version``: an integer bumped whenever the layout of that stage's file changes,
* ``params``: the writer's parameters as JSON, so a file says how it was made.

Readers name the stage (and version) they expect; a file from another stage, another schema version, a missing
file or a missing dataset is refused with an :class:`ArtifactError` naming the file.

Files are written to ``<name>.tmp`` and renamed into place only once complete, so a crashed or interrupted stage
never leaves a half-written artifact that a later run could mistake for a finished one.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any, Iterator, Mapping

import h5py
import numpy as np

from pointgs_stages import numerics
from pointgs_stages.errors import ArtifactError

#: Current schema version of each stage's artifact. Bump a stage's entry when its layout changes.
SCHEMA_VERSIONS: dict[str, int] = {
    "ingest": 1,
    "ingest_gt": 1,
    "partition": 1,
    "project": 1,
    "render": 1,
    "segment": 1,
    "distill": 1,
    "cluster": 1,
    "align": 2,  # 2: no labels (transfer reads them from gaussian_labels.h5); the alignment needs no clustering
    "transfer": 1,
    "group": 1,
    "baseline": 1,
}


def _to_attr(value: Any) -> Any:
    """Converts a Python value into something h5py stores as an attribute (dicts/lists become JSON)."""
    if isinstance(value, (dict, list, tuple)):
        return json.dumps(value)
    if value is None:
        return "null"
    return value


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yields a temporary sibling path and renames it onto ``path`` only if the block succeeds.

    Args:
        path: final destination of the file.

    Yields:
        The temporary path to write to (``<path>.tmp``). On an exception it is removed and nothing appears at
        ``path``.
    """
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(final.name + ".tmp")
    if tmp.exists():
        tmp.unlink()
    try:
        yield tmp
        os.replace(tmp, final)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise


def _chunks(array: np.ndarray) -> tuple[int, ...] | bool:
    """Chunk shape of a compressed dataset: one leading-axis entry per chunk for per-view image stacks.

    Readers take one view at a time (the segment stage opens the file per view): with h5py's automatic chunks (10 x
    32 x 32 for 150 views of 256 x 256) every view read decompresses the chunks of ten views. Stacks whose entries
    are small (``world_to_camera``) or huge keep h5py's choice.
    """
    if array.ndim >= 3 and array.shape[0] > 0:
        entry_bytes = array.nbytes // array.shape[0]
        if 64 * 1024 <= entry_bytes <= 4 * 1024 * 1024:
            return (1, *array.shape[1:])
    return True


def write_h5(
    path: str | os.PathLike,
    stage: str,
    datasets: Mapping[str, Any],
    params: Mapping[str, Any] | None = None,
    attrs: Mapping[str, Any] | None = None,
    compression: str | None = "gzip",
) -> Path:
    """Writes an artifact atomically.

    Args:
        path: destination ``.h5`` file.
        stage: name of the writing stage; must be a key of :data:`SCHEMA_VERSIONS`.
        datasets: name -> array. Names may contain ``/`` to create groups (``"scenes/room_1/pred"``). Arrays of
            more than 1 KiB are gzip-compressed at level 1 (chunked) unless ``compression`` is None: against
            h5py's default 4, about the same size, written and read faster (docs/PERFORMANCE.md, "Figures behind
            the code").
        params: the stage's parameters, stored as JSON in the ``params`` attribute.
        attrs: extra root attributes (dicts and lists are stored as JSON strings).
        compression: h5py compression filter for large arrays ("gzip" at level 1; another filter at its default).

    Returns:
        The final path.
    """
    if stage not in SCHEMA_VERSIONS:
        raise ValueError(f"unknown stage {stage!r}; known: {sorted(SCHEMA_VERSIONS)}")
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["stage"] = stage
            f.attrs["schema_version"] = SCHEMA_VERSIONS[stage]
            f.attrs["params"] = json.dumps(dict(params or {}), sort_keys=True, default=str)
            f.attrs["numerics"] = numerics.STATE.describe()
            for key, value in (attrs or {}).items():
                f.attrs[key] = _to_attr(value)
            for name, value in datasets.items():
                array = np.asarray(value)
                big = array.nbytes > 1024 and array.ndim > 0 and compression is not None
                level = 1 if big and compression == "gzip" else None
                f.create_dataset(name, data=array, compression=compression if big else None, compression_opts=level,
                                 chunks=_chunks(array) if big else None)  # fmt: skip
    return Path(path)


def _decode_attr(value: Any) -> Any:
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str) and value[:1] in "[{" or value == "null":
        try:
            return json.loads(value)
        except (TypeError, ValueError):
            return value
    if isinstance(value, np.generic):
        return value.item()
    return value


@contextlib.contextmanager
def open_h5(path: str | os.PathLike, stage: str | tuple[str, ...]) -> Iterator[h5py.File]:
    """Opens an artifact for reading after checking that it is what the caller expects.

    Use this for large artifacts that should be read lazily (e.g. one view at a time).

    Args:
        path: the ``.h5`` file.
        stage: the expected writing stage, or a tuple of acceptable stages.

    Yields:
        The open ``h5py.File``.

    Raises:
        ArtifactError: the file is missing, not HDF5, written by another stage, or of another schema version.
    """
    path = Path(path)
    stages = (stage,) if isinstance(stage, str) else tuple(stage)
    if not path.is_file():
        raise ArtifactError(f"{path}: file not found (expected the output of stage {stages[0]!r})")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ArtifactError(f"{path}: not a readable HDF5 file ({exc})") from exc
    with f:
        found = _decode_attr(f.attrs.get("stage", ""))
        if found not in stages:
            raise ArtifactError(f"{path}: written by stage {found!r}, expected {' or '.join(map(repr, stages))}")
        version = int(f.attrs.get("schema_version", -1))
        if version != SCHEMA_VERSIONS[found]:
            raise ArtifactError(
                f"{path}: schema version {version} of stage {found!r}, this code reads version "
                f"{SCHEMA_VERSIONS[found]}; rerun the stage to regenerate it"
            )
        yield f


def read_h5(
    path: str | os.PathLike, stage: str | tuple[str, ...], names: list[str] | None = None
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Reads datasets and root attributes of an artifact into memory.

    Args:
        path: the ``.h5`` file.
        stage: the expected writing stage (or tuple of stages).
        names: datasets to read; None reads every top-level dataset. A named dataset that is absent is an error.

    Returns:
        ``(datasets, attrs)``: name -> array, and the root attributes with JSON values decoded (``params`` is a
        dict).
    """
    with open_h5(path, stage) as f:
        if names is None:
            names = [k for k, v in f.items() if isinstance(v, h5py.Dataset)]
        data = {}
        for name in names:
            if name not in f:
                raise ArtifactError(f"{path}: dataset {name!r} missing (written by an incompatible version?)")
            data[name] = f[name][()]
        attrs = {k: _decode_attr(v) for k, v in f.attrs.items()}
    return data, attrs
