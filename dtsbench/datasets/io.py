"""Reading single scan, label and text files, with the checks every reader shares.

``.bin``: little-endian float32 x, y, z, reflectance; ``.label``: one little-endian uint32 per point
(lower 16 bits the class, upper 16 the instance); ``.pcd`` / ``.ply`` through open3d. Points with
non-finite coordinates or beyond ``MAX_COORD`` are dropped with a ``NonFiniteWarning`` naming the
file (``finite_points`` returns the mask, which readers apply to the labels too). Every fault is one
``DataError`` naming the file.
"""
from __future__ import annotations

import os
import stat
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from dtsbench.errors import DataError

SCAN_SUFFIXES = (".bin", ".pcd", ".ply")
LABEL_IGNORE_16 = 0xFFFF

MAX_COORD = 1000.0
"""Metres: a coordinate beyond this is no return of any LiDAR (wrong byte order, a garbage file)."""


class NonFiniteWarning(UserWarning):
    """A scan held NaN, infinite or physically impossible coordinates; those points were dropped."""


class IgnoredInputWarning(UserWarning):
    """Input a reader left out: ``points`` ground-truth points scored as ignored, or ``files`` files
    skipped (``dtsbench inspect`` counts them)."""

    def __init__(self, path: "str | os.PathLike[str]", message: str, *, points: int = 0, files: int = 0):
        super().__init__(f"{os.fspath(path)}: {message}")
        self.path = os.fspath(path)
        self.points = int(points)
        self.files = int(files)


def warn_ignored(path: "str | os.PathLike[str]", message: str, *, points: int = 0, files: int = 0) -> None:
    """Warn about input left out (once per file: the message names it)."""
    warnings.warn(IgnoredInputWarning(path, message, points=points, files=files), stacklevel=3)


def cannot_read(path: "str | os.PathLike[str]", exc: OSError, what: str = "file") -> DataError:
    """The one-line DataError of an OSError while reading ``path`` (not found, no permission, a folder...)."""
    if isinstance(exc, FileNotFoundError):
        return DataError(path, f"{what} not found")
    if what != "folder" and (isinstance(exc, IsADirectoryError) or os.path.isdir(path)):
        return DataError(path, f"{what} is a folder, not a file")
    return DataError(path, f"cannot read the {what}: {exc.strerror or exc}")


def _file_size(path: Path, what: str) -> int:
    try:
        st = path.stat()
    except OSError as exc:
        raise cannot_read(path, exc, what) from None
    if stat.S_ISDIR(st.st_mode):
        raise DataError(path, f"{what} is a folder, not a file")
    return st.st_size


def _fromfile(path: Path, dtype: str, what: str) -> np.ndarray:
    try:
        return np.fromfile(path, dtype=dtype)
    except OSError as exc:
        raise cannot_read(path, exc, what) from None


def read_text(path: "str | os.PathLike[str]", what: str = "file") -> str:
    """A text file's content (UTF-8), or one DataError naming it (missing, unreadable, binary)."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise DataError(path, f"{what} is not text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start} "
                              "is not UTF-8)") from None
    except OSError as exc:
        raise cannot_read(path, exc, what) from None


def read_bin(path: "str | os.PathLike[str]") -> np.ndarray:
    """A KITTI ``.bin`` scan as (N, 4) float32 (x, y, z, reflectance), checked for size."""
    path = Path(path)
    size = _file_size(path, "scan file")
    if size % 16:
        raise DataError(path, f"file size {size} bytes is not a multiple of 16 (4 float32 per point): "
                              "not a KITTI .bin scan")
    return _fromfile(path, "<f4", "scan file").reshape(-1, 4)


def read_label(path: "str | os.PathLike[str]", num_points: int | None = None,
               keep: np.ndarray | None = None) -> np.ndarray:
    """A ``.label`` file as (N,) uint32, checked against the scan's point count; with ``keep`` (the mask
    ``finite_points`` returned) only the labels of the points kept."""
    path = Path(path)
    size = _file_size(path, "label file")
    if size % 4:
        raise DataError(path, f"file size {size} bytes is not a multiple of 4 (one uint32 per point)")
    if num_points is not None and size // 4 != num_points:
        raise DataError(path, f"label file has {size // 4} points, scan has {num_points}")
    labels = _fromfile(path, "<u4", "label file")
    return labels if keep is None else labels[keep]


def finite_points(points: np.ndarray, path: "str | os.PathLike[str] | None") -> tuple[np.ndarray, np.ndarray | None]:
    """(points, keep): the points without those with non-finite coordinates or beyond ``MAX_COORD``
    (a warning naming ``path``), and the mask of kept points or None when all were kept. A
    non-finite intensity becomes 0."""
    if not len(points) or (float(np.abs(points[:, :3]).max()) <= MAX_COORD and np.isfinite(points[:, 3]).all()):
        return points, None
    xyz_ok = (np.abs(points[:, :3]) <= MAX_COORD).all(axis=1)
    bad_intensity = ~np.isfinite(points[:, 3])
    if bad_intensity.any():
        points = points.copy()
        points[bad_intensity, 3] = 0.0
    if xyz_ok.all():
        return points, None
    far = int((np.isfinite(points[:, :3]).all(axis=1) & ~xyz_ok).sum())
    dropped = int((~xyz_ok).sum())
    why = ("NaN or infinite coordinates" if not far else f"coordinates beyond {MAX_COORD:g} m" if far == dropped
           else f"NaN, infinite or beyond-{MAX_COORD:g}-m coordinates")
    where = os.fspath(path) if path is not None else "<points>"
    warnings.warn(f"{where}: dropped {dropped} of {len(points)} points with {why}", NonFiniteWarning, stacklevel=3)
    return points[xyz_ok], xyz_ok


def within(kept: np.ndarray | None, keep: np.ndarray | None) -> np.ndarray | None:
    """The mask over a file's points of a second selection ``keep`` made among those ``kept``."""
    if keep is None:
        return kept
    if kept is None:
        return keep
    out = np.zeros(len(kept), bool)
    out[np.flatnonzero(kept)[keep]] = True
    return out


