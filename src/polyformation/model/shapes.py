"""Polygons from short specifications, polygon files, and automatic vertex robots.

* ``regular:K``: a regular K-gon of circumradius ``radius``, first vertex on the +y axis,
  counter-clockwise;
* ``star:K`` (or ``star:K:RATIO``): a K-pointed star, 2K vertices alternating between
  ``radius`` and ``RATIO * radius`` (default: the regular star's ratio for K >= 5, else 0.5);
* a CSV file of ``x,y`` lines or a JSON file with a list of ``[x, y]`` (or ``{"polygon": ...}``).

``auto_vertices(n, polygon)`` places the vertex robots so that robots are spread along the edges
in proportion to their lengths.

Examples
--------
>>> p = shape_polygon("regular:4", radius=1.0)
>>> np.round(p, 6).tolist()
[[0.0, 1.0], [-1.0, 0.0], [-0.0, -1.0], [1.0, -0.0]]
>>> auto_vertices(12, shape_polygon("regular:3"))
[0, 4, 8]
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from .ring import Ring

__all__ = ["shape_polygon", "load_polygon_file", "check_polygon", "auto_vertices", "read_text",
           "parse_xy_lines"]


def shape_polygon(spec: str, radius: float = 1.0) -> np.ndarray:
    """Vertex coordinates ``(m, 2)`` of a ``regular:K`` or ``star:K[:RATIO]`` shape.

    Examples
    --------
    >>> shape_polygon("star:5").shape
    (10, 2)
    """
    if not (isinstance(radius, (int, float)) and math.isfinite(radius) and radius > 0):
        raise InputError(f"radius must be a finite number > 0, got {radius}")
    parts = str(spec).split(":")
    kind = parts[0]
    if kind not in ("regular", "star") or len(parts) < 2 or (kind == "regular" and len(parts) != 2) \
            or len(parts) > 3:
        raise InputError(f"unknown shape '{spec}' (use regular:K, star:K or star:K:RATIO)")
    try:
        k = int(parts[1])
    except ValueError:
        raise InputError(f"shape '{spec}': K must be an integer") from None
    if k < 3:
        raise InputError(f"shape '{spec}': K must be >= 3")
    if k > MAX_SHAPE_CORNERS:
        raise InputError(f"shape '{spec}': K must be <= {MAX_SHAPE_CORNERS:,}")
    if kind == "regular":
        ang = np.pi / 2 + 2 * np.pi * np.arange(k) / k
        return radius * np.column_stack([np.cos(ang), np.sin(ang)])
    if len(parts) == 3:
        try:
            ratio = float(parts[2])
        except ValueError:
            raise InputError(f"shape '{spec}': RATIO must be a number") from None
    else:
        ratio = math.cos(2 * math.pi / k) / math.cos(math.pi / k) if k >= 5 else 0.5
    if not (0 < ratio < 1):
        raise InputError(f"shape '{spec}': RATIO must be in (0, 1), got {ratio}")
    ang = np.pi / 2 + np.pi * np.arange(2 * k) / k
    rad = np.where(np.arange(2 * k) % 2 == 0, radius, ratio * radius)
    return np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])


def load_polygon_file(path) -> np.ndarray:
    """Vertex coordinates from a CSV (``x,y`` lines) or JSON file.

    Examples
    --------
    >>> import tempfile, os
    >>> with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
    ...     _ = f.write('{"polygon": [[0, 0], [2, 0], [1, 2]]}')
    >>> load_polygon_file(f.name).tolist()
    [[0.0, 0.0], [2.0, 0.0], [1.0, 2.0]]
    >>> os.unlink(f.name)
    """
    path = Path(path)
    text = read_text(path, "polygon file")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise InputError(f"{path}: invalid JSON: {e}") from None
        if isinstance(data, dict):
            data = data.get("polygon")
        try:
            pts = np.asarray(data, dtype=float)
        except (TypeError, ValueError):
            pts = None
        if pts is None or pts.ndim != 2 or pts.shape[1] != 2:
            raise InputError(f"{path}: expected a list of [x, y] pairs")
    else:
        pts = parse_xy_lines(text, path)
    return check_polygon(pts, source=str(path))


def read_text(path, what: str) -> str:
    """A text file's content, or one clear ``InputError`` naming ``what`` it should be.

    Examples
    --------
    >>> read_text("/nonexistent.csv", "positions file")
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: positions file not found: /nonexistent.csv
    """
    path = Path(path)
    try:
        return path.read_text()
    except FileNotFoundError:
        raise InputError(f"{what} not found: {path}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read {what} {path}: {e}") from None


def parse_xy_lines(text: str, path) -> np.ndarray:
    """Lines ``x,y`` (blank lines and ``#`` comments skipped) as an ``(k, 2)`` array of finite
    numbers; a bad line is an ``InputError`` naming its file and number.

    Examples
    --------
    >>> parse_xy_lines(chr(10).join(["0,1", "# c", "2.5, -3"]), "p.csv").tolist()
    [[0.0, 1.0], [2.5, -3.0]]
    """
    rows = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = [p.strip() for p in line.split(",")]
        if len(parts) != 2:
            raise InputError(f"{path}:{lineno}: expected 'x,y', got {raw.strip()!r}")
        try:
            x, y = float(parts[0]), float(parts[1])
        except ValueError:
            raise InputError(f"{path}:{lineno}: not a number in {raw.strip()!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InputError(f"{path}:{lineno}: coordinates must be finite, got {raw.strip()!r}")
        rows.append((x, y))
    return np.asarray(rows, dtype=float).reshape(-1, 2)


#: Coordinates beyond this (in metres) are refused: their squares would overflow.
MAX_COORDINATE = 1e150
#: Most corners a built-in shape may have.
MAX_SHAPE_CORNERS = 100_000


def check_polygon(polygon, source: str = "polygon") -> np.ndarray:
    """Refuse polygons with fewer than 3 vertices, non-finite coordinates, repeated consecutive
    vertices or three collinear consecutive vertices (the middle one would not be a vertex).

    Examples
    --------
    >>> check_polygon([[0, 0], [1, 0], [2, 0], [1, 1]])
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: polygon: vertices 0, 1, 2 are collinear: vertex 1 is not a corner
    """
    p = np.asarray(polygon, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"{source}: expected a list of [x, y] vertex coordinates")
    m = p.shape[0]
    if m < 3:
        raise InputError(f"{source}: a polygon needs at least 3 vertices, got {m}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{source}: coordinates must be finite numbers")
    if np.abs(p).max() > MAX_COORDINATE:
        raise InputError(f"{source}: coordinates must be within +-{MAX_COORDINATE:g} m")
    scale = float(np.abs(p - p.mean(axis=0)).max())
    if scale == 0.0:
        raise InputError(f"{source}: all vertices coincide")
    for i in range(m):
        a, b, c = p[i - 1], p[i], p[(i + 1) % m]
        if np.linalg.norm(c - b) <= 1e-9 * scale:
            raise InputError(f"{source}: vertices {i} and {(i + 1) % m} are repeated")
    for i in range(m):
        a, b, c = p[i - 1], p[i], p[(i + 1) % m]
        u, w = b - a, c - b
        cross = abs(u[0] * w[1] - u[1] * w[0])
        if cross <= 1e-9 * np.linalg.norm(u) * np.linalg.norm(w):
            raise InputError(f"{source}: vertices {(i - 1) % m}, {i}, {(i + 1) % m} are "
                             f"collinear: vertex {i} is not a corner")
    return p


def auto_vertices(n: int, polygon) -> list[int]:
    """Vertex robot indices for ``n`` robots: chain ``i`` gets a share of the robots in
    proportion to the length of edge ``i`` (at least one each; largest remainders), anchor 0.

    Examples
    --------
    >>> auto_vertices(10, [[0, 0], [3, 0], [3, 1], [0, 1]])
    [0, 4, 5, 9]
    """
    p = np.asarray(polygon, dtype=float)
    m = p.shape[0]
    if n < m:
        raise InputError(f"{n} robots are too few for a polygon with {m} vertices "
                         f"(need at least {m}: one per edge)")
    lengths = np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1)
    target = n * lengths / lengths.sum()
    sizes = np.maximum(1, np.floor(target)).astype(int)
    while sizes.sum() < n:
        sizes[int(np.argmax(target - sizes))] += 1
    while sizes.sum() > n:
        over = np.where(sizes > 1, sizes - target, -np.inf)
        sizes[int(np.argmax(over))] -= 1
    return list(Ring.from_chain_sizes(sizes, min_vertices=0).vertices)
