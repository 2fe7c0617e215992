"""PLY reading and writing: point clouds (xyz, rgb, optional label) and 3D Gaussians in the INRIA 3D-GS layout.

The Gaussian layout is the one the original 3D-GS trainer writes and every common viewer reads::

    x y z nx ny nz f_dc_0..2 f_rest_0..(3*((d+1)^2-1)-1) opacity scale_0..2 rot_0..3 [label]

all float32 (``label`` int32), binary little-endian; opacity is a logit, scales are logs, quaternions are (w, x, y, z)
and may be unnormalised. ``f_rest`` is stored channel-major as the trainer does: all coefficients of red, then green,
then blue.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointgs_stages import numerics
from pointgs_stages.errors import InputError
from pointgs_stages.io.h5 import atomic_path

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_NP_TO_PLY = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
              "f4": "float", "f8": "double"}  # fmt: skip


@dataclass
class _Element:
    name: str
    count: int
    properties: list[tuple[str, str, str | None]]  # (name, value dtype, list-count dtype or None)


def _parse_header(path: Path, fh) -> tuple[str, list[_Element]]:
    first = fh.readline()
    if first.strip() != b"ply":
        raise InputError(f"{path}: not a PLY file (first line {first[:20]!r})")
    fmt = None
    elements: list[_Element] = []
    while True:
        line = fh.readline()
        if not line:
            raise InputError(f"{path}: PLY header has no end_header")
        words = line.decode("ascii", errors="replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "end_header":
            break
        if words[0] == "format":
            if len(words) < 2:
                raise InputError(f"{path}: bad PLY format line {line!r}")
            fmt = words[1]
        elif words[0] == "element":
            try:
                elements.append(_Element(words[1], int(words[2]), []))
            except (IndexError, ValueError) as exc:
                raise InputError(f"{path}: bad PLY element line {line!r}") from exc
        elif words[0] == "property":
            if not elements:
                raise InputError(f"{path}: PLY property before any element")
            try:
                if words[1] == "list":
                    elements[-1].properties.append((words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]]))
                else:
                    elements[-1].properties.append((words[2], _PLY_TYPES[words[1]], None))
            except (KeyError, IndexError) as exc:
                raise InputError(f"{path}: unsupported PLY property line {line!r}") from exc
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        raise InputError(f"{path}: unsupported PLY format {fmt!r}")
    return fmt, elements


def read_ply(path: str | os.PathLike, element: str = "vertex") -> np.ndarray:
    """Reads one element of a PLY file (binary either endianness, or ASCII) as a structured array.

    Elements before the requested one are skipped (list elements such as faces are walked row by row only when they
    precede it, which no common writer does); elements after it are never read.

    Args:
        path: the PLY file.
        element: the element to read, usually ``"vertex"``.

    Returns:
        A structured array with one field per scalar property. [count].

    Raises:
        InputError: the file is missing, not PLY, truncated, or has no such element.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    with open(path, "rb") as fh:
        fmt, elements = _parse_header(path, fh)
        endian = ">" if fmt == "binary_big_endian" else "<"
        for el in elements:
            scalar = all(count is None for _, _, count in el.properties)
            if el.name == element and not scalar:
                raise InputError(f"{path}: element {element!r} has list properties; not supported")
            if fmt == "ascii":
                if el.name == element:
                    dtype = np.dtype([(n, t) for n, t, _ in el.properties])
                    rows = [fh.readline() for _ in range(el.count)]
                    try:
                        table = np.loadtxt(rows, dtype=np.float64, ndmin=2)
                    except ValueError as exc:
                        raise InputError(f"{path}: malformed ASCII PLY data ({exc})") from exc
                    if table.shape != (el.count, len(el.properties)):
                        raise InputError(f"{path}: ASCII PLY element {element!r} is truncated")
                    out = np.empty(el.count, dtype)
                    for i, (n, _, _) in enumerate(el.properties):
                        out[n] = table[:, i]
                    return out
                for _ in range(el.count):
                    fh.readline()
                continue
            if scalar:
                dtype = np.dtype([(n, endian + t) for n, t, _ in el.properties])
                if el.name == element:
                    raw = fh.read(dtype.itemsize * el.count)
                    if len(raw) != dtype.itemsize * el.count:
                        raise InputError(f"{path}: PLY element {element!r} is truncated")
                    return np.frombuffer(raw, dtype=dtype).astype(dtype.newbyteorder("="))
                fh.seek(dtype.itemsize * el.count, 1)
            else:
                for _ in range(el.count):
                    for _, t, count_t in el.properties:
                        if count_t is None:
                            fh.seek(np.dtype(t).itemsize, 1)
                        else:
                            n = int(np.frombuffer(fh.read(np.dtype(count_t).itemsize), endian + count_t)[0])
                            fh.seek(n * np.dtype(t).itemsize, 1)
    raise InputError(f"{path}: PLY has no element {element!r} (has {[e.name for e in elements]})")