def read_points(path: "str | os.PathLike[str]") -> np.ndarray:
    """A scan file of any supported format as (N, 4) float32 (non-finite points not yet dropped)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bin":
        return read_bin(path)
    if suffix in (".pcd", ".ply"):
        return read_open3d(path)
    raise DataError(path, f"unsupported scan format {suffix!r}; supported: {', '.join(SCAN_SUFFIXES)}")


@contextmanager
def _native_output_captured() -> Iterator[list[str]]:
    """Capture what native code writes to file descriptors 1 and 2 inside; the list yielded holds
    the text once the block has ended."""
    import sys
    import tempfile

    said: list[str] = []
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = (os.dup(1), os.dup(2))
    except (OSError, ValueError, AttributeError):  # no real descriptors (embedded): capture nothing
        yield said
        return
    with tempfile.TemporaryFile() as tmp:
        try:
            os.dup2(tmp.fileno(), 1)
            os.dup2(tmp.fileno(), 2)
            yield said
        finally:
            try:
                import ctypes

                ctypes.CDLL(None).fflush(None)  # C stdio buffers go to the capture, not later to the terminal
            except (OSError, AttributeError):
                pass
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            tmp.seek(0)
            said.append(tmp.read().decode("utf-8", errors="replace"))


MAX_POINTS = 10_000_000
"""More points than this in a .pcd / .ply header is refused before open3d allocates them."""


def _header_lines(path: Path, end: tuple[str, ...], limit: int = 64) -> list[str]:
    """The ASCII header lines of a point-cloud file up to and including the one starting with ``end``."""
    lines = []
    with open(path, "rb") as fh:
        for _ in range(limit):
            raw = fh.readline(4096)
            if not raw:
                break
            try:
                line = raw.decode("ascii").strip()
            except UnicodeDecodeError:
                raise DataError(path, f"header line {len(lines) + 1} is not text: not a {path.suffix} file") from None
            lines.append(line)
            if line.split(" ", 1)[0].lower() in end:
                return lines
    raise DataError(path, f"no {end[0].upper()} line in the first {limit} header lines: not a {path.suffix} file")


def check_point_cloud_header(path: Path) -> None:
    """Refuse a ``.pcd`` / ``.ply`` whose header is incomplete, inconsistent, or promises more points
    than ``MAX_POINTS`` or than the file holds."""
    size = path.stat().st_size
    if path.suffix.lower() == ".pcd":
        head = {ln.split(" ", 1)[0].upper(): ln.split()[1:] for ln in _header_lines(path, ("data",))
                if ln and not ln.startswith("#")}
        missing = [k for k in ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT", "POINTS", "DATA") if k not in head]
        if missing:
            raise DataError(path, f"its header has no {', '.join(missing)} line: not a complete .pcd file")
        try:
            width, height, points = (int(head[k][0]) for k in ("WIDTH", "HEIGHT", "POINTS"))
            step = sum(int(a) * int(b) for a, b in zip(head["SIZE"], head.get("COUNT", ["1"] * len(head["SIZE"]))))
        except (ValueError, IndexError):
            raise DataError(path, "its header's WIDTH, HEIGHT, POINTS, SIZE or COUNT is not a number") from None
        if points != width * height or not 0 <= points <= MAX_POINTS or len(head["SIZE"]) != len(head["FIELDS"]):
            raise DataError(path, f"its header is inconsistent (WIDTH {width} x HEIGHT {height}, POINTS {points}, "
                                  f"{len(head['FIELDS'])} fields): not a valid .pcd file")
        if head["DATA"][:1] == ["binary"] and points * step > size:
            raise DataError(path, f"its header promises {points} points of {step} bytes, the file has {size} bytes "
                                  "(cut short?)")
        return
    head = _header_lines(path, ("end_header",))
    if not head or head[0] != "ply":
        raise DataError(path, "does not start with 'ply': not a .ply file")
    for line in head:
        parts = line.split()
        if parts[:2] == ["element", "vertex"]:
            if len(parts) < 3 or not parts[2].isdigit() or int(parts[2]) > MAX_POINTS:
                raise DataError(path, f"its header's vertex count {' '.join(parts[2:]) or '(none)'} is not a "
                                      f"number of points up to {MAX_POINTS:,}")
            if not head[1].startswith("format ascii") and int(parts[2]) * 12 > size:
                raise DataError(path, f"its header promises {parts[2]} vertices, more than its {size} bytes hold "
                                      "(cut short?)")


def read_open3d(path: Path) -> np.ndarray:
    """A ``.pcd`` / ``.ply`` through open3d (header checked first): (N, 4) float32, intensity or 0."""
    if not path.is_file():
        raise DataError(path, "scan file not found")
    check_point_cloud_header(path)
    import open3d as o3d

    # open3d prints its complaints from C++ to stdout / stderr: captured into the one-line error
    with _native_output_captured() as said:
        try:
            with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
                pcd = o3d.t.io.read_point_cloud(str(path))
        except (Exception, MemoryError) as exc:  # open3d raises RuntimeError on a corrupt file
            pcd, error = None, exc
    cause = " ".join(said[0].split())[:160] if said and said[0].strip() else ""
    if pcd is None:
        raise DataError(path, f"open3d cannot read it: {' '.join(str(error).split())}" + (f" ({cause})" if cause else ""))
    attrs = pcd.point
    if "positions" not in attrs:
        raise DataError(path, f"open3d read no points from it (not a valid {path.suffix} file, or an empty one"
                              + (f": {cause})" if cause else ")"))
    xyz = attrs["positions"].numpy()
    out = np.zeros((xyz.shape[0], 4), dtype=np.float32)
    out[:, :3] = xyz
    key = next((k for k in ("intensity", "intensities", "reflectance", "scalar_intensity") if k in attrs), None)
    if key is not None:
        out[:, 3] = attrs[key].numpy().reshape(-1)
    return out


def read_npy(path: "str | os.PathLike[str]", what: str = "array file") -> np.ndarray:
    """A ``.npy`` array of bool / integer / float, its header checked against the file's size before
    anything is allocated; never unpickles."""
    from numpy.lib import format as npformat

    path = Path(path)
    size = _file_size(path, what)
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise cannot_read(path, exc, what) from None
    with fh:
        head = fh.read(6)
        if head != b"\x93NUMPY":
            kind = "an empty file" if not head else ("a .npz archive (zip)" if head.startswith(b"PK") else
                                                     "no .npy magic")
            raise DataError(path, f"not a .npy array: {kind}")
        fh.seek(0)
        try:
            major, _ = npformat.read_magic(fh)
            read_header = npformat.read_array_header_1_0 if major == 1 else npformat.read_array_header_2_0
            shape, fortran, dtype = read_header(fh)
        except (ValueError, OSError, SyntaxError) as exc:
            raise DataError(path, f"not a readable .npy array: bad header ({exc})") from None
        if dtype.kind not in "biuf" or dtype.fields is not None or dtype.subdtype is not None:
            raise DataError(path, f"array of dtype {dtype} ({dtype.str}): expected numbers (float or integer)")
        count = int(np.prod(shape, dtype=np.int64)) if len(shape) else 1
        offset = fh.tell()
        if any(d < 0 for d in shape) or count * dtype.itemsize != size - offset:
            raise DataError(path, f"header claims shape {shape} of {dtype} ({count * dtype.itemsize} bytes), "
                                  f"the file holds {size - offset} bytes of data")
        try:
            data = np.fromfile(fh, dtype=dtype, count=count)
        except OSError as exc:
            raise cannot_read(path, exc, what) from None
    return data.reshape(shape, order="F" if fortran else "C")


def read_matrix_lines(path: Path, what: str = "file", min_fields: int = 1) -> np.ndarray:
    """A text file of rows of numbers (poses.txt, times.txt, oxts) as (rows, cols) float64; every
    non-blank line holds the same number of fields, at least ``min_fields``."""
    rows = []
    width = None
    for lineno, line in enumerate(read_text(path, what).splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) < min_fields:
            raise DataError(path, f"line {lineno}: {len(fields)} fields, expected at least {min_fields}")
        if width is None:
            width = len(fields)
        elif len(fields) != width:
            raise DataError(path, f"line {lineno}: {len(fields)} fields, expected {width} like the lines before")
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            raise DataError(path, f"line {lineno}: not a number in {line.strip()[:60]!r}") from None
    return np.asarray(rows, dtype=np.float64).reshape(len(rows), width or 0)


RIGID_TOLERANCE = 1e-3
"""How far a rotation may be from orthonormal (max |R^T R - I|, |det R - 1|); KITTI's are ~1e-6 off."""


