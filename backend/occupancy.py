"""Log-odds occupancy grid: integrate range scans at poses, export as a ROS map_server map.

The grid stores log-odds ``l = log(p / (1 - p))`` per cell, 0 = unknown. Cell ``(row, col)``
covers ``[x0 + col*res, x0 + (col+1)*res) x [y0 + row*res, y0 + (row+1)*res)``: row 0 is the
lowest y in memory; :meth:`OccupancyGrid.save` flips it, because a map_server image has row 0 at
the top (max y) and ``origin`` is the pose of the lower-left pixel (SPEC section 3).

A scan is integrated once per call: every cell takes the strongest update of all the beams that
touch it (not the sum), so the cells near the robot, crossed by hundreds of beams, are not driven
to "free" by one scan. A beam's confidence scales its update.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

import numpy as np
import yaml
from numba import njit
from pydantic import Field, model_validator

from egst_graph.atomic import atomic_write_bytes
from egst_graph.config import _Section

OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196
PGM_OCCUPIED, PGM_FREE, PGM_UNKNOWN = 0, 254, 205
MAX_CELLS_PER_SIDE = 10_000  # a 10000 x 10000 float32 grid is 400 MB


class GridConfig(_Section):
    """The mapper's ``grid`` section: the occupancy map's cells and which beams go into it."""

    resolution: float = Field(
        0.05, ge=0.01, le=1.0, description="m per cell (the ring resolves nothing finer)"
    )
    max_extent: float = Field(
        200.0,
        ge=10.0,
        le=10_000.0,
        description="m: the grid grows to at most this width and height; beyond, scans are left out",
    )
    min_confidence: float = Field(
        0.3, ge=0.0, le=1.0, description="beams below this are left out of the map"
    )
    max_range: float = Field(5.0, gt=0.0, le=50.0, description="m")
    free_beyond: bool = Field(
        False, description="a confident 'nothing within range' beam clears up to max_range"
    )
    free_margin: float = Field(
        0.25,
        ge=0.0,
        le=2.0,
        description="m short of a hit where clearing stops "
        "(about twice the scan's range noise, so noisy walls are not cleared)",
    )
    hit_logodds: float = Field(
        0.5,
        gt=0.0,
        le=4.0,
        description="log-odds a confident hit adds to its cell: two hits make it occupied (p 0.73), "
        "one does not (0.62 < 0.65). A hit weighs five crossings, the ratio of Cartographer's 2-D "
        "defaults (hit 0.55, miss 0.49: +0.20 / -0.04); chosen on the validation recordings "
        "(README 'The map's log-odds')",
    )
    free_logodds: float = Field(
        -0.1,
        ge=-4.0,
        lt=0.0,
        description="log-odds a confident beam adds to a cell it crosses: weak, because a generated "
        "scan's blurred ranges overshoot walls and would clear them (0.85 / -0.4 before)",
    )
    evidence: Literal["scans", "echoes", "both"] = Field(
        "scans",
        description="what the output map (map.pgm) is built from at the final estimate: the "
        "generated scans; the raw echoes, forward sensor model (backend.forward_map) at the "
        "sensor poses of every reading's stamp; or both, the forward model with the scans' "
        "log-odds (x scan_weight) as each cell's prior. scans: with pose error the sharp echo "
        "map loses (README 'Mapping evidence')",
    )
    scan_weight: float = Field(
        1.0,
        gt=0.0,
        le=10.0,
        description="evidence both: the weight of the scans' log-odds in the forward map's prior "
        "(1: only this weight was measured)",
    )

    def new_grid(self) -> "OccupancyGrid":
        """An empty grid of this section's cells and log-odds updates."""
        return OccupancyGrid(
            self.resolution,
            max_extent=self.max_extent,
            l_occ=self.hit_logodds,
            l_free=self.free_logodds,
        )

    @model_validator(mode="after")
    def _bounded(self) -> "GridConfig":
        cells = self.max_extent / self.resolution
        if cells > MAX_CELLS_PER_SIDE:
            raise ValueError(
                f"max_extent / resolution = {self.max_extent:g} / {self.resolution:g} = "
                f"{cells:.0f} cells per side; at most {MAX_CELLS_PER_SIDE} (raise resolution or "
                "lower max_extent)"
            )
        return self


