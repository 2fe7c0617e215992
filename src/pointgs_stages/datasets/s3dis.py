"""S3DIS readers: the original Annotations text files, and the common preprocessed ``.npy`` layout.

Text layout (Stanford3dDataset_v1.2 and its _Aligned_Version)::

    root/Area_5/conferenceRoom_1/Annotations/chair_1.txt     one point a line: x y z r g b

The class of a point is the prefix of its Annotations file name (``chair_1`` -> ``chair``; ``stairs``, which occurs
in a few rooms, is folded into ``clutter`` as every S3DIS benchmark does). The room-level ``<room>.txt`` is not
needed. Preprocessed layout (Pointcept and others)::

    root/Area_5/conferenceRoom_1/coord.npy [N,3], color.npy [N,3] (0..255), segment.npy [N] (S3DIS class ids)
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from pointgs_stages.datasets.scene import S3DIS_CLASSES, Scene, check_points, remap_labels
from pointgs_stages.errors import InputError


#: Annotation classes that are folded into another class.
CLASS_ALIASES = {"stairs": "clutter"}

_SCENE_ID = re.compile(r"^(Area_\d+)_(.+)$")


def room_dir(root: Path, scene_id: str) -> Path:
    """``root/Area_X/<room>`` of a scene id ``Area_X_<room>``."""
    match = _SCENE_ID.match(scene_id)
    if not match:
        raise InputError(f"{root}: {scene_id!r} is not an S3DIS scene id (expected Area_<n>_<room>)")
    path = Path(root) / match.group(1) / match.group(2)
    if not path.is_dir():
        raise InputError(f"{path}: S3DIS room folder of scene {scene_id!r} not found")
    return path


def annotation_class(path: Path) -> str:
    """The class of an Annotations file: ``chair_12.txt`` -> ``chair`` (aliases applied)."""
    name = path.stem
    prefix, _, suffix = name.rpartition("_")
    name = prefix if prefix and suffix.isdigit() else name
    return CLASS_ALIASES.get(name, name)


def read_points_txt(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Parses one ``x y z r g b`` text file.

    The fast path is pandas' C tokenizer; when it fails or the values are invalid, a line-by-line pass finds the first bad line so that the error names it.

    Args:
        path: the text file.

    Returns:
        ``(xyz, rgb)``: float32 positions [N, 3] and uint8 colours [N, 3].

    Raises:
        InputError: missing, empty or unreadable file, wrong column count, non-numeric value (stray characters
            included), NaN/inf coordinate or colour outside 0..255; names the file and line.
    """
    import pandas as pd

    if not path.is_file():
        raise InputError(f"{path}: file not found")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: file is empty")
    try:
        table = pd.read_csv(path, sep=r"\s+", header=None, engine="c", dtype=np.float64).to_numpy()
        fast_ok = table.ndim == 2 and table.shape[1] == 6 and len(table) > 0
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError):
        fast_ok = False
    if fast_ok:
        xyz, rgb = table[:, :3], table[:, 3:]
        fast_ok = bool(np.isfinite(xyz).all() and ((rgb >= 0) & (rgb <= 255)).all())
    if not fast_ok:
        _find_bad_line(path)
        raise InputError(f"{path}: could not be parsed as 'x y z r g b' lines")
    return xyz.astype(np.float32), np.rint(rgb).astype(np.uint8)


def _find_bad_line(path: Path) -> None:
    """Raises an InputError for the first malformed line of an ``x y z r g b`` file (slow; error path only)."""
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc})") from exc
    n_points = 0
    for number, line in enumerate(text.splitlines(), start=1):
        words = line.split()
        if not words:
            continue
        if len(words) != 6:
            raise InputError(f"{path}:{number}: expected 6 values 'x y z r g b', found {len(words)}: {line[:80]!r}")
        try:
            values = [float(w) for w in words]
        except ValueError:
            bad = next(w for w in words if not _is_float(w))
            raise InputError(f"{path}:{number}: non-numeric value {bad!r} (stray characters?) in {line[:80]!r}")
        if not all(np.isfinite(values[:3])):
            raise InputError(f"{path}:{number}: NaN/inf coordinate in {line[:80]!r}")
        if not all(0 <= v <= 255 for v in values[3:]):
            raise InputError(f"{path}:{number}: colour outside 0..255 in {line[:80]!r}")
        n_points += 1
    if n_points == 0:
        raise InputError(f"{path}: no points (only blank lines)")