def check_rigid(transforms: np.ndarray, path: "str | os.PathLike[str]", what: str = "pose",
                ids: "Sequence[int] | None" = None) -> np.ndarray:
    """``transforms`` ((F, 4, 4) or (4, 4)) if every one is finite and rigid (within ``RIGID_TOLERANCE``,
    last row 0 0 0 1), else a DataError naming the first bad one: "{what} {id} (line {id + 1})"
    with the frame numbers ``ids`` of a stack read one a line."""
    stack = np.asarray(transforms, dtype=np.float64).reshape(-1, 4, 4)
    finite = np.isfinite(stack).all(axis=(1, 2))
    R = np.where(finite[:, None, None], stack[:, :3, :3], 0.0)
    ortho = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    last = np.abs(np.where(finite[:, None], stack[:, 3], 0.0) - (0.0, 0.0, 0.0, 1.0)).max(axis=1)
    rigid = finite & (ortho <= RIGID_TOLERANCE) & (np.abs(det - 1.0) <= RIGID_TOLERANCE) & (last <= RIGID_TOLERANCE)
    if rigid.all():
        return transforms
    i = int(np.flatnonzero(~rigid)[0])
    where = what if ids is None else f"{what} {int(ids[i])} (line {int(ids[i]) + 1})"
    fault = ("is not finite (NaN or infinite values)" if not finite[i] else
             f"is not a rigid transform (rotation part: max |R^T R - I| = {ortho[i]:.3g}, det = {det[i]:.3g}; "
             "expected an orthonormal rotation with det +1, last row 0 0 0 1)")
    bad = int((~rigid).sum())
    raise DataError(path, f"{where} {fault}" + (f"; {bad} of {len(stack)} are bad" if bad > 1 else ""))