def ply_properties(path: str | os.PathLike, element: str = "vertex") -> list[str]:
    """Returns the property names of one element, reading only the header."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    with open(path, "rb") as fh:
        _, elements = _parse_header(path, fh)
    for el in elements:
        if el.name == element:
            return [n for n, _, _ in el.properties]
    raise InputError(f"{path}: PLY has no element {element!r}")


def write_ply(path: str | os.PathLike, vertices: np.ndarray, comments: list[str] | None = None) -> Path:
    """Writes a structured array as the vertex element of a binary little-endian PLY, atomically.

    Args:
        path: destination file.
        vertices: structured array with scalar fields. [N].
        comments: header comment lines.
    """
    dtype = vertices.dtype
    header = ["ply", "format binary_little_endian 1.0"]
    # which numerics computed the values (pointgs_stages.numerics); no host detail, so portable files stay equal
    header += [f"comment {c}" for c in [*(comments or []), f"pointgs numerics {numerics.STATE.describe()}"]]
    header.append(f"element vertex {len(vertices)}")
    little = []
    for name in dtype.names:
        kind = dtype[name].newbyteorder("<").str.lstrip("<|>=")
        if kind not in _NP_TO_PLY:
            raise ValueError(f"field {name!r} has dtype {dtype[name]} which PLY cannot store")
        header.append(f"property {_NP_TO_PLY[kind]} {name}")
        little.append((name, "<" + kind))
    header.append("end_header")
    data = np.ascontiguousarray(vertices.astype(np.dtype(little)))
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(("\n".join(header) + "\n").encode("ascii"))
            fh.write(data.tobytes())
    return Path(path)


def write_points_ply(
    path: str | os.PathLike, xyz: np.ndarray, rgb: np.ndarray, labels: np.ndarray | None = None
) -> Path:
    """Writes a coloured point cloud (``x y z red green blue [label]``) that any viewer opens.

    Args:
        path: destination file.
        xyz: point positions. [N, 3].
        rgb: colours, uint8. [N, 3].
        labels: optional integer label per point. [N].
    """
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if labels is not None:
        fields.append(("label", "<i4"))
    out = np.empty(len(xyz), fields)
    for i, c in enumerate("xyz"):
        out[c] = xyz[:, i]
    for i, c in enumerate(("red", "green", "blue")):
        out[c] = rgb[:, i]
    if labels is not None:
        out["label"] = labels
    return write_ply(path, out)


@dataclass
class GaussianCloud:
    """3D Gaussians as stored on disk (activations not applied).

    Attributes:
        means: centres. [N, 3].
        sh_dc: degree-0 SH coefficients (``f_dc``). [N, 3].
        sh_rest: higher SH coefficients, coefficient-major per channel as in memory: [N, (d+1)^2-1, 3].
        opacity_logits: opacity before the sigmoid. [N].
        log_scales: scales before the exp. [N, 3].
        quats: rotations (w, x, y, z), possibly unnormalised. [N, 4].
        labels: optional integer label per Gaussian. [N].
    """

    means: np.ndarray
    sh_dc: np.ndarray
    sh_rest: np.ndarray
    opacity_logits: np.ndarray
    log_scales: np.ndarray
    quats: np.ndarray
    labels: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.means)

    @property
    def sh_degree(self) -> int:
        return int(round(np.sqrt(self.sh_rest.shape[1] + 1))) - 1

    def subset(self, index: np.ndarray) -> "GaussianCloud":
        """The Gaussians selected by a boolean mask or an index array."""
        return GaussianCloud(
            self.means[index], self.sh_dc[index], self.sh_rest[index], self.opacity_logits[index],
            self.log_scales[index], self.quats[index], None if self.labels is None else self.labels[index],
        )  # fmt: skip

    def validate(self, source: str) -> None:
        """Raises InputError naming ``source`` when the cloud is empty or holds NaN/inf parameters."""
        if len(self) == 0:
            raise InputError(f"{source}: holds zero Gaussians")
        for name in ("means", "sh_dc", "sh_rest", "opacity_logits", "log_scales", "quats"):
            values = getattr(self, name)
            if not np.all(np.isfinite(values)):
                bad = int(np.sum(~np.isfinite(values).reshape(len(self), -1).all(axis=1)))
                raise InputError(f"{source}: {bad} Gaussians have NaN/inf {name}")
        if np.any(np.linalg.norm(self.quats, axis=1) == 0):
            raise InputError(f"{source}: some Gaussians have an all-zero rotation quaternion")


SH_C0 = 0.28209479177387814  # Y_0^0: colour = SH_C0 * f_dc + 0.5


def rgb_to_sh_dc(rgb: np.ndarray) -> np.ndarray:
    """Colour in [0, 1] -> degree-0 SH coefficient, as the 3D-GS trainer initialises it. [..., 3]."""
    return (rgb - 0.5) / SH_C0


def sh_dc_to_rgb(sh_dc: np.ndarray) -> np.ndarray:
    """Degree-0 SH coefficient -> colour in [0, 1] (unclamped). [..., 3]."""
    return sh_dc * SH_C0 + 0.5


_REQUIRED = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
             "rot_0", "rot_1", "rot_2", "rot_3"]  # fmt: skip


def read_gaussians_ply(path: str | os.PathLike) -> GaussianCloud:
    """Reads a 3D-GS scene in the INRIA layout (any trainer that writes it: 3D-GS, gsplat, SAGA, ...).

    Raises:
        InputError: missing properties (named), zero Gaussians, or NaN/inf parameters.
    """
    v = read_ply(path)
    names = set(v.dtype.names or ())
    missing = [n for n in _REQUIRED if n not in names]
    if missing:
        raise InputError(f"{path}: not a 3D Gaussian Splatting PLY, missing vertex properties {missing}")
    rest_names = sorted((n for n in names if n.startswith("f_rest_")), key=lambda n: int(n.split("_")[-1]))
    if len(rest_names) % 3:
        raise InputError(f"{path}: {len(rest_names)} f_rest_* properties is not a multiple of 3")
    n_rest = len(rest_names) // 3
    if round(np.sqrt(n_rest + 1)) ** 2 != n_rest + 1:
        raise InputError(f"{path}: {len(rest_names)} f_rest_* properties match no SH degree")
    col = lambda n: np.asarray(v[n], dtype=np.float32)  # noqa: E731
    rest = np.stack([col(n) for n in rest_names], axis=1) if rest_names else np.zeros((len(v), 0), np.float32)
    cloud = GaussianCloud(
        means=np.stack([col("x"), col("y"), col("z")], axis=1),
        sh_dc=np.stack([col(f"f_dc_{i}") for i in range(3)], axis=1),
        # on disk channel-major [N, 3, K] -> in memory [N, K, 3]
        sh_rest=rest.reshape(len(v), 3, n_rest).transpose(0, 2, 1).copy(),
        opacity_logits=col("opacity"),
        log_scales=np.stack([col(f"scale_{i}") for i in range(3)], axis=1),
        quats=np.stack([col(f"rot_{i}") for i in range(4)], axis=1),
        labels=np.asarray(v["label"], dtype=np.int32) if "label" in names else None,
    )
    cloud.validate(str(path))
    return cloud


def write_gaussians_ply(path: str | os.PathLike, cloud: GaussianCloud, with_labels: bool | None = None) -> Path:
    """Writes Gaussians in the INRIA 3D-GS layout (binary little-endian), atomically.

    Args:
        path: destination file.
        cloud: the Gaussians.
        with_labels: write the integer ``label`` property; default: when ``cloud.labels`` is set.
    """
    n = len(cloud)
    n_rest = cloud.sh_rest.shape[1]
    with_labels = cloud.labels is not None if with_labels is None else with_labels
    fields = [(c, "<f4") for c in ("x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2")]
    fields += [(f"f_rest_{i}", "<f4") for i in range(3 * n_rest)]
    fields += [("opacity", "<f4")] + [(f"scale_{i}", "<f4") for i in range(3)] + [(f"rot_{i}", "<f4") for i in range(4)]
    if with_labels:
        fields.append(("label", "<i4"))
    out = np.zeros(n, fields)
    for i, c in enumerate("xyz"):
        out[c] = cloud.means[:, i]
    for i in range(3):
        out[f"f_dc_{i}"] = cloud.sh_dc[:, i]
        out[f"scale_{i}"] = cloud.log_scales[:, i]
    rest = cloud.sh_rest.transpose(0, 2, 1).reshape(n, 3 * n_rest)
    for i in range(3 * n_rest):
        out[f"f_rest_{i}"] = rest[:, i]
    out["opacity"] = cloud.opacity_logits
    for i in range(4):
        out[f"rot_{i}"] = cloud.quats[:, i]
    if with_labels:
        if cloud.labels is None:
            raise ValueError("with_labels=True but the cloud has no labels")
        out["label"] = cloud.labels
    return write_ply(path, out)


def sanitize_name(name: str) -> str:
    """A file-name-safe version of a scene or segment name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)
