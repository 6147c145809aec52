"""Raw echoes against the map: the pose at which the ring's readings fit the map best.

The cone measurement model: sensor ``s`` at pose ``x`` reports the distance to the nearest map
surface inside its cone that sends sound back, i.e. whose normal is within ``incidence_deg`` of
the ray. With the map's points ``p`` and their normals ``n``::

    h_s(x) = min { |p - o_s(x)| : p in cone_s(x), |cos(ray, n)| >= cos(incidence) }

A few Gauss-Newton steps on the residuals ``z_s - h_s(x)`` of the finite readings (Huber
weights, the Jacobian of each minimum taken at its arg-min point, as ICP does) give the pose and
its covariance ``sigma^2 (J^T W J)^-1``; the mapper adds that as a factor. No-echo (+inf),
too-close (-inf) and invalid (nan) readings, and readings whose cone holds no map surface, say
nothing here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from egst_graph import se2
from egst_graph.frames import RingGeometry


@dataclass(frozen=True)
class EchoFit:
    pose: np.ndarray  # (3,)
    cov: np.ndarray  # (3, 3), Pose2 tangent (right perturbation)
    used: int  # readings that took part
    rms: float  # m


def point_normals(points: np.ndarray, tree: cKDTree | None = None, neighbours: int = 6) -> np.ndarray:
    """(P, 2) unit normals of a 2-D point set by PCA of each point's neighbours (closed form)."""
    if len(points) < 2:
        return np.tile([1.0, 0.0], (len(points), 1))
    tree = cKDTree(points) if tree is None else tree
    _, idx = tree.query(points, k=min(neighbours, len(points)))
    nb = points[idx] - points[idx].mean(1, keepdims=True)
    sxx, syy, sxy = (nb[..., 0] ** 2).sum(1), (nb[..., 1] ** 2).sum(1), (nb[..., 0] * nb[..., 1]).sum(1)
    along = 0.5 * np.arctan2(2 * sxy, sxx - syy)  # direction of largest spread
    return np.stack([-np.sin(along), np.cos(along)], axis=1)


class EchoModel:
    """Predicts the ring's readings from a point map, and fits a pose to actual readings."""

    def __init__(self, geometry: RingGeometry, incidence_deg: float = 60.0, sigma: float = 0.05,
                 huber: float = 2.0, iterations: int = 4, min_readings: int = 4) -> None:
        self.geometry = geometry
        self.cos_incidence = np.cos(np.radians(incidence_deg))
        self.sigma = sigma  # m: reading noise plus map error, the floor of the residual spread
        self.huber = huber  # in sigmas
        self.iterations = iterations
        self.min_readings = min_readings

    def predict(self, pose: np.ndarray, points: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted range of every sensor (+inf where nothing in its cone answers) and the
        index of the map point that answers (-1)."""
        g = self.geometry
        mounts = se2.compose(pose, g.mounts)  # (N, 3) sensor poses in the world
        v = points[None, :, :] - mounts[:, None, :2]  # (N, P, 2)
        dist = np.linalg.norm(v, axis=-1)
        bearing = se2.wrap(np.arctan2(v[..., 1], v[..., 0]) - mounts[:, None, 2])
        facing = np.abs(np.sum(v * normals[None], axis=-1)) >= self.cos_incidence * dist
        ok = (np.abs(bearing) <= 0.5 * g.fov) & facing & (dist >= g.min_range) & (dist <= g.max_range)
        masked = np.where(ok, dist, np.inf)
        best = np.argmin(masked, axis=1) if points.size else np.zeros(g.n_sensors, int)
        h = masked[np.arange(g.n_sensors), best] if points.size else np.full(g.n_sensors, np.inf)
        return h, np.where(np.isfinite(h), best, -1)

    def fit(self, readings: np.ndarray, guess: np.ndarray, points: np.ndarray, normals: np.ndarray) -> EchoFit | None:
        """Gauss-Newton from ``guess`` on the readings' residuals; None if too few readings bite."""
        z = np.asarray(readings, float)
        valid = np.isfinite(z)
        near = np.all(np.abs(points - guess[:2]) <= self.geometry.max_range + 0.5, axis=1)
        points, normals = points[near], normals[near]
        if valid.sum() < self.min_readings or len(points) == 0:
            return None
        pose = np.asarray(guess, float)
        for _ in range(self.iterations):
            system = self._normal_equations(z, valid, pose, points, normals)
            if system is None:
                return None
            h, g, *_ = system
            step = np.linalg.solve(h + 1e-6 * np.trace(h) * np.eye(3), -g)
            pose = se2.compose(pose, step)
            if np.abs(step).max() < 1e-4:
                break
        system = self._normal_equations(z, valid, pose, points, normals)
        if system is None:
            return None
        h, _, sigma2, used, rms = system
        cov = sigma2 * np.linalg.inv(h + 1e-9 * np.trace(h) * np.eye(3))
        return EchoFit(pose, 0.5 * (cov + cov.T), used, rms)

    def _normal_equations(self, z, valid, pose, points, normals):
        pred, idx = self.predict(pose, points, normals)
        use = valid & np.isfinite(pred)
        if use.sum() < self.min_readings:
            return None
        r = z[use] - pred[use]
        mounts = se2.compose(pose, self.geometry.mounts[use])
        u = points[idx[use]] - mounts[:, :2]
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        # h = |p - o_s|, o_s = t + R m_s: dh/d(dt) = -u^T R, dh/d(dtheta) = -u^T R perp(m_s)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        rot = np.array([[c, -s], [s, c]])
        m = self.geometry.mounts[use, :2]
        dr_dt = u @ rot  # residual r = z - h, so dr = +u^T R dt
        dr_dth = np.sum(u * (np.stack([-m[:, 1], m[:, 0]], axis=1) @ rot.T), axis=1)
        jac = np.c_[dr_dt, dr_dth]
        spread = max(self.sigma, 1.4826 * float(np.median(np.abs(r))))  # robust spread, floored
        a = np.abs(r) / spread
        w = np.where(a <= self.huber, 1.0, self.huber / np.maximum(a, 1e-12))
        h = (jac * w[:, None]).T @ jac
        g = (jac * w[:, None]).T @ r
        return h, g, spread ** 2, int(use.sum()), float(np.sqrt(np.mean(r ** 2)))