def frame_number(path: Path) -> int:
    """The frame number in a file name such as ``000042.bin`` (DataError if the stem is not digits)."""
    digits = path.stem.rsplit("_", 1)[-1]
    if not digits.isdigit():
        raise DataError(path, "file name is not a frame number (expected e.g. 000042" + path.suffix + ")")
    return int(digits)


def list_frames(folder: Path, suffixes: "tuple[str, ...]" = (".bin",)) -> list[Path]:
    """Scan files of a folder (not hidden ones) sorted by frame number, or by name where names are not numbers."""
    try:
        named = [p for p in folder.iterdir() if p.suffix.lower() in suffixes and not p.name.startswith(".")]
    except FileNotFoundError:
        raise DataError(folder, "folder not found") from None
    except OSError as exc:
        raise cannot_read(folder, exc, "folder") from None
    files = []
    for p in named:
        try:
            regular = p.is_file()  # follows links: False for a folder, a broken link or a loop
        except OSError:
            regular = False
        if regular:
            files.append(p)
        else:
            kind = "a folder" if p.is_dir() else ("a broken or looping link" if p.is_symlink() else "not a regular file")
            warn_ignored(p, f"{kind}, not a scan file: skipped", files=1)
    try:
        return sorted(files, key=lambda p: (frame_number(p), p.name))
    except DataError:
        return sorted(files, key=lambda p: p.name)