class OccupancyGrid:
    """A log-odds grid that grows to fit what it sees, up to ``max_extent`` m wide and high (None:
    without limit), or keeps fixed ``bounds``. ``outside`` counts the scans that reached beyond
    the largest grid allowed (the parts beyond are left out)."""

    def __init__(
        self,
        resolution: float,
        bounds: tuple[float, float, float, float] | None = None,
        l_occ: float = 0.85,
        l_free: float = -0.4,
        l_min: float = -4.0,
        l_max: float = 4.0,
        grow_margin: float = 5.0,
        max_extent: float | None = None,
    ) -> None:
        if resolution <= 0:
            raise ValueError(f"resolution must be positive, got {resolution}")
        self.resolution = float(resolution)
        self.max_cells = None if max_extent is None else int(np.ceil(max_extent / resolution))
        self.outside = 0
        self.l_occ, self.l_free, self.l_min, self.l_max = l_occ, l_free, l_min, l_max
        self.fixed = bounds is not None
        self.grow_margin = grow_margin
        if bounds is None:
            bounds = (-grow_margin, -grow_margin, grow_margin, grow_margin)
        xmin, ymin, xmax, ymax = bounds
        self.origin = np.array([xmin, ymin], float)  # world position of cell (0, 0)'s corner
        w = max(1, int(np.ceil((xmax - xmin) / resolution)))
        h = max(1, int(np.ceil((ymax - ymin) / resolution)))
        self.logodds = np.zeros((h, w), np.float32)

    # ---- geometry -------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.logodds.shape

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        h, w = self.shape
        x0, y0 = self.origin
        return (x0, y0, x0 + w * self.resolution, y0 + h * self.resolution)

    def cells(self, points: np.ndarray) -> np.ndarray:
        """(P, 2) integer (row, col) of world points; may lie outside the grid."""
        rc = np.floor((np.asarray(points, float) - self.origin) / self.resolution).astype(np.int64)
        return rc[..., ::-1]

    def cell_centres(self, rc: np.ndarray) -> np.ndarray:
        """World (x, y) of the centres of cells ``(P, 2)`` (row, col)."""
        rc = np.asarray(rc)
        return self.origin + (rc[..., ::-1] + 0.5) * self.resolution

    def _grow_to(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Enlarge the array so that world box [lo, hi] fits, in ``grow_margin`` steps."""
        xmin, ymin, xmax, ymax = self.bounds
        pad_lo = np.maximum(0.0, np.array([xmin, ymin]) - lo)
        pad_hi = np.maximum(0.0, hi - np.array([xmax, ymax]))
        if not (pad_lo.any() or pad_hi.any()):
            return
        step = self.grow_margin
        n_lo = np.ceil(np.where(pad_lo > 0, pad_lo + step, 0) / self.resolution)
        n_hi = np.ceil(np.where(pad_hi > 0, pad_hi + step, 0) / self.resolution)
        if self.max_cells is not None:  # (x, y) cells still allowed: what is beyond stays out
            room = np.maximum(0, self.max_cells - np.array(self.shape[::-1]))
            if np.any(n_lo + n_hi > room):
                self.outside += 1
                n_lo = np.minimum(n_lo, room)
                n_hi = np.minimum(n_hi, room - n_lo)
        n_lo, n_hi = n_lo.astype(int), n_hi.astype(int)
        self.logodds = np.pad(self.logodds, ((n_lo[1], n_hi[1]), (n_lo[0], n_hi[0])))
        self.origin = self.origin - n_lo * self.resolution

    # ---- updates ----------------------------------------------------------------------------
    def integrate(
        self,
        pose: np.ndarray,
        ranges: np.ndarray,
        angles: np.ndarray,
        weights: np.ndarray | None = None,
        *,
        max_range: float,
        inf_is_free: bool = False,
        free_margin: float = 0.0,
    ) -> None:
        """Integrate one scan taken at ``pose`` (x, y, yaw of the scanner in the world).

        ``ranges (B,)`` along ``angles (B,)`` (in the scanner frame), SPEC encoding: a finite
        range within ``max_range`` marks its end cell occupied and the cells before it free; a
        finite range beyond ``max_range`` (and ``+inf`` if ``inf_is_free``) clears up to
        ``max_range``; ``-inf`` / ``nan`` / ``+inf`` otherwise say nothing. ``weights (B,)`` in
        [0, 1] scale each beam's update (a generated scan's confidence). ``free_margin`` (m) keeps
        the free-space update that far short of a hit: with noisy ranges the wall's true cell is
        often before the reported end point, and clearing it would leave only the cells behind
        the wall occupied.
        """
        ranges = np.asarray(ranges, float).reshape(-1)
        angles = np.asarray(angles, float).reshape(-1)
        w = (
            np.ones_like(ranges)
            if weights is None
            else np.clip(np.asarray(weights, float).reshape(-1), 0, 1)
        )
        if not (len(ranges) == len(angles) == len(w)):
            raise ValueError(
                f"ranges {len(ranges)}, angles {len(angles)}, weights {len(w)}: lengths differ"
            )
        hit = np.isfinite(ranges) & (ranges > 0) & (ranges <= max_range)
        clear = (np.isfinite(ranges) & (ranges > max_range)) | (inf_is_free & (ranges == np.inf))
        use = (hit | clear) & (w > 0)
        if not use.any():
            return
        length = np.where(hit, ranges, max_range)[use] / self.resolution  # in cells from here on
        hit, w = hit[use], w[use]
        world_angle = pose[2] + angles[use]
        d = np.stack([np.cos(world_angle), np.sin(world_angle)], axis=1)
        if not self.fixed:
            ends = pose[:2] + d * (length[:, None] * self.resolution)
            self._grow_to(
                np.minimum(pose[:2], ends.min(0)) - self.resolution,
                np.maximum(pose[:2], ends.max(0)) + self.resolution,
            )
        o = (np.asarray(pose[:2], float) - self.origin) / self.resolution  # (col, row) coordinates
        ends = o + d * length[:, None]
        h, w_cells = self.shape
        lo = np.floor(np.minimum(o, ends.min(0))).astype(np.int64)  # (col, row) box of this scan
        hi = np.floor(np.maximum(o, ends.max(0))).astype(np.int64) + 1
        c0, r0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
        c1, r1 = min(int(hi[0]), w_cells), min(int(hi[1]), h)
        if r0 >= r1 or c0 >= c1:
            return
        short = np.where(hit, max(0.5, free_margin / self.resolution), 0.5)
        best_free, best_hit = _strongest_updates(
            o, d, length, short, w, hit, r0, c0, r1 - r0, c1 - c0
        )
        view = self.logodds[r0:r1, c0:c1]
        _apply_updates(view, best_free, best_hit, self.l_occ, self.l_free, self.l_min, self.l_max)

    def clear(self) -> None:
        """Forget everything (before a rebuild at new poses), keeping the extent."""
        self.logodds[:] = 0.0

    # ---- queries -----------------------------------------------------------------------------
    def probabilities(self) -> np.ndarray:
        """(H, W) occupancy probability, row 0 = lowest y."""
        return 1.0 / (1.0 + np.exp(-self.logodds.astype(float)))

    def occupied_points(self, threshold: float = OCCUPIED_THRESH) -> np.ndarray:
        """(M, 2) world centres of the cells with p >= threshold."""
        return self.cell_centres(np.argwhere(self.probabilities() >= threshold))

    def trinary(self) -> np.ndarray:
        """(H, W) uint8 map_server image values in memory order (row 0 = lowest y)."""
        p = self.probabilities()
        img = np.full(p.shape, PGM_UNKNOWN, np.uint8)
        img[p >= OCCUPIED_THRESH] = PGM_OCCUPIED
        img[p <= FREE_THRESH] = PGM_FREE
        return img

    # ---- files -------------------------------------------------------------------------------
    def save(self, directory: str | Path, name: str = "map") -> tuple[Path, Path]:
        """Write ``name.pgm`` + ``name.yaml`` (ROS map_server, trinary), atomically."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        img = self.trinary()[::-1]  # image row 0 = top = max y
        h, w = img.shape
        pgm = f"P5\n{w} {h}\n255\n".encode() + np.ascontiguousarray(img).tobytes()
        meta = {
            "image": f"{name}.pgm",
            "resolution": self.resolution,
            "origin": [float(self.origin[0]), float(self.origin[1]), 0.0],
            "negate": 0,
            "occupied_thresh": OCCUPIED_THRESH,
            "free_thresh": FREE_THRESH,
            "mode": "trinary",
        }
        pgm_path, yaml_path = directory / f"{name}.pgm", directory / f"{name}.yaml"
        atomic_write_bytes(pgm_path, pgm)
        atomic_write_bytes(
            yaml_path, yaml.safe_dump(meta, sort_keys=False, default_flow_style=None).encode()
        )
        return pgm_path, yaml_path

    @classmethod
    def load(cls, yaml_path: str | Path) -> "OccupancyGrid":
        """Read a map_server map (any negate/thresholds); unknown cells load as log-odds 0."""
        yaml_path = Path(yaml_path)
        meta = yaml.safe_load(yaml_path.read_text())
        for key in ("image", "resolution", "origin"):
            if key not in meta:
                raise ValueError(f"{yaml_path}: missing key {key!r}")
        img = read_pgm(yaml_path.parent / meta["image"])
        occ = img.astype(float) / 255.0 if meta.get("negate", 0) else (255.0 - img) / 255.0
        grid = cls(float(meta["resolution"]))
        grid.fixed = True
        grid.origin = np.array(meta["origin"][:2], float)
        logodds = np.zeros(img.shape, np.float32)
        logodds[occ > float(meta.get("occupied_thresh", OCCUPIED_THRESH))] = grid.l_max
        logodds[occ < float(meta.get("free_thresh", FREE_THRESH))] = grid.l_min
        grid.logodds = logodds[::-1].copy()
        return grid

    def save_png(
        self,
        path: str | Path,
        trajectories: Mapping[str, np.ndarray] | None = None,
        min_pixels: int = 800,
    ) -> Path:
        """A picture of the map (grey levels = probability) with trajectories drawn on it."""
        from PIL import Image, ImageDraw

        grey = (255 * (1.0 - self.probabilities()))[::-1].astype(np.uint8)
        scale = max(1, int(np.ceil(min_pixels / max(grey.shape))))
        img = (
            Image.fromarray(grey, "L")
            .resize((grey.shape[1] * scale, grey.shape[0] * scale), Image.NEAREST)
            .convert("RGB")
        )
        draw = ImageDraw.Draw(img)
        colours = [(220, 40, 40), (40, 120, 220), (40, 170, 60), (200, 120, 20), (150, 60, 190)]
        h = grey.shape[0]
        for i, (label, traj) in enumerate((trajectories or {}).items()):
            xy = np.asarray(traj, float)[:, :2]
            px = (xy - self.origin) / self.resolution * scale
            px[:, 1] = h * scale - px[:, 1]
            colour = colours[i % len(colours)]
            if len(px) > 1:
                draw.line([tuple(p) for p in px], fill=colour, width=max(1, scale // 2))
            if len(px):
                draw.ellipse(
                    [px[0, 0] - 4, px[0, 1] - 4, px[0, 0] + 4, px[0, 1] + 4],
                    outline=colour,
                    width=2,
                )
            draw.text((8, 8 + 14 * i), str(label), fill=colour)
        buf = io.BytesIO()
        img.save(buf, format="PNG")
        path = Path(path)
        atomic_write_bytes(path, buf.getvalue())
        return path


def read_pgm(path: str | Path) -> np.ndarray:
    """A binary (P5) 8-bit PGM as an (H, W) uint8 array; comments allowed in the header."""
    data = Path(path).read_bytes()
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < 4:
        while data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            pos = data.index(b"\n", pos) + 1
            continue
        end = pos
        while not data[end : end + 1].isspace():
            end += 1
        tokens.append(data[pos:end])
        pos = end
    if tokens[0] != b"P5":
        raise ValueError(f"{path}: not a binary PGM (magic {tokens[0]!r})")
    w, h, maxval = int(tokens[1]), int(tokens[2]), int(tokens[3])
    if maxval > 255:
        raise ValueError(f"{path}: 16-bit PGM not supported (maxval {maxval})")
    pixels = np.frombuffer(data, np.uint8, count=w * h, offset=pos + 1)
    return pixels.reshape(h, w)


@njit(cache=True, nogil=True)
def _strongest_updates(o, d, length, short, w, hit, r0, c0, nr, nc):  # pragma: no cover - compiled
    """Per cell of the (nr, nc) window at (r0, c0): the strongest free and hit weight of the beams.

    Beam b runs from ``o`` (col, row) along ``d[b]`` for ``length[b]`` cells; it clears the cells
    it samples every half cell up to ``short[b]`` cells before its end, and marks its end cell
    occupied if ``hit[b]``.
    """
    best_free = np.zeros((nr, nc))
    best_hit = np.zeros((nr, nc))
    for b in range(len(length)):
        limit = length[b] - short[b]
        for i in range(int(math.ceil(2.0 * length[b]))):
            s = 0.5 * i
            if s >= limit:
                break
            c = int(math.floor(o[0] + d[b, 0] * s)) - c0
            r = int(math.floor(o[1] + d[b, 1] * s)) - r0
            if 0 <= r < nr and 0 <= c < nc and w[b] > best_free[r, c]:
                best_free[r, c] = w[b]
        if hit[b]:
            c = int(math.floor(o[0] + d[b, 0] * length[b])) - c0
            r = int(math.floor(o[1] + d[b, 1] * length[b])) - r0
            if 0 <= r < nr and 0 <= c < nc and w[b] > best_hit[r, c]:
                best_hit[r, c] = w[b]
    return best_free, best_hit


@njit(cache=True, nogil=True)
def _apply_updates(view, best_free, best_hit, l_occ, l_free, l_min, l_max):  # pragma: no cover
    """``view`` (float32) += each cell's update, a hit's if it has one, else its free one,
    clipped to [l_min, l_max] in float64 and stored rounded: numpy's
    ``clip(view + where(...), out=view)`` cell by cell, without its window-sized temporaries."""
    for r in range(view.shape[0]):
        for c in range(view.shape[1]):
            if best_hit[r, c] > 0:
                u = l_occ * best_hit[r, c]
            else:
                u = l_free * best_free[r, c]
            view[r, c] = min(max(np.float64(view[r, c]) + u, l_min), l_max)