def _is_float(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def read_s3dis_room(root: Path, scene_id: str, class_names: list[str]) -> Scene:
    """Reads a room from its Annotations files.

    Args:
        root: the dataset root (holding ``Area_*``).
        scene_id: ``Area_<n>_<room>``.
        class_names: the class list labels index into; every annotation class must be in it.

    Returns:
        The scene, points in Annotations file order (sorted by file name).
    """
    folder = room_dir(root, scene_id) / "Annotations"
    if not folder.is_dir():
        raise InputError(f"{folder}: Annotations folder of scene {scene_id!r} not found")
    # hidden files (macOS "._chair_1.txt" resource forks in some unpacked archives) are not annotations
    files = sorted(p for p in folder.iterdir() if p.suffix == ".txt" and not p.name.startswith(".") and p.is_file())
    if not files:
        raise InputError(f"{folder}: no Annotations/*.txt files")
    xyzs, rgbs, labels = [], [], []
    for path in files:
        name = annotation_class(path)
        if name not in class_names:
            raise InputError(f"{path}: unknown class {name!r} (from the file name); known classes: {class_names}")
        xyz, rgb = read_points_txt(path)
        xyzs.append(xyz)
        rgbs.append(rgb)
        labels.append(np.full(len(xyz), class_names.index(name), np.int32))
    return Scene(np.concatenate(xyzs), np.concatenate(rgbs), np.concatenate(labels), list(class_names), str(folder))


def _load_npy(path: Path, columns: int | None) -> np.ndarray:
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    try:
        array = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise InputError(f"{path}: not a readable .npy file ({exc})") from exc
    if not np.issubdtype(array.dtype, np.number):
        raise InputError(f"{path}: dtype {array.dtype} is not numeric")
    if columns is None:
        if array.ndim == 2 and array.shape[1] == 1:
            array = array[:, 0]
        if array.ndim != 1:
            raise InputError(f"{path}: expected shape [N] or [N, 1], got {list(array.shape)}")
    elif array.ndim != 2 or array.shape[1] != columns:
        raise InputError(f"{path}: expected shape [N, {columns}], got {list(array.shape)}")
    if len(array) == 0:
        raise InputError(f"{path}: holds no points")
    return array


def read_s3dis_npy_room(root: Path, scene_id: str, class_names: list[str]) -> Scene:
    """Reads a room in the preprocessed layout; ``segment.npy`` (optional) holds S3DIS class ids (-1 ignore).

    Args:
        root: the dataset root (holding ``Area_*``).
        scene_id: ``Area_<n>_<room>``.
        class_names: the class list labels index into (S3DIS ids are mapped by class name).
    """
    folder = room_dir(root, scene_id)
    coord_path, color_path, segment_path = folder / "coord.npy", folder / "color.npy", folder / "segment.npy"
    coord = _load_npy(coord_path, 3)
    color = _load_npy(color_path, 3)
    if len(color) != len(coord):
        raise InputError(f"{color_path}: {len(color)} colours for {len(coord)} points in {coord_path.name}")
    xyz, _ = check_points(coord, np.zeros((0, 3)), str(coord_path))
    _, rgb = check_points(np.zeros((0, 3)), color, str(color_path))
    labels = None
    if segment_path.exists():
        segment = _load_npy(segment_path, None)
        if len(segment) != len(coord):
            raise InputError(f"{segment_path}: {len(segment)} labels for {len(coord)} points in {coord_path.name}")
        if not np.issubdtype(segment.dtype, np.integer):
            if not np.all(np.isfinite(segment)) or np.any(segment != np.round(segment)):
                raise InputError(f"{segment_path}: labels must be integers")
        segment = segment.astype(np.int64)
        bad = (segment < -1) | (segment >= len(S3DIS_CLASSES))
        if bad.any():
            raise InputError(
                f"{segment_path}: label {int(segment[np.argmax(bad)])} outside -1..{len(S3DIS_CLASSES) - 1}"
            )
        labels = remap_labels(segment, S3DIS_CLASSES, class_names, str(segment_path))
    return Scene(xyz, rgb, labels, list(class_names), str(folder))
